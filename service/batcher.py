"""Dynamic batching: concurrent requests to one model share one batched sparse forward.

A request's item waits in a bounded queue until ``max_batch`` items are queued or the oldest item has waited
``delay_s``; then up to ``max_batch`` items run as one ``predict(items)`` call (batch index = position in the
list) on a model thread, off the event loop, and each result goes back to its request. Up to ``concurrency``
forwards run at once: while one batch is on the model, the next can start on a second thread, so the cores do not
idle between a forward and the estimators that follow it. ``Predictor.predict``
guarantees items never influence each other, so a batched result equals the result of running the item alone.

The queue bound turns overload into an immediate :class:`~service.errors.Unavailable` (503 + Retry-After) rather
than unbounded memory; each item carries a deadline, and an item whose deadline passes while it waits, or whose
request is cancelled (its budget ran out, the client left), is dropped instead of being computed for nobody.

Each item is checked by ``validate`` when it is submitted, so an item the model cannot take is refused alone
(400) and never joins, fails and reruns a batch of other requests' items. A batch also stops at
``max_batch_points`` rows, so the cost of one forward is bounded whatever mix of items is queued.

The worker is supervised: if it dies (a bug), it is restarted, and ``alive`` is False until it is (``/readyz``
reports 503 meanwhile); forwards it had started still deliver their results, and a forward that fails outside
``predict`` (a bug) fails only its own items.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
import torch

from hdcore.inference import NetworkInput
from service.errors import DeadlineExceeded, Unavailable
from service.observability import Metrics

__all__ = ["Admission", "BatchResult", "DynamicBatcher", "ForwardThreads"]

logger = logging.getLogger("hdconv.batcher")


@dataclass(frozen=True)
class BatchResult:
    """What one item gets back.

    Attributes:
        probability: float32 [N] inlier probabilities, the item's row order.
        queue_ms: time from submission to the start of its forward, milliseconds.
        network_ms: duration of the (shared) forward, milliseconds.
        batch_size: items in that forward.
    """

    probability: np.ndarray
    queue_ms: float
    network_ms: float
    batch_size: int


@dataclass(eq=False)  # identity: queue.remove must never compare items (arrays)
class _Pending:
    item: NetworkInput
    future: asyncio.Future
    enqueued: float  # loop.time(), seconds
    deadline: float  # loop.time(), seconds


class DynamicBatcher:
    """Bounded queue + one worker task per model.

    Args:
        name: model name (metrics label, log lines).
        predict: ``predict(items) -> list of float32 [N_i]``; one batched forward, items independent.
        executor: where ``predict`` runs (the model thread), never the event loop.
        max_batch: most items per forward (HDCONV_MAX_BATCH), >= 1.
        delay_s: how long the oldest queued item waits for more (HDCONV_BATCH_DELAY_MS / 1000), >= 0.
        max_queue: most items waiting (HDCONV_MAX_QUEUE), >= 1; a submit beyond it raises ``Unavailable``.
        metrics: optional; batch sizes, forward durations and queue depth are recorded there.
        validate: ``validate(item)`` raises ``ValueError`` for an item ``predict`` cannot take; run at submit.
        size: rows of an item (``size(item)``), for ``max_batch_points``; None counts every item as 1.
        max_batch_points: most rows of one forward (HDCONV_MAX_BATCH_POINTS); an item larger on its own still
            runs, alone.
        restart_delay_s: pause before a dead worker is restarted, seconds.
        concurrency: most forwards of this model at once (HDCONV_MODEL_THREADS), >= 1; ``executor`` needs as many
            threads for them to overlap.
    """

    def __init__(
        self,
        name: str,
        predict: Callable[[list[NetworkInput]], Sequence[np.ndarray]],
        executor: Executor,
        *,
        max_batch: int,
        delay_s: float,
        max_queue: int,
        metrics: Metrics | None = None,
        validate: Callable[[NetworkInput], None] | None = None,
        size: Callable[[NetworkInput], int] | None = None,
        max_batch_points: int | None = None,
        restart_delay_s: float = 0.1,
        concurrency: int = 1,
    ) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        if delay_s < 0:
            raise ValueError(f"delay_s must be >= 0, got {delay_s}")
        if max_queue < 1:
            raise ValueError(f"max_queue must be >= 1, got {max_queue}")
        if concurrency < 1:
            raise ValueError(f"concurrency must be >= 1, got {concurrency}")
        self.name = name
        self._predict = predict
        self._executor = executor
        self.max_batch = max_batch
        self.delay_s = delay_s
        self.max_queue = max_queue
        self._metrics = metrics
        self._validate = validate
        self._size = size
        self.max_batch_points = max_batch_points
        self.restart_delay_s = restart_delay_s
        self.concurrency = concurrency
        self._queue: deque[_Pending] = deque()
        self._wakeup = asyncio.Event()
        self._worker: asyncio.Task | None = None
        self._forward_s = 0.05  # running estimate of one forward, seconds, for Retry-After
        self._forwards: dict[asyncio.Task, list[_Pending]] = {}  # forwards in progress -> their items
        self._slot_free = asyncio.Event()  # set whenever a forward ends
        self._carry = False  # the last batch was cut at max_batch_points: the queue's head is ready
        self.alive = False  # the worker loop is running (False before start, while restarting, after stop)
        self.restarts = 0

    @property
    def depth(self) -> int:
        """Items waiting (not counting the forward in progress)."""
        return len(self._queue)

    def start(self) -> None:
        """Start the (supervised) worker task on the running loop."""
        if self._worker is None:
            self._worker = asyncio.get_running_loop().create_task(self._supervise(), name=f"batcher-{self.name}")

    async def _supervise(self) -> None:
        while True:
            self.alive = True
            try:
                await self._run()
            except asyncio.CancelledError:
                self.alive = False
                raise
            except Exception:  # noqa: BLE001 - a bug in the loop: restart it, keep serving
                self.alive = False
                self.restarts += 1
                # Forwards already started are tasks of their own: they still deliver their results.
                logger.exception("batcher %s worker died; restarting (restart %d)", self.name, self.restarts)
                await asyncio.sleep(self.restart_delay_s)

    async def stop(self) -> None:
        """Stop the worker; items still waiting fail with ``Unavailable`` (the server is going away)."""
        if self._worker is not None:
            self._worker.cancel()
            try:
                await self._worker
            except asyncio.CancelledError:
                pass
            self._worker = None
        self.alive = False
        # Cancel the forwards in progress (a running predict finishes on its thread, its results unused) and fail
        # the items they held, so no request waits for a result that will not come.
        for task, batch in list(self._forwards.items()):
            task.cancel()
            _fail(batch, lambda: Unavailable("server is shutting down"))
        self._forwards.clear()
        self.fail_queued("server is shutting down")

    def fail_queued(self, reason: str) -> int:
        """Fail every item still waiting with ``Unavailable(reason)``; returns how many."""
        failed = _fail(self._queue, lambda: Unavailable(reason))
        self._queue.clear()
        self._set_depth()
        return failed

    def retry_after_s(self) -> float:
        """Seconds after which the queue has likely drained: (depth / max_batch + 1) forwards, ``concurrency`` at
        a time."""
        return (self.depth / self.max_batch + 1) * self._forward_s / self.concurrency

    async def submit(self, item: NetworkInput, *, timeout_s: float) -> BatchResult:
        """Queue one item and wait for its probabilities.

        Args:
            item: one ``NetworkInput``.
            timeout_s: deadline from now, seconds, covering the wait and the forward.

        Returns:
            The item's :class:`BatchResult`.

        Raises:
            ValueError: ``validate`` refused the item (before it joined the queue).
            Unavailable: the queue is full (immediately), or the batcher stopped.
            DeadlineExceeded: the deadline passed before the item's forward finished.
        """
        if self._validate is not None:
            self._validate(item)
        if self._worker is None:
            raise Unavailable(f"model {self.name!r} is not serving yet", retry_after_s=1.0)
        if len(self._queue) >= self.max_queue:
            raise Unavailable(
                f"model {self.name!r} queue is full ({self.max_queue} items waiting); retry later",
                retry_after_s=self.retry_after_s(),
            )
        loop = asyncio.get_running_loop()
        now = loop.time()
        pending = _Pending(item=item, future=loop.create_future(), enqueued=now, deadline=now + timeout_s)
        self._queue.append(pending)
        self._set_depth()
        self._wakeup.set()
        try:
            # shield: a timeout must not cancel the future while the worker may be writing to it.
            return await asyncio.wait_for(asyncio.shield(pending.future), timeout_s)
        except TimeoutError:
            self._abandon(pending)
            raise DeadlineExceeded(
                f"the request's time budget ({timeout_s:g} s left) ran out before model {self.name!r} served it"
            ) from None
        except asyncio.CancelledError:
            self._abandon(pending)  # the request was abandoned: nobody waits for this item any more
            raise

    def _abandon(self, pending: _Pending) -> None:
        # Out of the queue at once, so it neither counts towards a full batch nor takes a place in one.
        pending.future.cancel()
        with contextlib.suppress(ValueError):  # already taken by the worker
            self._queue.remove(pending)
        self._set_depth()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            if not self._queue:
                self._wakeup.clear()
                await self._wakeup.wait()
                continue
            # Wait for company: until the batch is full or the oldest item has waited delay_s. Items left over
            # when the last forward reached max_batch_points were ready then: they go without waiting again.
            flush_at = self._queue[0].enqueued + self.delay_s
            while not self._carry and len(self._queue) < self.max_batch and loop.time() < flush_at:
                self._wakeup.clear()
                try:
                    await asyncio.wait_for(self._wakeup.wait(), flush_at - loop.time())
                except TimeoutError:
                    break
            while len(self._forwards) >= self.concurrency:
                self._slot_free.clear()
                await self._slot_free.wait()
            batch = self._take(loop.time())
            if batch:
                task = loop.create_task(self._forward(loop, batch), name=f"forward-{self.name}")
                self._forwards[task] = batch
                task.add_done_callback(self._forward_done)

    def _forward_done(self, task: asyncio.Task) -> None:
        batch = self._forwards.pop(task, [])
        self._slot_free.set()
        if not task.cancelled() and task.exception() is not None:
            # _forward delivers every error of predict to its items; anything left is a bug here: log it and fail
            # the items it held, and the worker goes on with the next batch.
            logger.error("batcher %s: a forward failed", self.name, exc_info=task.exception())
            _fail(batch, lambda: Unavailable("the model worker failed; retry", retry_after_s=1.0))

    def _take(self, now: float) -> list[_Pending]:
        batch: list[_Pending] = []
        rows = 0
        self._carry = False
        while self._queue and len(batch) < self.max_batch:
            pending = self._queue[0]
            if pending.future.done():  # timed out or cancelled while waiting
                self._queue.popleft()
                continue
            if now >= pending.deadline:
                self._queue.popleft()
                pending.future.set_exception(DeadlineExceeded("the request's time budget ran out while queued"))
                continue
            size = self._size(pending.item) if self._size is not None else 1
            if batch and self.max_batch_points is not None and rows + size > self.max_batch_points:
                self._carry = True  # the next forward takes it, at once
                break
            self._queue.popleft()
            rows += size
            batch.append(pending)
        self._set_depth()
        return batch

    async def _forward(self, loop: asyncio.AbstractEventLoop, batch: list[_Pending]) -> None:
        start = loop.time()
        try:
            outputs = await loop.run_in_executor(self._executor, self._predict, [p.item for p in batch])
            if len(outputs) != len(batch):
                raise RuntimeError(f"predict returned {len(outputs)} results for {len(batch)} items")
        except Exception as exc:
            if len(batch) == 1:
                # The request maps a ValueError (input the model cannot take) to 400, anything else to 500.
                logger.warning("model %s failed on one item: %r", self.name, exc)
                if not batch[0].future.done():
                    batch[0].future.set_exception(exc)
                return
            # Isolate the item that broke the batch, so one bad input fails only its own request.
            logger.exception("model %s failed on a batch of %d; retrying items alone", self.name, len(batch))
            for pending in batch:
                await self._forward(loop, [pending])
            return
        elapsed = loop.time() - start
        self._forward_s = 0.8 * self._forward_s + 0.2 * elapsed
        if self._metrics is not None:
            self._metrics.batch_size.labels(self.name).observe(len(batch))
            self._metrics.forward_seconds.labels(self.name).observe(elapsed)
        for pending, probability in zip(batch, outputs, strict=True):
            if not pending.future.done():
                pending.future.set_result(
                    BatchResult(
                        probability=probability,
                        queue_ms=(start - pending.enqueued) * 1e3,
                        network_ms=elapsed * 1e3,
                        batch_size=len(batch),
                    )
                )

    def _set_depth(self) -> None:
        if self._metrics is not None:
            self._metrics.queue_depth.labels(self.name).set(len(self._queue))


def _fail(items: Iterable[_Pending], error: Callable[[], Exception]) -> int:
    """Set a fresh ``error()`` (one exception object per request) on every item still waiting for its result;
    returns how many."""
    failed = 0
    for pending in items:
        if not pending.future.done():
            pending.future.set_exception(error())
            failed += 1
    return failed


class ForwardThreads:
    """Intra-op threads of each forward: all ``threads`` for a forward that runs alone, an equal share (at least
    one) for forwards that overlap on several model threads.

    A lone request keeps the latency of every core; under load two one-thread forwards beside the estimators cost
    less CPU per item than two-thread forwards fighting them for the cores (``docs/results/sfm.md``, 2026-12-25).
    torch's intra-op count is per calling thread (its OpenMP and MKL settings are thread-local), so each forward
    sets its own as it starts.

    Args:
        threads: intra-op threads of a lone forward (HDCONV_THREADS, else torch's default), >= 1.
    """

    def __init__(self, threads: int) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.threads = threads
        self._running = 0
        self._lock = threading.Lock()

    def wrap(self, predict: Callable[[list[NetworkInput]], Sequence[np.ndarray]]
             ) -> Callable[[list[NetworkInput]], Sequence[np.ndarray]]:
        """``predict`` run with this policy's thread count (call it on a model thread)."""
        def run(items: list[NetworkInput]) -> Sequence[np.ndarray]:
            with self._lock:
                self._running += 1
                share = max(1, self.threads // self._running)
            torch.set_num_threads(share)
            try:
                return predict(items)
            finally:
                with self._lock:
                    self._running -= 1

        return run


class Admission:
    """Bound on requests inside the inference routes (queued, on the model, or in an estimator).

    The batcher's queue bounds work waiting for the model; this bounds everything after it too (a request
    whose forward is done but whose RANSAC is queued still holds its arrays), so memory stays flat however
    many clients push.

    Args:
        limit: most requests admitted at once.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.active = 0

    @contextlib.contextmanager
    def admit(self, weight: int = 1) -> Iterator[None]:
        """Hold ``weight`` slots (a batch request holds one per concurrent item) for the duration.

        Raises:
            Unavailable: not enough free slots (503 + Retry-After).
        """
        weight = min(weight, self.limit)  # a batch larger than the bound still gets in when the server is idle
        if self.active + weight > self.limit:
            raise Unavailable(
                f"server is at capacity ({self.active} requests in progress); retry later", retry_after_s=1.0
            )
        self.active += weight
        try:
            yield
        finally:
            self.active -= weight

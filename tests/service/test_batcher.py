"""service.batcher: dynamic batching routes each result to its request, equals unbatched results, sheds load
(503 full queue, 504 passed deadline) instead of growing without bound, refuses a bad item before it joins a
batch, bounds the rows of a forward, drops items of abandoned requests, and survives the death of its worker."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from hdcore.inference import NetworkInput, Predictor
from hdcore.models import build_model
from service.batcher import Admission, DynamicBatcher, ForwardThreads
from service.errors import DeadlineExceeded, Unavailable


@dataclass(frozen=True)
class Item:
    value: float
    size: int = 3
    bad: bool = False


class RecordingPredict:
    """predict(items) -> [full(size, value)]; records batch sizes and the thread it ran on."""

    def __init__(self):
        self.batches: list[int] = []
        self.threads: set[str] = set()

    def __call__(self, items):
        self.batches.append(len(items))
        self.threads.add(threading.current_thread().name)
        if any(item.bad for item in items):
            raise ValueError("bad item")
        return [np.full(item.size, item.value, dtype=np.float32) for item in items]


def run(coroutine):
    return asyncio.run(coroutine)


async def _with_batcher(predict, body, **kwargs):
    options = {"max_batch": 8, "delay_s": 0.05, "max_queue": 64} | kwargs
    with ThreadPoolExecutor(1, thread_name_prefix="test-model") as executor:
        batcher = DynamicBatcher("m", predict, executor, **options)
        batcher.start()
        try:
            return await body(batcher)
        finally:
            await batcher.stop()


class TestDynamicBatcherSubmit:
    def test_each_request_gets_its_own_result(self):
        predict = RecordingPredict()
        items = [Item(float(i), size=i + 1) for i in range(10)]

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(item, timeout_s=10) for item in items))

        results = run(_with_batcher(predict, body))
        for item, result in zip(items, results, strict=True):
            np.testing.assert_array_equal(result.probability, np.full(item.size, item.value, np.float32))
        assert max(predict.batches) > 1  # concurrent submissions did share forwards

    def test_batches_never_exceed_max_batch(self):
        predict = RecordingPredict()

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(Item(i), timeout_s=10) for i in range(10)))

        results = run(_with_batcher(predict, body, max_batch=3))
        assert max(predict.batches) <= 3 and sum(predict.batches) == 10
        assert all(result.batch_size <= 3 for result in results)

    def test_predict_runs_on_the_model_thread_not_the_event_loop(self):
        predict = RecordingPredict()

        async def body(batcher):
            return await batcher.submit(Item(1.0), timeout_s=10)

        run(_with_batcher(predict, body))
        assert predict.threads and all(name.startswith("test-model") for name in predict.threads)

    def test_batched_results_equal_unbatched_with_a_real_predictor(self):

        torch.manual_seed(0)
        model = build_model({"type": "unet", "dimension": 6, "in_channels": 1, "channels": [4, 8], "region": "cross"})
        predictor = Predictor(model, task="registration", dimension=6, in_channels=1)
        rng = np.random.default_rng(0)
        items = [NetworkInput(rng.uniform(-20, 20, (n, 6)), np.ones((n, 1), np.float32)) for n in (50, 120, 7, 300)]
        alone = [predictor.predict([item])[0] for item in items]

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(item, timeout_s=30) for item in items))

        results = run(_with_batcher(predictor.predict, body, delay_s=0.2))
        assert results[0].batch_size == len(items)  # all four ran as one forward
        for result, expected in zip(results, alone, strict=True):
            torch.testing.assert_close(torch.from_numpy(result.probability), torch.from_numpy(expected),
                                       rtol=1e-5, atol=1e-6)

    def test_full_queue_raises_unavailable_with_a_retry_after(self):
        predict = RecordingPredict()

        async def body(batcher):
            waiting = [asyncio.create_task(batcher.submit(Item(i), timeout_s=30)) for i in range(2)]
            await asyncio.sleep(0)  # both are queued; the 10 s window keeps them there
            with pytest.raises(Unavailable, match="queue is full") as error:
                await batcher.submit(Item(9), timeout_s=30)
            assert int(error.value.headers()["Retry-After"]) >= 1
            await batcher.stop()
            return await asyncio.gather(*waiting, return_exceptions=True)

        outcomes = run(_with_batcher(predict, body, max_queue=2, delay_s=10.0))
        assert all(isinstance(outcome, Unavailable) for outcome in outcomes)  # stopping fails the waiting items
        assert predict.batches == []

    def test_passed_deadline_raises_deadline_exceeded(self):
        async def body(batcher):
            with pytest.raises(DeadlineExceeded, match="budget"):
                await batcher.submit(Item(1.0), timeout_s=0.05)
            return batcher.depth

        # The 10 s window outlives the 50 ms deadline; the expired item is dropped, not computed.
        predict = RecordingPredict()
        run(_with_batcher(predict, body, delay_s=10.0))
        assert predict.batches == []

    def test_a_failing_item_fails_only_its_own_request(self):
        predict = RecordingPredict()
        items = [Item(1.0), Item(2.0, bad=True), Item(3.0)]

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(i, timeout_s=10) for i in items), return_exceptions=True)

        good, bad, other = run(_with_batcher(predict, body))
        assert isinstance(bad, ValueError)
        np.testing.assert_array_equal(good.probability, np.full(3, 1.0, np.float32))
        np.testing.assert_array_equal(other.probability, np.full(3, 3.0, np.float32))

    def test_an_item_refused_by_validate_never_joins_a_batch(self):
        # validate runs at submit: the bad item fails alone and the others run as one forward, never again.
        predict = RecordingPredict()

        def validate(item):
            if item.bad:
                raise ValueError("grid coordinates out of range")

        items = [Item(1.0), Item(2.0, bad=True), Item(3.0)]

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(i, timeout_s=30) for i in items), return_exceptions=True)

        good, bad, other = run(_with_batcher(predict, body, validate=validate, max_batch=2, delay_s=30.0))
        assert isinstance(bad, ValueError) and "out of range" in str(bad)
        assert predict.batches == [2]  # the two good items filled one batch; nothing was rerun
        np.testing.assert_array_equal(good.probability, np.full(3, 1.0, np.float32))
        np.testing.assert_array_equal(other.probability, np.full(3, 3.0, np.float32))

    def test_a_forward_holds_at_most_max_batch_points_rows(self):
        predict = RecordingPredict()
        items = [Item(float(i), size=40) for i in range(5)]

        async def body(batcher):
            return await asyncio.gather(*(batcher.submit(i, timeout_s=30) for i in items))

        # max_batch 5 fills at once (no window); 100 rows admit two items of 40 per forward.
        results = run(_with_batcher(predict, body, max_batch=5, delay_s=30.0, size=lambda item: item.size,
                                    max_batch_points=100))
        assert predict.batches == [2, 2, 1]
        assert [r.probability[0] for r in results] == [0.0, 1.0, 2.0, 3.0, 4.0]

    def test_an_item_larger_than_max_batch_points_runs_alone(self):
        predict = RecordingPredict()

        async def body(batcher):
            return await batcher.submit(Item(7.0, size=500), timeout_s=30)

        result = run(_with_batcher(predict, body, max_batch=1, size=lambda item: item.size, max_batch_points=100))
        assert predict.batches == [1] and len(result.probability) == 500

    def test_a_cancelled_request_leaves_the_queue_and_is_not_computed(self):
        predict = RecordingPredict()

        async def body(batcher):
            task = asyncio.create_task(batcher.submit(Item(1.0), timeout_s=30))
            await asyncio.sleep(0)
            assert batcher.depth == 1
            task.cancel()  # the request's budget ran out or the client left
            with pytest.raises(asyncio.CancelledError):
                await task
            # The next item fills the batch of 2 on its own only if the cancelled one was skipped.
            second = asyncio.create_task(batcher.submit(Item(2.0), timeout_s=30))
            third = asyncio.create_task(batcher.submit(Item(3.0), timeout_s=30))
            return await asyncio.gather(second, third)

        second, third = run(_with_batcher(predict, body, max_batch=2, delay_s=30.0))
        assert predict.batches == [2]
        assert (second.probability[0], third.probability[0]) == (2.0, 3.0)

    def test_a_dead_worker_is_restarted_and_reports_not_alive_meanwhile(self):
        predict = RecordingPredict()

        async def body(batcher):
            restarted = asyncio.Event()
            seen_dead = []
            original = batcher._take

            def take_once_broken(now):
                batcher._take = original
                raise RuntimeError("bug in the batching loop")

            batcher._take = take_once_broken
            first = asyncio.create_task(batcher.submit(Item(1.0), timeout_s=30))

            async def watch():
                while batcher.restarts == 0:
                    await asyncio.sleep(0)
                seen_dead.append(batcher.alive)  # between the crash and the restart
                while not batcher.alive:
                    await asyncio.sleep(0.01)
                restarted.set()

            await asyncio.gather(watch(), restarted.wait())
            after = await batcher.submit(Item(2.0), timeout_s=30)
            return seen_dead, after, await asyncio.gather(first, return_exceptions=True)

        seen_dead, after, (first,) = run(_with_batcher(predict, body, max_batch=1, delay_s=0.0,
                                                       restart_delay_s=0.05))
        assert seen_dead == [False]
        assert after.probability[0] == 2.0
        # The item queued when the loop broke was not lost: the restarted worker served it.
        assert first.probability[0] == 1.0

    def test_submit_before_start_is_unavailable(self):
        async def body():
            with ThreadPoolExecutor(1) as executor:
                batcher = DynamicBatcher("m", RecordingPredict(), executor, max_batch=1, delay_s=0, max_queue=1)
                with pytest.raises(Unavailable, match="not serving"):
                    await batcher.submit(Item(1.0), timeout_s=1)

        run(body())

    def test_forwards_overlap_up_to_concurrency(self):
        # Two one-item batches whose predict calls wait for each other: they finish only if both run at once.
        barrier = threading.Barrier(2, timeout=10)
        running, peak, lock = [0], [0], threading.Lock()

        def predict(items):
            with lock:
                running[0] += 1
                peak[0] = max(peak[0], running[0])
            barrier.wait()
            with lock:
                running[0] -= 1
            return [np.full(item.size, item.value, dtype=np.float32) for item in items]

        async def body():
            with ThreadPoolExecutor(3, thread_name_prefix="test-model") as executor:
                batcher = DynamicBatcher("m", predict, executor, max_batch=1, delay_s=0.0, max_queue=8, concurrency=2)
                batcher.start()
                try:
                    return await asyncio.gather(*(batcher.submit(Item(v), timeout_s=30) for v in (1.0, 2.0, 3.0, 4.0)))
                finally:
                    await batcher.stop()

        results = run(body())
        assert [r.probability[0] for r in results] == [1.0, 2.0, 3.0, 4.0]
        assert peak[0] == 2  # never a third forward beside two, though the executor has three threads

    def test_stop_fails_the_items_of_a_forward_in_progress(self):
        started, release = threading.Event(), threading.Event()

        def predict(items):
            started.set()
            release.wait(10)
            return [np.zeros(item.size, dtype=np.float32) for item in items]

        async def body(batcher):
            item = asyncio.create_task(batcher.submit(Item(1.0), timeout_s=30))
            while not started.is_set():
                await asyncio.sleep(0.01)
            await batcher.stop()
            release.set()
            return await asyncio.gather(item, return_exceptions=True)

        (outcome,) = run(_with_batcher(predict, body, max_batch=1, delay_s=0.0))
        assert isinstance(outcome, Unavailable) and "shutting down" in str(outcome)

    @pytest.mark.parametrize("kwargs, name", [({"max_batch": 0}, "max_batch"), ({"delay_s": -1}, "delay_s"),
                                              ({"max_queue": 0}, "max_queue"), ({"concurrency": 0}, "concurrency")])
    def test_invalid_configuration_raises_value_error(self, kwargs, name):
        options = {"max_batch": 1, "delay_s": 0.0, "max_queue": 1} | kwargs
        with pytest.raises(ValueError, match=name):
            DynamicBatcher("m", RecordingPredict(), None, **options)


class TestForwardThreads:
    def test_a_lone_forward_gets_every_thread_overlapping_ones_share(self, monkeypatch):
        counts = []
        monkeypatch.setattr(torch, "set_num_threads", counts.append)
        barrier = threading.Barrier(2, timeout=10)
        started = threading.Event()

        def first(items):
            started.set()
            barrier.wait()  # still running while the second starts
            return items

        def second(items):
            barrier.wait()
            return items

        policy = ForwardThreads(2)
        assert policy.wrap(lambda items: items)([1]) == [1]
        with ThreadPoolExecutor(2) as pool:
            a = pool.submit(policy.wrap(first), [])
            started.wait(10)
            b = pool.submit(policy.wrap(second), [])
            a.result(), b.result()
        policy.wrap(lambda items: items)([])
        assert counts == [2, 2, 1, 2]

    def test_at_least_one_thread_each(self, monkeypatch):
        counts = []
        monkeypatch.setattr(torch, "set_num_threads", counts.append)
        policy = ForwardThreads(1)
        policy._running = 3  # three forwards already running
        policy.wrap(lambda items: items)([])
        assert counts == [1] and policy._running == 3
        with pytest.raises(ValueError, match="threads"):
            ForwardThreads(0)


class TestAdmission:
    def test_refuses_beyond_the_limit_and_recovers_after_release(self):
        admission = Admission(2)
        with admission.admit(), admission.admit(), pytest.raises(Unavailable, match="capacity"), admission.admit():
            pass
        with admission.admit():
            assert admission.active == 1
        assert admission.active == 0

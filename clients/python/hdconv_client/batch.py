"""Run many pairs through the service with a bounded number of requests in flight and a progress bar.

Two pipelines are ready-made: :func:`register_sequence` (every consecutive scan pair of a sequence, e.g. a
LiDAR or RGB-D scan) and :func:`essential_pairs` (every image pair of an SfM match list). Both return plain
dict rows (JSON-ready; :func:`write_jsonl` writes them) and, by default, record a failed pair in its row
instead of losing the others. :func:`run_concurrently` / :func:`arun_concurrently` are the general tools.

Bounding the in-flight requests matters: the server answers 503 once its queue is full, so sending a whole
sequence at once only buys retries. A few requests per replica keep its batcher fed.
"""

from __future__ import annotations

import asyncio
import json
import os
from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from tqdm.auto import tqdm

from . import _constants as C
from ._sync import Client
from .errors import APIStatusError, HdconvError
from .io import read_point_cloud
from .types import EssentialResult, RegistrationResult

__all__ = [
    "arun_concurrently",
    "chain_transforms",
    "error_record",
    "essential_pairs",
    "register_sequence",
    "run_concurrently",
    "write_jsonl",
]

X = TypeVar("X")
R = TypeVar("R")

# Failures of one item that must not abort the others: the server's answer, bad input, an unreadable file.
_ITEM_ERRORS = (HdconvError, ValueError, OSError)
# Per-point arrays left out of the rows unless include_arrays=True: large, and rarely what a pipeline stores.
_ARRAY_FIELDS = ("inlier_probability", "inliers", "correspondences", "points1", "points2")


def _check_in_flight(max_in_flight: int) -> int:
    if isinstance(max_in_flight, bool) or not isinstance(max_in_flight, int) or max_in_flight < 1:
        raise ValueError(f"max_in_flight must be an integer >= 1, got {max_in_flight!r}")
    return max_in_flight


def run_concurrently(
    fn: Callable[[X], R],
    items: Iterable[X],
    *,
    max_in_flight: int = C.DEFAULT_MAX_IN_FLIGHT,
    progress: bool = True,
    desc: str | None = None,
    raise_errors: bool = False,
    on_result: Callable[[int, R | Exception], None] | None = None,
) -> list[R | Exception]:
    """Call ``fn`` on every item from a pool of ``max_in_flight`` threads (so at most that many requests).

    A :class:`Client` is safe to share between the threads (one connection pool). Threads rather than an
    event loop so that this works inside Jupyter and other running loops.

    Args:
        fn: called once per item, e.g. ``lambda pair: client.essential_correspondences(*pair, K1=K)``.
        items: the inputs (materialized into a list first).
        max_in_flight: most calls running at once (>= 1).
        progress: show a tqdm bar (it goes to stderr).
        desc: the bar's label.
        raise_errors: False: an item that raises HdconvError, ValueError or OSError gets the exception in its
            slot and the others go on; True: the first such error cancels the pending items and is raised.
        on_result: called in the calling thread with ``(index, result or exception)`` as each item finishes,
            e.g. to save results as they come (a resumable pipeline); the returned list then holds None in
            their place, so that memory stays bounded. An exception it raises cancels the pending items.

    Returns:
        One entry per item, in input order: ``fn``'s result or, with ``raise_errors=False``, the exception
        (None for every item passed to ``on_result``).
    """
    work = list(items)
    results: list[Any] = [None] * len(work)
    with (
        ThreadPoolExecutor(max_workers=_check_in_flight(max_in_flight)) as pool,
        tqdm(total=len(work), desc=desc, disable=not progress) as bar,
    ):
        futures = {pool.submit(fn, item): index for index, item in enumerate(work)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)  # each as it finishes
                for future in done:
                    error = future.exception()
                    if error is not None and not (isinstance(error, _ITEM_ERRORS) and not raise_errors):
                        raise error
                    outcome = future.result() if error is None else error
                    if on_result is not None:
                        on_result(futures[future], outcome)
                    else:
                        results[futures[future]] = outcome
                    bar.update(1)
        except BaseException:
            # The first error (or Ctrl-C, or on_result's) stops the run: queued items are dropped instead of
            # being sent after the caller has given up on them.
            for other in pending:
                other.cancel()
            raise
    return results


async def arun_concurrently(
    fn: Callable[[X], Awaitable[R]],
    items: Iterable[X],
    *,
    max_in_flight: int = C.DEFAULT_MAX_IN_FLIGHT,
    progress: bool = True,
    desc: str | None = None,
    raise_errors: bool = False,
) -> list[R | Exception]:
    """Asyncio twin of :func:`run_concurrently` for :class:`AsyncClient` coroutines.

    Args:
        fn: coroutine function called once per item, e.g. ``lambda p: client.subspace_detect(p, kind="line")``.
        items, max_in_flight, progress, desc, raise_errors: as for :func:`run_concurrently`.

    Returns:
        One entry per item, in input order: the result or, with ``raise_errors=False``, the exception.
    """
    work = list(items)
    gate = asyncio.Semaphore(_check_in_flight(max_in_flight))

    with tqdm(total=len(work), desc=desc, disable=not progress) as bar:

        async def one(item: X) -> Any:
            async with gate:
                try:
                    return await fn(item)
                except _ITEM_ERRORS as error:
                    if raise_errors:
                        raise
                    return error
                finally:
                    bar.update(1)

        return list(await asyncio.gather(*(one(item) for item in work)))


def error_record(error: Exception) -> dict[str, Any]:
    """A failed item as a JSON-ready dict: ``{"type", "message", "status_code", "request_id"}``.

    ``status_code`` and ``request_id`` are None unless the server answered with an error status.
    """
    status = error.status_code if isinstance(error, APIStatusError) else None
    request_id = error.request_id if isinstance(error, APIStatusError) else None
    message = error.message if isinstance(error, HdconvError) else str(error)
    return {"type": type(error).__name__, "message": message, "status_code": status, "request_id": request_id}


def _row(keys: Mapping[str, Any], outcome: Any, include_arrays: bool) -> dict[str, Any]:
    row = dict(keys)
    if isinstance(outcome, Exception):
        row["error"] = error_record(outcome)
        return row
    data = outcome.to_dict()
    if not include_arrays:
        for name in _ARRAY_FIELDS:
            data.pop(name, None)
    row.update(data)
    row["error"] = None
    return row


def _label(item: Any, index: int) -> str:
    return os.fspath(item) if isinstance(item, (str, os.PathLike)) else f"#{index}"


def _rows(
    one: Callable[[X], Any],
    items: Sequence[X],
    keys: Callable[[X], Mapping[str, Any]],
    *,
    desc: str,
    max_in_flight: int,
    progress: bool,
    include_arrays: bool,
    raise_errors: bool,
) -> list[dict[str, Any]]:
    """``one`` on every item through :func:`run_concurrently`, each outcome a row keyed by ``keys(item)``."""
    outcomes = run_concurrently(one, items, max_in_flight=max_in_flight, progress=progress, desc=desc,
                                raise_errors=raise_errors)
    return [_row(keys(item), outcome, include_arrays) for item, outcome in zip(items, outcomes, strict=True)]


def register_sequence(
    client: Client,
    scans: Sequence[str | os.PathLike[str] | np.ndarray],
    *,
    voxel_size: float,
    estimator: str | None = None,
    refine: str | None = None,
    model: str | None = None,
    max_in_flight: int = C.DEFAULT_MAX_IN_FLIGHT,
    progress: bool = True,
    include_arrays: bool = False,
    raise_errors: bool = False,
) -> list[dict[str, Any]]:
    """Register every consecutive scan pair of a sequence with ``/v1/registration/pointclouds``.

    Row i registers scan i + 1 (source) onto scan i (target), so its ``transform`` is ``T_i_(i+1)`` and
    :func:`chain_transforms` turns the rows into poses of every scan in scan 0's frame.

    Args:
        client: a :class:`Client` (shared by the worker threads).
        scans: point cloud files (read with :func:`hdconv_client.io.read_point_cloud` in the workers, so
            at most ``2 * max_in_flight`` clouds are in memory) or float [N_i, 3] arrays, in metres.
        voxel_size, estimator, refine, model: as for :meth:`Client.registration_pointclouds`.
        max_in_flight: requests at once (>= 1).
        progress: show a tqdm bar.
        include_arrays: keep the per-match arrays (``correspondences``, ``inliers``, ...) in the rows.
        raise_errors: raise the first failure instead of recording it in its row.

    Returns:
        ``len(scans) - 1`` rows ``{"index", "source", "target", "transform" (4x4 lists or None),
        "num_correspondences", "num_inliers", "reason", "model", "timing_ms", "error"}``; ``source`` /
        ``target`` are the file names (``"#i"`` for arrays); ``error`` is None or :func:`error_record`.

    Raises:
        ValueError: for fewer than two scans or a bad ``voxel_size`` (before anything is sent).
    """
    if len(scans) < 2:
        raise ValueError(f"scans must hold at least two scans, got {len(scans)}")
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size!r}")

    def load(scan: Any) -> np.ndarray:
        return scan if isinstance(scan, np.ndarray) else read_point_cloud(scan)

    def one(index: int) -> RegistrationResult:
        return client.registration_pointclouds(load(scans[index + 1]), load(scans[index]), voxel_size=voxel_size,
                                               estimator=estimator, refine=refine, model=model)

    def keys(index: int) -> dict[str, Any]:
        return {"index": index, "source": _label(scans[index + 1], index + 1), "target": _label(scans[index], index)}

    return _rows(one, range(len(scans) - 1), keys, desc="register", max_in_flight=max_in_flight,
                 progress=progress, include_arrays=include_arrays, raise_errors=raise_errors)


def chain_transforms(rows: Sequence[Mapping[str, Any]]) -> list[np.ndarray | None]:
    """Poses of every scan in scan 0's frame from :func:`register_sequence` rows.

    Args:
        rows: rows whose ``transform`` is ``T_i_(i+1)`` (4x4 nested lists or array) or None.

    Returns:
        ``len(rows) + 1`` float64 [4, 4] poses ``T_0_i = T_0_1 @ T_1_2 @ ... @ T_(i-1)_i`` (the first is the
        identity); every pose after a missing transform is None, since the chain is broken there.
    """
    poses: list[np.ndarray | None] = [np.eye(4)]
    for row in rows:
        previous, step = poses[-1], row.get("transform")
        poses.append(
            None if previous is None or step is None else previous @ np.asarray(step, dtype=np.float64)
        )
    return poses


def essential_pairs(
    client: Client,
    pairs: Sequence[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
    *,
    K: np.ndarray | Mapping[str, np.ndarray],
    image_dir: str | os.PathLike[str] | None = None,
    dist: np.ndarray | Mapping[str, np.ndarray] | None = None,
    max_features: int | None = None,
    estimator: str | None = None,
    threshold: float | None = None,
    model: str | None = None,
    max_in_flight: int = C.DEFAULT_MAX_IN_FLIGHT,
    progress: bool = True,
    include_arrays: bool = False,
    raise_errors: bool = False,
) -> list[dict[str, Any]]:
    """Relative pose of every image pair of an SfM match list with ``/v1/essential/images``.

    Args:
        client: a :class:`Client` (shared by the worker threads).
        pairs: ``(image1, image2)`` names or paths, e.g. from :func:`hdconv_client.io.read_pairs`.
        K: one float [3, 3] intrinsics matrix for every image, or a mapping image name -> [3, 3].
        image_dir: folder that relative names are resolved against (None: the current directory).
        dist: OpenCV distortion coefficients for every image, a mapping name -> coefficients, or None.
        max_features, estimator, threshold, model: as for :meth:`Client.essential_images`.
        max_in_flight: requests at once (>= 1).
        progress: show a tqdm bar.
        include_arrays: keep the matches (``points1``, ``points2``) and per-match arrays in the rows.
        raise_errors: raise the first failure instead of recording it in its row.

    Returns:
        One row per pair ``{"image1", "image2", "essential", "rotation", "translation" (lists or None),
        "num_correspondences", "num_inliers", "reason", "model", "timing_ms", "error"}`` in input order;
        ``x_cam2 = R @ x_cam1 + t`` with unit ``t``.
    """
    root = Path(image_dir) if image_dir is not None else None

    def lookup(table: Any, name: str, what: str) -> Any:
        if isinstance(table, Mapping):
            if name not in table:
                raise ValueError(f"{what}: no entry for image {name!r}")
            return table[name]
        return table

    def one(pair: tuple[Any, Any]) -> EssentialResult:
        first, second = (os.fspath(name) for name in pair)
        paths = [root / name if root is not None else Path(name) for name in (first, second)]
        return client.essential_images(
            paths[0], paths[1], K1=lookup(K, first, "K"), K2=lookup(K, second, "K"), dist1=lookup(dist, first, "dist"),
            dist2=lookup(dist, second, "dist"), max_features=max_features, estimator=estimator, threshold=threshold,
            model=model)

    def keys(pair: tuple[Any, Any]) -> dict[str, Any]:
        return {"image1": os.fspath(pair[0]), "image2": os.fspath(pair[1])}

    return _rows(one, pairs, keys, desc="essential", max_in_flight=max_in_flight, progress=progress,
                 include_arrays=include_arrays, raise_errors=raise_errors)


def write_jsonl(rows: Iterable[Mapping[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Write rows as JSON Lines (one JSON object per line), the format most pipeline tools stream.

    Returns:
        The path written.
    """
    target = Path(path)
    with target.open("w") as handle:
        for row in rows:
            handle.write(json.dumps(row) + "\n")
    return target

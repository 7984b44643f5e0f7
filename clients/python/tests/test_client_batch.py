"""Tests of hdconv_client.batch: bounded concurrency, order, error records, pose chaining, and the two
ready-made pipelines against the real server."""

from __future__ import annotations

import asyncio
import json
import threading

import numpy as np
import pytest

from hdconv_client.batch import (
    arun_concurrently,
    chain_transforms,
    error_record,
    essential_pairs,
    register_sequence,
    run_concurrently,
    write_jsonl,
)
from hdconv_client.errors import BadRequestError, HdconvError


def _rigid(angle: float, shift: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [shift, 0.0, 0.5 * shift]
    return T


class TestRunConcurrently:
    def test_reaches_but_never_exceeds_max_in_flight(self):
        limit = 3
        lock = threading.Lock()
        active = [0, 0]  # current, peak
        # The barrier only opens once `limit` calls run at the same time (a hang, then BrokenBarrierError,
        # if the pool ran fewer); the counter shows it never runs more.
        barrier = threading.Barrier(limit, timeout=10)

        def work(item: int) -> int:
            with lock:
                active[0] += 1
                active[1] = max(active[1], active[0])
            barrier.wait()
            with lock:
                active[0] -= 1
            return item * item

        results = run_concurrently(work, range(3 * limit), max_in_flight=limit, progress=False)
        assert results == [i * i for i in range(3 * limit)]
        assert active[1] == limit

    def test_failed_items_recorded_in_place(self):
        def work(item: int) -> int:
            if item == 2:
                raise ValueError("bad item")
            return item

        results = run_concurrently(work, range(4), max_in_flight=2, progress=False)
        assert results[:2] == [0, 1] and results[3] == 3
        assert isinstance(results[2], ValueError)

    def test_raise_errors_raises_the_failure(self):
        def work(item: int) -> int:
            raise BadRequestError("nope", status_code=400)

        with pytest.raises(BadRequestError, match="nope"):
            run_concurrently(work, range(5), max_in_flight=2, progress=False, raise_errors=True)

    def test_programming_errors_are_never_swallowed(self):
        def work(item: int) -> int:
            raise KeyError("bug")

        with pytest.raises(KeyError):
            run_concurrently(work, range(2), progress=False)

    def test_on_result_sees_each_item_as_it_finishes(self):
        # Item 1 only finishes once on_result has seen item 0: a pool that reported results only when all
        # items were done (resumable pipelines would then save nothing until the end) fails on the timeout.
        first_seen = threading.Event()
        seen = []

        def work(item: int) -> int:
            if item == 1 and not first_seen.wait(timeout=30):
                raise AssertionError("on_result was not called before the other items finished")
            return item * 10

        def on_result(index: int, outcome: object) -> None:
            seen.append((index, outcome))
            if index == 0:
                first_seen.set()

        results = run_concurrently(work, range(2), max_in_flight=2, progress=False, on_result=on_result,
                                   raise_errors=True)
        assert seen == [(0, 0), (1, 10)]
        assert results == [None, None]  # handed to on_result, not kept

    def test_on_result_error_cancels_pending(self):
        calls = []

        def work(item: int) -> int:
            calls.append(item)
            return item

        def on_result(index: int, outcome: object) -> None:
            raise OSError("disk full")

        with pytest.raises(OSError, match="disk full"):
            run_concurrently(work, range(50), max_in_flight=1, progress=False, on_result=on_result)
        assert len(calls) < 50

    @pytest.mark.parametrize("limit", [0, -1, 1.5])
    def test_max_in_flight_validated(self, limit):
        with pytest.raises(ValueError, match="max_in_flight"):
            run_concurrently(lambda x: x, [1], max_in_flight=limit, progress=False)


class TestArunConcurrently:
    def test_order_and_bound(self):
        limit = 2
        active = [0, 0]

        async def work(item: int) -> int:
            active[0] += 1
            active[1] = max(active[1], active[0])
            await asyncio.sleep(0)  # yield so that the other coroutines get to start
            await asyncio.sleep(0)
            active[0] -= 1
            return -item

        results = asyncio.run(arun_concurrently(work, range(7), max_in_flight=limit, progress=False))
        assert results == [-i for i in range(7)] and active[1] == limit

    def test_failed_items_recorded(self):
        async def work(item: int) -> int:
            if item:
                raise HdconvError("down")
            return 0

        results = asyncio.run(arun_concurrently(work, [0, 1], progress=False))
        assert results[0] == 0 and isinstance(results[1], HdconvError)


class TestChainTransforms:
    def test_composes_relative_transforms(self):
        steps = [_rigid(0.1, 1.0), _rigid(-0.3, 0.2), _rigid(0.05, -0.4)]
        poses = chain_transforms([{"transform": step.tolist()} for step in steps])
        assert len(poses) == 4
        np.testing.assert_allclose(poses[0], np.eye(4))
        np.testing.assert_allclose(poses[3], steps[0] @ steps[1] @ steps[2], atol=1e-12)
        # a point of scan 3 mapped into scan 0's frame step by step
        x3 = np.array([0.3, -0.2, 1.0, 1.0])
        np.testing.assert_allclose(poses[3] @ x3, steps[0] @ (steps[1] @ (steps[2] @ x3)), atol=1e-12)

    def test_missing_transform_breaks_the_chain(self):
        poses = chain_transforms([{"transform": np.eye(4)}, {"transform": None}, {"transform": np.eye(4)}])
        assert poses[2] is None and poses[3] is None and poses[1] is not None


class TestErrorRecord:
    def test_status_error_fields(self):
        error = BadRequestError("K1 is singular", status_code=400, request_id="r9")
        assert error_record(error) == {
            "type": "BadRequestError",
            "message": "K1 is singular",
            "status_code": 400,
            "request_id": "r9",
        }

    def test_local_error_has_no_status(self):
        record = error_record(FileNotFoundError("a.png"))
        assert record["status_code"] is None and record["type"] == "FileNotFoundError"


class TestWriteJsonl:
    def test_one_object_per_line(self, tmp_path):
        rows = [{"index": 0, "transform": None}, {"index": 1, "error": {"type": "X"}}]
        path = write_jsonl(rows, tmp_path / "out.jsonl")
        assert [json.loads(line) for line in path.read_text().splitlines()] == rows


class TestRegisterSequence:
    def test_consecutive_pairs_and_recorded_failure(self, client, tmp_path):
        import open3d as o3d

        rng = np.random.default_rng(90)
        base = rng.uniform(-1, 1, size=(1500, 3))
        paths = []
        for i in range(3):
            path = tmp_path / f"scan{i}.ply"
            o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(base)))
            paths.append(path)
        missing = tmp_path / "scan3.ply"  # recorded as a failure of the last pair, the others go on
        rows = register_sequence(client, [*paths, missing], voxel_size=0.1, max_in_flight=2, progress=False)
        assert [(row["source"], row["target"]) for row in rows] == [
            (str(paths[1]), str(paths[0])),
            (str(paths[2]), str(paths[1])),
            (str(missing), str(paths[2])),
        ]
        assert rows[2]["error"]["type"] == "FileNotFoundError" and rows[0]["error"] is None
        assert "correspondences" not in rows[0]  # compact rows by default
        json.dumps(rows)  # plain JSON
        poses = chain_transforms(rows)
        assert poses[3] is None and poses[2].shape == (4, 4)


class TestEssentialPairs:
    def test_match_list_rows(self, client, tmp_path):
        import cv2
        from client_scenes import K, textured_pair

        image1, image2, _ = textured_pair(np.random.default_rng(91))
        cv2.imwrite(str(tmp_path / "a.png"), image1)
        cv2.imwrite(str(tmp_path / "b.png"), image2)
        pairs = [("a.png", "b.png"), ("b.png", "a.png"), ("a.png", "missing.png")]
        rows = essential_pairs(client, pairs, K=K, image_dir=tmp_path, max_features=500, progress=False)
        assert [(row["image1"], row["image2"]) for row in rows] == pairs
        assert rows[0]["error"] is None and rows[0]["num_correspondences"] > 0
        assert rows[2]["error"]["type"] == "FileNotFoundError"

    def test_per_image_intrinsics_lookup(self, client, tmp_path):
        from client_scenes import K

        rows = essential_pairs(
            client, [("x.png", "y.png")], K={"x.png": K}, image_dir=tmp_path, progress=False
        )
        assert rows[0]["error"]["type"] == "ValueError" and "'y.png'" in rows[0]["error"]["message"]

"""Hardening (issue 18), against real uvicorn servers: refusals before the body is read, the time budget (504),
validation of what would fail later (tiny voxels, grid range, downsampled size), keep-alive after every
error, a poisoned item that leaves its batch intact, 500s that keep the connection, and a batcher whose dead
worker is restarted while /readyz says so.

No test waits on a timing window: batches run when they are full (``batching_server``), budgets and body
timeouts are awaited to their end, and states are polled until they hold.
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time

import httpx
import numpy as np
import pytest
import uvicorn

import service.routers.registration as route
from service.app import create_app
from service.settings import Settings
from tests.service.conftest import API_KEY, BATCH, RawConnection, concurrently, forwards, free_port
from tests.service.scenes import encode, registration_scene

REG = "/v1/registration/correspondences"
CLOUDS = "/v1/registration/pointclouds"
KEY = {"X-API-Key": API_KEY}
JSON = {"content-type": "application/json"}


def reg_body(seed: int, n: int = 40, **options) -> dict:
    scene = registration_scene(seed=seed, n=n)
    return {"source": scene.source.tolist(), "target": scene.target.tolist(), "voxel_size": 0.05,
            "threshold": 0.0, **options}


def address(server) -> tuple[str, int]:
    host, port = server.base_url.removeprefix("http://").split(":")
    return host, int(port)


def send_head(server, method: str, path: str, headers: dict[str, str], body_part: bytes = b"") -> socket.socket:
    """Open a socket and send the request line and headers (and optionally the start of the body) only."""
    sock = socket.create_connection(address(server), timeout=30)
    lines = [f"{method} {path} HTTP/1.1", f"Host: {address(server)[0]}"] + [f"{k}: {v}" for k, v in headers.items()]
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode() + body_part)
    return sock


def read_response(sock: socket.socket) -> tuple[int, dict[str, str], dict]:
    response = http.client.HTTPResponse(sock)
    response.begin()
    return response.status, {k.lower(): v for k, v in response.getheaders()}, json.loads(response.read())


class TestRefuseBeforeReading:
    def test_a_missing_key_is_401_while_the_body_is_still_unsent(self, strict_server):
        # Only the headers go out; the server must answer from them, or this read times out (30 s).
        sock = send_head(strict_server, "POST", REG, {"Content-Type": "application/json", "Content-Length": "900000"})
        with sock:
            status, headers, body = read_response(sock)
        assert status == 401 and body["field"] == "authorization"
        assert headers["www-authenticate"] == "Bearer"

    def test_invalid_json_with_a_wrong_key_is_401_not_422(self, strict_server):
        with strict_server.client(headers={"X-API-Key": "wrong"}) as client:
            response = client.post(REG, content=b'{"source": [', headers=JSON)
        assert response.status_code == 401, response.text

    def test_a_declared_oversize_body_is_413_before_it_is_sent_and_closes(self, strict_server):
        sock = send_head(strict_server, "POST", REG, {**KEY, **JSON, "Content-Length": "5000000"})
        with sock:
            status, headers, body = read_response(sock)
        assert status == 413 and body["field"] == "body"
        assert headers["connection"] == "close"  # 5 MB left unread is not worth reading to keep the connection

    def test_a_body_sent_too_slowly_is_cut_off_with_408(self, quiet_server):
        # Half the body, then nothing: the quiet server's HDCONV_BODY_TIMEOUT_S (3 s) ends the wait.
        payload = json.dumps(reg_body(0)).encode()
        sock = send_head(quiet_server, "POST", REG, {**JSON, "Content-Length": str(len(payload))},
                         payload[: len(payload) // 2])
        with sock:
            status, headers, body = read_response(sock)
        assert status == 408 and body["field"] == "body" and "HDCONV_BODY_TIMEOUT_S" in body["detail"]
        assert headers["connection"] == "close"

    def test_a_bad_client_timeout_header_is_400_naming_it(self, strict_client):
        response = strict_client.post(REG, json=reg_body(0), headers={"X-Request-Timeout": "soon"})
        assert response.status_code == 400 and response.json()["field"] == "x-request-timeout"


NOT_UTF8 = b'{"source": "\xff\xfe", "target": [], "voxel_size": 0.05}'
# (id, method, path, body bytes, extra headers, status): each on one connection, then /healthz on the same one.
KEEP_ALIVE_CASES = [
    ("400-nan", "POST", REG, json.dumps(reg_body(1) | {"source": [[float("nan"), 0, 0]] * 40}).encode(), {}, 400),
    ("400-tiny-voxel", "POST", CLOUDS, json.dumps(reg_body(2) | {"voxel_size": 1e-12}).encode(), {}, 400),
    ("400-grid-range", "POST", REG, json.dumps(reg_body(3) | {"voxel_size": 1e-16}).encode(), {}, 400),
    ("401-wrong-key", "POST", REG, json.dumps(reg_body(4)).encode(), {"X-API-Key": "wrong"}, 401),
    ("404", "GET", "/v1/nothing", None, {}, 404),
    ("405", "GET", REG, None, {}, 405),
    ("413-points", "POST", REG, json.dumps(reg_body(5) | {"source": encode(np.zeros((5001, 3))),
                                                           "target": encode(np.zeros((5001, 3)))}).encode(), {}, 413),
    ("415", "POST", REG, json.dumps(reg_body(6)).encode(), {"content-type": "text/plain"}, 415),
    ("422-invalid-json", "POST", REG, b'{"source": [', {}, 422),
    ("422-not-utf8", "POST", REG, NOT_UTF8, {}, 422),
    ("503-no-model", "POST", "/v1/subspace/detect",
     json.dumps({"points": np.zeros((10, 4)).tolist(), "kind": "plane"}).encode(), {}, 503),
]


class TestKeepAlive:
    @pytest.mark.parametrize("method, path, body, headers, status", [c[1:] for c in KEEP_ALIVE_CASES],
                             ids=[c[0] for c in KEEP_ALIVE_CASES])
    def test_the_connection_survives_the_error(self, strict_server, method, path, body, headers, status):
        connection = RawConnection(strict_server)
        try:
            got, response_headers, payload = connection.request(method, path, body, {**KEY, **JSON, **headers})
            assert got == status, payload
            assert "close" not in response_headers.get("connection", "")
            assert connection.still_open()
            again, _, _ = connection.request("GET", "/healthz")
            assert again == 200 and connection.still_open()
        finally:
            connection.close()

    def test_a_non_utf8_body_is_a_422_naming_the_body(self, strict_client):
        response = strict_client.post(REG, content=NOT_UTF8, headers=JSON)
        assert response.status_code == 422, response.text
        assert "UTF-8" in response.json()["detail"][0]["ctx"]["error"]


class TestRouteValidation:
    def test_a_tiny_voxel_on_raw_clouds_is_400_naming_voxel_size(self, strict_client):
        response = strict_client.post(CLOUDS, json=reg_body(7) | {"voxel_size": 1e-12})
        assert response.status_code == 400, response.text
        assert response.json()["field"] == "voxel_size" and "too small" in response.json()["detail"]

    def test_grid_coordinates_beyond_the_engine_range_are_400_naming_voxel_size(self, strict_client):
        response = strict_client.post(REG, json=reg_body(8) | {"voxel_size": 1e-16})
        assert response.status_code == 400, response.text
        assert response.json()["field"] == "voxel_size" and "range" in response.json()["detail"]

    def test_too_many_points_after_downsampling_is_413_before_features_run(self, strict_client):
        # 3,000 distinct points at a 1 mm voxel keep 3,000 voxels: over the strict server's 2,000.
        cloud = np.random.default_rng(0).uniform(0, 1, (3000, 3))
        response = strict_client.post(CLOUDS, json={"source": encode(cloud), "target": encode(cloud[:100]),
                                                    "voxel_size": 0.001})
        assert response.status_code == 413, response.text
        assert response.json()["field"] == "source" and "HDCONV_MAX_CLOUD_POINTS" in response.json()["detail"]

    def test_every_point_in_one_voxel_is_200_with_a_null_transform_and_a_reason(self, client):
        cloud = np.random.default_rng(1).uniform(0, 0.01, (200, 3))
        response = client.post(CLOUDS, json={"source": encode(cloud), "target": encode(cloud), "voxel_size": 0.5})
        assert response.status_code == 200, response.text
        assert response.json()["transform"] is None and "match" in response.json()["reason"]


class TestTimeBudget:
    def test_a_request_past_its_budget_gets_504_and_its_queued_item_is_never_computed(self, batching_server):
        # Alone it can never fill a batch of BATCH, so it waits until its 1 s budget runs out.
        with batching_server.client() as client:
            before = forwards(client)
            connection = RawConnection(batching_server)
            try:
                status, _, payload = connection.request("POST", REG, json.dumps(reg_body(9)).encode(),
                                                        {**JSON, "X-Request-Timeout": "1"})
                assert status == 504, payload
                assert "budget" in json.loads(payload)["detail"]
                assert connection.still_open() and connection.request("GET", "/healthz")[0] == 200
            finally:
                connection.close()
            # BATCH fresh requests fill exactly one forward: had the abandoned item stayed queued, it would have
            # taken a place in it and one of these would be left waiting (504).
            results = concurrently(batching_server, [reg_body(100 + i) for i in range(BATCH)], timeout_s=120)
            assert [r.status_code for r in results] == [200] * BATCH
            after = forwards(client)
        assert (after[0] - before[0], after[1] - before[1]) == (1, BATCH)


class TestPoisonedBatch:
    def test_a_poisoned_item_is_refused_alone_and_its_neighbours_share_one_intact_forward(
            self, batching_server, client):
        bodies = [reg_body(200 + i, n=60 + 10 * i) for i in range(BATCH)]
        poisoned = reg_body(299) | {"voxel_size": 1e-16}  # grid coordinates ~1e16: beyond the engine's 2^52
        alone = [client.post(REG, json=b).json() for b in bodies]  # the default server, one at a time
        with batching_server.client() as metrics:
            before = forwards(metrics)
            *together, refused = concurrently(batching_server, bodies + [poisoned], timeout_s=120)
            after = forwards(metrics)
        assert refused.status_code == 400 and refused.json()["field"] == "voxel_size", refused.text
        assert (after[0] - before[0], after[1] - before[1]) == (1, BATCH)  # one forward, nothing rerun
        for response, reference in zip(together, alone, strict=True):
            assert response.status_code == 200, response.text
            np.testing.assert_allclose(response.json()["inlier_probability"], reference["inlier_probability"],
                                       rtol=1e-5, atol=1e-6)
        assert "retrying items alone" not in batching_server.log()


# ------------------------------------------------------------------------------ in-process uvicorn server


class InProcessServer:
    """``create_app`` under a real uvicorn server on a thread of this process, so the test can reach the app
    (add a failing route, break a batcher) while talking HTTP to it."""

    def __init__(self, checkpoint_dir) -> None:


        self.port = free_port()
        self.app = create_app(Settings(checkpoint_dir=checkpoint_dir, port=self.port, estimator_threads=1,
                                       batch_delay_ms=0))
        config = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_config=None, lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.base_url = f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> InProcessServer:
        self.thread.start()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.base_url}/readyz", timeout=5).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise AssertionError("in-process server not ready within 120 s")

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(60)


@pytest.fixture(scope="module")
def in_process(checkpoint_dir):
    with InProcessServer(checkpoint_dir) as running:
        yield running


def wait_until(predicate, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


class TestInternalErrors:
    def test_a_bug_is_a_500_with_the_request_id_and_the_connection_stays_open(self, in_process):
        async def broken() -> dict:
            raise RuntimeError("a bug, not the client's input")

        in_process.app.add_api_route("/test/broken", broken, methods=["GET"])
        connection = RawConnection(in_process)
        try:
            status, headers, payload = connection.request("GET", "/test/broken", headers={"X-Request-ID": "bug-1"})
            assert status == 500 and json.loads(payload)["request_id"] == "bug-1"
            assert connection.still_open()
            assert connection.request("GET", "/healthz")[0] == 200 and connection.still_open()
        finally:
            connection.close()


class TestSupervisedBatcher:
    def test_readyz_is_503_while_the_worker_is_dead_and_200_once_it_is_restarted(self, in_process):
        batcher = in_process.app.state.batchers["line-d4-test"]
        original = batcher._take
        broken = threading.Event()
        broken.set()

        def take(now):
            if broken.is_set():
                raise RuntimeError("bug in the batching loop")
            return original(now)

        batcher._take = take
        try:
            result: dict = {}

            def request():
                result["response"] = httpx.post(f"{in_process.base_url}/v1/subspace/detect", timeout=60,
                                                json={"points": np.zeros((10, 4)).tolist(), "kind": "line"})

            thread = threading.Thread(target=request)
            thread.start()
            wait_until(lambda: batcher.restarts >= 1)  # the queued item made the loop crash
            ready = httpx.get(f"{in_process.base_url}/readyz", timeout=10)
            assert ready.status_code == 503 and ready.json()["status"] == "degraded", ready.text
            assert "line-d4-test" in ready.json()["detail"]
            broken.clear()  # the next restart succeeds, and serves the item still queued
            thread.join(60)
            assert result["response"].status_code == 200, result["response"].text
            wait_until(lambda: httpx.get(f"{in_process.base_url}/readyz", timeout=10).status_code == 200)
        finally:
            batcher._take = original


class TestAbandonedWork:
    def test_an_estimator_job_still_queued_when_the_budget_runs_out_never_runs(self, in_process, monkeypatch):
        # The only estimator thread is held by a blocker, so the request's estimate job waits in the queue;
        # the 504 at its 10 s budget must take the job out, so it never runs once the thread is free.

        calls = []
        original = route.estimate_correspondences

        def counting(*args, **kwargs):
            calls.append(1)
            return original(*args, **kwargs)

        monkeypatch.setattr(route, "estimate_correspondences", counting)
        executor = in_process.app.state.estimator_executor
        release = threading.Event()
        blocker = executor.submit(release.wait, 120)
        queued = threading.Event()

        def watch():  # records that the request's job did reach the estimator queue
            while not release.is_set():
                if executor._work_queue.qsize() >= 1:
                    queued.set()
                    return
                time.sleep(0.005)

        watcher = threading.Thread(target=watch)
        watcher.start()
        try:
            response = httpx.post(f"{in_process.base_url}{REG}", json=reg_body(11), timeout=60,
                                  headers={"X-Request-Timeout": "10"})
        finally:
            release.set()
            watcher.join(10)
        assert response.status_code == 504, response.text
        assert queued.is_set()
        blocker.result(60)
        executor.submit(lambda: None).result(60)  # everything queued before this sentinel has run or gone
        assert calls == []


class TestAdmissionBeforeReading:
    def test_a_full_server_answers_503_while_the_body_is_still_unsent(self, in_process):
        admission = in_process.app.state.admission
        admission.active += admission.limit  # every slot taken (as by that many requests in progress)
        try:
            sock = send_head(in_process, "POST", REG, {**JSON, "Content-Length": "900000"})
            with sock:
                status, headers, body = read_response(sock)
        finally:
            admission.active -= admission.limit
        assert status == 503 and "capacity" in body["detail"], body
        assert int(headers["retry-after"]) >= 1

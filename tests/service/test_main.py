"""service.main: graceful shutdown (readiness 503 first, in-flight requests finish, queued work cancelled after the
grace period); a bad checkpoint or setting stops startup."""

from __future__ import annotations

import http.client
import json
import shutil
import signal
import socket
import threading
import time

import httpx
import pytest

from tests.service.conftest import launch, wait_for
from tests.service.scenes import registration_scene


def queue_depth(client: httpx.Client, model: str) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("hdconv_queue_depth{") and model in line:
            return float(line.split()[-1])
    return 0.0


def in_flight(client: httpx.Client) -> float:
    """Requests being served, not counting the /metrics request asking."""
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("hdconv_in_flight_requests "):
            return float(line.split()[-1]) - 1
    return 0.0


def wait_until(predicate, server, timeout_s: float = 60.0) -> None:
    """Poll until ``predicate()`` holds (a state, not a time window); fail with the server log otherwise."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, server.log()[-3000:]
        time.sleep(0.02)


def registration_body(n: int = 50) -> dict:
    scene = registration_scene(seed=0, n=n)
    return {"source": scene.source.tolist(), "target": scene.target.tolist(), "voxel_size": 0.05}


class TestGracefulShutdown:
    def test_sigterm_turns_readyz_503_refuses_new_work_and_finishes_the_in_flight_request(
            self, tmp_path, checkpoint_dir):
        server = launch(tmp_path, checkpoint_dir)
        wait_for(server)
        # The in-flight request: headers and half its body sent; the test decides when the rest goes.
        payload = json.dumps(registration_body()).encode()
        host, port = server.base_url.removeprefix("http://").split(":")
        sock = socket.create_connection((host, int(port)), timeout=60)
        head = (f"POST /v1/registration/correspondences HTTP/1.1\r\nHost: {host}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(payload)}\r\n\r\n")
        sock.sendall(head.encode() + payload[: len(payload) // 2])
        with server.client() as client:
            wait_until(lambda: in_flight(client) >= 1, server)
            server.process.send_signal(signal.SIGTERM)
            # Still listening, but no longer ready: a load balancer takes it out of rotation.
            wait_until(lambda: client.get("/readyz").status_code == 503, server)
            assert client.get("/readyz").json()["status"] == "shutting_down"
            assert client.get("/healthz").status_code == 200
            refused = client.post("/v1/registration/correspondences", json=registration_body())
            assert refused.status_code == 503 and "shutting down" in refused.json()["detail"]
            assert int(refused.headers["retry-after"]) >= 1
        sock.sendall(payload[len(payload) // 2:])
        response = http.client.HTTPResponse(sock)
        response.begin()
        result = json.loads(response.read())
        sock.close()
        assert response.status == 200, result
        assert len(result["inlier_probability"]) == 50
        assert server.process.wait(60) == 0
        log = server.log()
        assert "stopped" in log and "Finished server process" in log

    def test_after_the_grace_period_queued_work_is_cancelled_with_503(self, tmp_path, checkpoint_dir):
        # A 10-minute batching window: the request can only leave the queue by being cancelled.
        server = launch(tmp_path, checkpoint_dir, batch_delay_ms=600_000, shutdown_grace_s=1)
        wait_for(server)
        result = {}

        def request():
            with server.client(timeout=120) as client:
                result["response"] = client.post("/v1/registration/correspondences", json=registration_body())

        thread = threading.Thread(target=request)
        thread.start()
        with server.client() as client:
            wait_until(lambda: queue_depth(client, "registration-test") >= 1, server)
        server.process.send_signal(signal.SIGTERM)
        thread.join(120)
        response = result["response"]
        assert response.status_code == 503 and "shutting down" in response.json()["detail"], response.text
        assert server.process.wait(60) == 0
        log = server.log()
        assert "ended 1 request(s) with 503" in log and "stopped" in log


class TestStartupFailure:
    @pytest.fixture
    def broken_dir(self, tmp_path, checkpoint_dir):
        target = tmp_path / "checkpoints"
        shutil.copytree(checkpoint_dir, target)
        return target

    def test_tampered_checkpoint_stops_startup_naming_file_and_sha256(self, tmp_path, broken_dir):
        weights = broken_dir / "registration-test.safetensors"
        data = bytearray(weights.read_bytes())
        data[100] ^= 0x01
        weights.write_bytes(bytes(data))
        server = launch(tmp_path, broken_dir)
        assert server.process.wait(120) == 3
        log = server.log()
        assert "startup failed" in log and "registration-test.safetensors" in log and "sha256" in log
        assert "Uvicorn running" not in log  # it never listened

    @pytest.mark.parametrize("name, value", [("MAX_BATCH", "0"), ("DEVICE", "tpu")])
    def test_invalid_setting_stops_startup_naming_it(self, tmp_path, checkpoint_dir, name, value):
        server = launch(tmp_path, checkpoint_dir, **{name.lower(): value})
        assert server.process.wait(120) == 2
        assert "invalid configuration" in server.log() and name.lower() in server.log()

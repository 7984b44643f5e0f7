"""/healthz and /readyz: alive from the first moment, ready only after every checkpoint is loaded and warm."""

from __future__ import annotations

import time

import httpx
import pytest

from tests.service.conftest import STARTUP_TIMEOUT_S, TEST_MODELS, launch


@pytest.fixture(scope="module")
def warming_server(tmp_path_factory, checkpoint_dir):
    """A server whose warm-up never ends within a test (10 minutes of extra delay): it stays "warming"."""
    server = launch(tmp_path_factory.mktemp("logs"), checkpoint_dir, warmup_delay_ms=600_000)
    yield server
    server.stop()


class TestReadiness:
    def test_alive_but_not_ready_while_warming(self, warming_server):
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        with warming_server.client(timeout=5.0) as client:
            while True:  # wait until the process serves HTTP at all
                assert time.monotonic() < deadline, warming_server.log()[-3000:]
                try:
                    if client.get("/healthz").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.1)
            warming = client.get("/readyz")
            assert warming.status_code == 503 and warming.json()["status"] == "warming"
            assert int(warming.headers["retry-after"]) >= 1
            early = client.post("/v1/subspace/detect", json={"points": [[0.0] * 4] * 5, "kind": "line"})
            assert early.status_code == 503 and "warming" in early.json()["detail"]
            assert client.get("/healthz").json() == {"status": "ok"}  # alive throughout

    def test_ready_after_warm_up(self, client):
        # The default server's fixture returned only once /readyz said 200.
        ready = client.get("/readyz").json()
        assert ready["status"] == "ready" and ready["models"] == sorted(TEST_MODELS)
        assert ready["missing_tasks"] == ["plane"]
        assert client.post("/v1/subspace/detect", json={"points": [[0.0] * 4] * 5, "kind": "line"}).status_code == 200


class TestHealthz:
    def test_ok(self, client):
        response = client.get("/healthz")
        assert response.status_code == 200 and response.json() == {"status": "ok"}

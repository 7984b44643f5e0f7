"""service.observability: a request id in every response header, error body and log line of the request."""

from __future__ import annotations

import re
import time


class TestRequestId:
    def test_a_sane_client_id_is_echoed_and_logged(self, server, client):
        response = client.get("/v1/models", headers={"X-Request-ID": "trace-42.a:b"})
        assert response.headers["x-request-id"] == "trace-42.a:b"
        deadline = time.monotonic() + 10
        while "[trace-42.a:b]" not in server.log() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert re.search(r"\[trace-42\.a:b\] hdconv\.access: GET /v1/models 200", server.log())

    def test_an_unsafe_client_id_is_replaced(self, client):
        response = client.get("/healthz", headers={"X-Request-ID": "bad id\twith spaces" + "x" * 80})
        assert re.fullmatch(r"[0-9a-f]{32}", response.headers["x-request-id"])

    def test_every_response_gets_a_fresh_id(self, client):
        ids = {client.get("/healthz").headers["x-request-id"] for _ in range(3)}
        assert len(ids) == 3

    def test_error_bodies_and_their_log_lines_carry_the_id(self, server, client):
        response = client.post("/v1/subspace/detect", json={"points": [[0.0, 0.0]], "kind": "line"},
                               headers={"X-Request-ID": "bad-input-7"})
        assert response.status_code == 400 and response.json()["request_id"] == "bad-input-7"
        def lines():
            return [line for line in server.log().splitlines() if "bad-input-7" in line]

        # The access line is written after the response is sent: wait for this request's own line (the shared
        # server may already hold other requests' 400 lines for this route).
        deadline = time.monotonic() + 10
        while not any("hdconv.access" in line for line in lines()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any("hdconv.service: 400" in line for line in lines())
        assert any("hdconv.access: POST /v1/subspace/detect 400" in line for line in lines())

"""GET /metrics: Prometheus text with per-route counts and latency by status, batch sizes, queue depth, points."""

from __future__ import annotations

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families


def samples(client) -> dict[tuple[str, frozenset], float]:
    text = client.get("/metrics").text
    return {(s.name, frozenset(s.labels.items())): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}


@pytest.fixture
def client(quiet_server):
    """A client of a server no other test module sends requests to, so the counts below are exact."""
    with quiet_server.client() as http:
        yield http


class TestMetrics:
    def test_counts_requests_per_route_and_status(self, client):
        route = {("route", "/v1/subspace/detect"), ("method", "POST")}
        before = samples(client)
        client.post("/v1/subspace/detect", json={"points": np.zeros((10, 4)).tolist(), "kind": "line"})
        client.post("/v1/subspace/detect", json={"points": np.zeros((10, 7)).tolist(), "kind": "line"})  # 400
        after = samples(client)
        for status in ("200", "400"):
            key = frozenset(route | {("status", status)})
            assert after[("hdconv_requests_total", key)] - before.get(("hdconv_requests_total", key), 0) == 1
            assert after[("hdconv_request_duration_seconds_count", key)] >= 1

    def test_counts_points_and_records_batches_and_queue_depth(self, client):
        before = samples(client)
        client.post("/v1/subspace/detect", json={"points": np.zeros((25, 4)).tolist(), "kind": "line"})
        after = samples(client)
        points = ("hdconv_points_processed_total", frozenset({("route", "/v1/subspace/detect")}))
        assert after[points] - before.get(points, 0) == 25
        model = frozenset({("model", "line-d4-test")})
        assert after[("hdconv_batch_size_count", model)] - before.get(("hdconv_batch_size_count", model), 0) == 1
        assert after[("hdconv_queue_depth", model)] == 0

    def test_unknown_paths_share_one_label(self, client):
        client.get("/no/such/path")
        names = {dict(labels).get("route") for (name, labels) in samples(client) if name == "hdconv_requests_total"}
        assert "unmatched" in names and "/no/such/path" not in names

    def test_is_prometheus_text(self, client):
        response = client.get("/metrics")
        assert response.headers["content-type"].startswith("text/plain")

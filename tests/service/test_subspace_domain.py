"""/v1/subspace/detect states its domain: points outside [-1, 1]^D get 400 naming points; the OpenAPI description
and the bundled checkpoints' metadata say what each detector was trained for (issue 20)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hdcore.data.subspace import SUBSPACE_COUNTS, generate_sample
from hdcore.pipelines.subspace import DOMAIN_TOLERANCE
from tests.service.conftest import require_task

ROUTE = "/v1/subspace/detect"
CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"


@pytest.mark.parametrize("value", [1.0 + 2 * DOMAIN_TOLERANCE, -3.0])
def test_points_outside_the_cube_are_a_400_naming_points(client, value):
    points = generate_sample("line", 4, 0, num_inliers=20, num_points=40).points.astype(np.float64)
    points[7, 2] = value
    response = client.post(ROUTE, json={"points": points.tolist(), "kind": "line"})
    assert response.status_code == 400, response.text
    assert response.json()["field"] == "points" and "[-1, 1]^D" in response.json()["detail"]


def test_points_within_the_noise_tolerance_are_accepted(client):
    points = generate_sample("line", 4, 0, num_inliers=20, num_points=40).points.astype(np.float64)
    points[7, 2] = 1.0 + 0.5 * DOMAIN_TOLERANCE
    assert client.post(ROUTE, json={"points": points.tolist(), "kind": "line"}).status_code == 200


def test_openapi_description_states_the_domain_and_densities(client):
    description = client.get("/openapi.json").json()["paths"][ROUTE]["post"]["description"]
    assert "[-1, 1]^D" in description and "400" in description and "`domain`" in description
    line, plane = SUBSPACE_COUNTS["line"][32], SUBSPACE_COUNTS["plane"][32]
    assert f"| 32 | {line[0]:,} / {line[1]:,} | {plane[0]:,} / {plane[1]:,} |" in description


@pytest.mark.parametrize("name", [f"{kind}{d}d" for kind in ("line", "plane") for d in (4, 8, 16, 24, 32)])
def test_bundled_checkpoints_record_their_domain(name):
    meta = json.loads((CHECKPOINTS / f"{name}.json").read_text())
    domain = meta["domain"]
    assert domain["cube"] == [-1.0, 1.0] and domain["dimension"] == meta["dimension"]
    assert (domain["inliers"], domain["points"]) == SUBSPACE_COUNTS[meta["task"]][meta["dimension"]]
    assert domain["placement"] in ("spec", "mixed")


@pytest.mark.slow
def test_bundled_32d_line_net_finds_a_line_through_a_corner(bundled_server):
    # The spec's nets learnt that inliers lie near the centre; a line through a corner region tests the detector
    # itself. Seed 4321 is in no training, validation or test stream (those use [seed, i] sequences).

    with bundled_server.client(timeout=120) as client:
        models = [m for m in require_task(client, "line") if m["dimension"] == 32]
        if not models:
            pytest.skip("no bundled 32-D line checkpoint")
        assert models[0]["domain"]["placement"] == "mixed"
        sample = generate_sample("line", 32, 4321, placement="corner")
        response = client.post(ROUTE, json={"points": sample.points.tolist(), "kind": "line",
                                            "model": models[0]["name"]})
    assert response.status_code == 200, response.text
    predicted = np.zeros(len(sample.points), bool)
    predicted[response.json()["inliers"]] = True
    # every inlier found, at most one outlier with them (this sample: exact on our machine)
    assert (predicted & sample.labels).sum() == sample.labels.sum() and predicted.sum() <= sample.labels.sum() + 1

"""/v1/subspace/detect: the fitted line or plane on known samples, model choice by dimension, 503 without a model."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.data.subspace import generate_sample
from tests.service.conftest import require_task
from tests.service.scenes import decode, encode

ROUTE = "/v1/subspace/detect"


def distance_to_subspace(points: np.ndarray, origin: np.ndarray, basis: np.ndarray) -> np.ndarray:
    centred = points - origin
    return np.linalg.norm(centred - (centred @ basis.T) @ basis, axis=1)


class TestDetect:
    @pytest.mark.parametrize("dimension", [3, 4])
    def test_line_through_outlier_free_sample_is_recovered(self, client, dimension):
        # threshold 0: every point is an inlier, so the PCA fit is the ground-truth line up to the noise.
        sample = generate_sample("line", dimension, 0, num_inliers=300, num_points=300)
        response = client.post(ROUTE, json={"points": sample.points.tolist(), "kind": "line", "threshold": 0.0})
        assert response.status_code == 200, response.text
        result = response.json()
        assert result["model"] == f"line-d{dimension}-test"
        basis, origin = np.asarray(result["subspace"]["basis"]), np.asarray(result["subspace"]["origin"])
        assert basis.shape == (1, dimension)
        np.testing.assert_allclose(basis @ basis.T, np.eye(1), atol=1e-9)
        assert abs(abs(float(basis[0] @ sample.basis[0])) - 1) < 1e-3
        assert distance_to_subspace(sample.clean_inliers, origin, basis).max() < 0.05
        assert result["num_inliers"] == 300 and result["inliers"] == list(range(300))

    def test_base64_response_decodes_to_the_list_response(self, client):
        sample = generate_sample("line", 4, 1, num_inliers=100, num_points=200)
        listed = client.post(ROUTE, json={"points": sample.points.tolist(), "kind": "line"}).json()
        encoded = client.post(ROUTE, json={"points": encode(sample.points, "float32"), "kind": "line",
                                           "array_encoding": "base64"}).json()
        np.testing.assert_array_equal(decode(encoded["inlier_probability"]), np.float32(listed["inlier_probability"]))
        assert encoded["inliers"] == listed["inliers"]

    def test_probabilities_are_per_point_in_input_order(self, client):
        sample = generate_sample("line", 4, 2, num_inliers=50, num_points=120)
        forward = client.post(ROUTE, json={"points": sample.points.tolist(), "kind": "line"}).json()
        order = np.random.default_rng(0).permutation(120)
        shuffled = client.post(ROUTE, json={"points": sample.points[order].tolist(), "kind": "line"}).json()
        np.testing.assert_allclose(np.asarray(shuffled["inlier_probability"]),
                                   np.asarray(forward["inlier_probability"])[order], rtol=1e-5, atol=1e-6)

    def test_no_inliers_gives_null_subspace_with_a_reason(self, client):
        sample = generate_sample("line", 4, 3, num_inliers=20, num_points=40)
        result = client.post(ROUTE, json={"points": sample.points.tolist(), "kind": "line", "threshold": 1.0}).json()
        assert result["subspace"] is None and result["reason"]

    def test_dimension_without_a_model_is_a_400_naming_points(self, client):
        response = client.post(ROUTE, json={"points": np.zeros((10, 5)).tolist(), "kind": "line"})
        assert response.status_code == 400 and response.json()["field"] == "points"
        assert "served dimensions: [3, 4]" in response.json()["detail"]

    def test_task_without_a_checkpoint_answers_503(self, client):
        response = client.post(ROUTE, json={"points": np.zeros((10, 4)).tolist(), "kind": "plane"})
        assert response.status_code == 503 and "plane" in response.json()["detail"]
        assert int(response.headers["retry-after"]) >= 1


class TestDetectWithBundledModel:
    @pytest.mark.parametrize("kind", ["line", "plane"])
    def test_trained_model_finds_the_subspace_of_a_fresh_design_sample(self, bundled_server, kind):

        with bundled_server.client() as client:
            model = min(require_task(client, kind), key=lambda m: m["dimension"])
            sample = generate_sample(kind, model["dimension"], 12345)  # DESIGN.md counts, a seed no split uses
            response = client.post(ROUTE, json={"points": encode(sample.points, "float32"), "kind": kind,
                                                "model": model["name"]})
        assert response.status_code == 200, response.text
        result = response.json()
        predicted = np.zeros(len(sample.points), bool)
        predicted[result["inliers"]] = True
        recall = (predicted & sample.labels).sum() / sample.labels.sum()
        precision = (predicted & sample.labels).sum() / max(predicted.sum(), 1)
        assert recall > 0.9 and precision > 0.9, (recall, precision)
        basis, origin = np.asarray(result["subspace"]["basis"]), np.asarray(result["subspace"]["origin"])
        # Cosines of the principal angles between the fitted and the true subspace: all within 1 degree.
        cosines = np.linalg.svd(basis @ sample.basis.T, compute_uv=False)
        assert cosines.min() > np.cos(np.radians(1.0)), cosines
        assert distance_to_subspace(sample.clean_inliers, origin, basis).mean() < 0.02

"""/v1/registration/*: known transforms recovered, contract fields, both encodings, batched == unbatched."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdcore.data.scan_pairs import generate_scan_pair
from tests.service.conftest import BATCH, concurrently, forwards, require_task
from tests.service.scenes import decode, encode, registration_scene, rotation_error_deg, shape_cloud

ROUTE = "/v1/registration/correspondences"
VOXEL = 0.05


def assert_recovers(transform, T_gt, voxel: float) -> None:
    """The issue's bar: within 1 degree and one voxel."""
    T = np.asarray(transform)
    assert rotation_error_deg(T[:3, :3], T_gt[:3, :3]) < 1.0
    assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < voxel
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def body(scene, **options) -> dict:
    return {"source": scene.source.tolist(), "target": scene.target.tolist(), "voxel_size": VOXEL, **options}


class TestCorrespondences:
    @pytest.mark.parametrize("estimator", ["ransac", "fgr"])
    def test_robust_estimators_recover_a_known_transform_at_30_percent_outliers(self, client, estimator):
        # threshold 0 hands every correspondence to the estimator, so the untrained test network cannot matter.
        scene = registration_scene(seed=1, n=400, outlier_ratio=0.3)
        response = client.post(ROUTE, json=body(scene, estimator=estimator, threshold=0.0))
        assert response.status_code == 200, response.text
        assert response.json()["reason"] is None
        assert_recovers(response.json()["transform"], scene.T, VOXEL)

    def test_procrustes_on_outlier_free_correspondences_is_exact(self, client):
        scene = registration_scene(seed=2, n=200, outlier_ratio=0.0, noise=0.0)
        result = client.post(ROUTE, json=body(scene, estimator="procrustes", threshold=0.0)).json()
        np.testing.assert_allclose(result["transform"], scene.T, atol=1e-9)
        assert result["estimator"] == "procrustes" and result["safeguard_triggered"] is False

    def test_response_follows_the_contract(self, client):
        scene = registration_scene(seed=3, n=150)
        response = client.post(ROUTE, json=body(scene, threshold=0.5))
        result = response.json()
        probability = np.asarray(result["inlier_probability"])
        assert probability.shape == (150,) and np.all((probability >= 0) & (probability <= 1))
        assert result["inliers"] == np.flatnonzero(probability >= 0.5).tolist()
        assert result["num_inliers"] == len(result["inliers"])
        assert result["model"] == "registration-test"
        assert {"parse", "prepare", "queue", "network", "estimate", "total"} <= set(result["timing_ms"])
        assert result["timing_ms"]["total"] >= result["timing_ms"]["network"]
        assert len(response.headers["x-request-id"]) >= 16

    def test_estimator_none_returns_null_transform_with_a_reason(self, client):
        result = client.post(ROUTE, json=body(registration_scene(seed=4, n=50), estimator="none")).json()
        assert result["transform"] is None and "none" in result["reason"]

    @pytest.mark.parametrize("dtype", ["float32", "float64"])
    def test_base64_arrays_give_the_list_result(self, client, dtype):
        scene = registration_scene(seed=5, n=300)
        source = scene.source.astype(dtype).astype(np.float64)  # what the server sees from the encoded body
        target = scene.target.astype(dtype).astype(np.float64)
        listed = client.post(ROUTE, json={"source": source.tolist(), "target": target.tolist(), "voxel_size": VOXEL,
                                          "threshold": 0.0}).json()
        encoded = client.post(ROUTE, json={"source": encode(scene.source, dtype), "target": encode(scene.target, dtype),
                                           "voxel_size": VOXEL, "threshold": 0.0, "array_encoding": "base64"}).json()
        assert encoded["inlier_probability"]["dtype"] == "float32"
        np.testing.assert_array_equal(decode(encoded["inlier_probability"]), np.float32(listed["inlier_probability"]))
        np.testing.assert_array_equal(decode(encoded["transform"]), listed["transform"])
        assert encoded["inliers"] == listed["inliers"]

    def test_concurrent_requests_share_one_forward_and_equal_sequential_ones(self, batching_server, client):
        # The batching server runs a forward exactly when BATCH items are queued (no timing window): the BATCH
        # requests below share one forward. References: the same checkpoint on the default server, one at a time.
        scenes = [registration_scene(seed=10 + i, n=100 + 37 * i) for i in range(BATCH)]
        bodies = [body(scene, threshold=0.0) for scene in scenes]
        sequential = [client.post(ROUTE, json=b).json() for b in bodies]
        with batching_server.client() as metrics:
            before = forwards(metrics)
            batched = [response.json() for response in concurrently(batching_server, bodies, timeout_s=120)]
            after = forwards(metrics)
        assert (after[0] - before[0], after[1] - before[1]) == (1, BATCH)
        for alone, together in zip(sequential, batched, strict=True):
            np.testing.assert_allclose(together["inlier_probability"], alone["inlier_probability"], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(together["transform"], alone["transform"], atol=1e-6)
            assert together["inliers"] == alone["inliers"]


class TestCorrespondencesBatch:
    def test_results_equal_single_requests_in_item_order(self, client):
        scenes = [registration_scene(seed=20 + i, n=80 + 20 * i, outlier_ratio=0.0, noise=0.0) for i in range(3)]
        items = [body(scene, estimator="procrustes", threshold=0.0) for scene in scenes]
        response = client.post(f"{ROUTE}/batch", json={"items": items})
        assert response.status_code == 200, response.text
        results = response.json()["results"]
        assert len(results) == 3
        for scene, item, result in zip(scenes, items, results, strict=True):
            single = client.post(ROUTE, json=item).json()
            np.testing.assert_allclose(result["inlier_probability"], single["inlier_probability"], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(result["transform"], scene.T, atol=1e-9)

    def test_items_may_ask_for_different_encodings(self, client):
        scene = registration_scene(seed=30, n=60)
        results = client.post(f"{ROUTE}/batch", json={"items": [
            body(scene), body(scene, array_encoding="base64")]}).json()["results"]
        np.testing.assert_array_equal(decode(results[1]["inlier_probability"]), np.float32(results[0]["inlier_probability"]))

    def test_a_bad_item_is_a_400_naming_the_item(self, client):
        good = body(registration_scene(seed=31, n=20))
        bad = {**good, "target": good["target"][:-1]}
        response = client.post(f"{ROUTE}/batch", json={"items": [good, bad]})
        assert response.status_code == 400
        assert response.json()["field"] == "items.1.target"


class TestPointclouds:
    def test_recovers_a_known_transform_of_raw_clouds(self, client):
        source = shape_cloud(seed=0)
        R = Rotation.from_euler("zyx", [40, -25, 15], degrees=True).as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [0.2, -0.1, 0.3]
        noisy = source + np.random.default_rng(1).normal(0, 0.002, source.shape)
        target = np.random.default_rng(2).permutation(noisy @ R.T + T[:3, 3])
        response = client.post("/v1/registration/pointclouds", json={
            "source": encode(source), "target": encode(target), "voxel_size": VOXEL, "estimator": "ransac",
            "threshold": 0.0, "refine": "icp"})
        assert response.status_code == 200, response.text
        result = response.json()
        assert_recovers(result["transform"], T, VOXEL)
        pairs = np.asarray(result["correspondences"])
        assert pairs.shape == (result["num_correspondences"], 2)
        assert pairs[:, 0].max() < len(source) and pairs[:, 1].max() < len(target)
        assert len(result["inlier_probability"]) == result["num_correspondences"]
        assert result["icp"]["fitness"] > 0.5
        assert {"matching", "network", "estimate", "refine", "total"} <= set(result["timing_ms"])


class TestWithBundledModel:
    def test_correspondences_with_a_known_transform_at_50_percent_outliers_are_registered(self, bundled_server):

        # Room scale as in training (voxel 5 cm); inlier noise a fifth of a voxel. Default estimator
        # (Procrustes on the network's inliers, RANSAC safeguard) and threshold.
        scene = registration_scene(seed=77, n=3000, outlier_ratio=0.5, extent=2.0, noise=0.01)
        with bundled_server.client() as client:
            require_task(client, "registration")
            response = client.post(ROUTE, json=body(scene))
        assert response.status_code == 200, response.text
        assert_recovers(response.json()["transform"], scene.T, VOXEL)

    def test_raw_scans_of_a_fresh_synthetic_room_are_registered(self, bundled_server):

        pair = generate_scan_pair(900_003)  # outside the train (0 ...) and test (10,000,000 ...) seed ranges
        assert pair.overlap > 0.7  # precondition: a well-overlapping pair, so one voxel is a fair bar
        with bundled_server.client(timeout=120) as client:
            require_task(client, "registration")
            response = client.post("/v1/registration/pointclouds", json={
                "source": encode(pair.source), "target": encode(pair.target), "voxel_size": pair.voxel_size})
        assert response.status_code == 200, response.text
        assert_recovers(response.json()["transform"], pair.T_target_source, pair.voxel_size)

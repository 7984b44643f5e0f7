"""Client against the real server (tests/conftest.py starts ``python -m service.main``)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from client_scenes import (
    K,
    correspondences,
    epipolar_residuals,
    rigid_transform,
    rotation_error_deg,
    textured_pair,
    two_view,
)
from client_server import MAX_POINTS, TEST_MODELS

from hdconv_client import (
    AuthenticationError,
    BadRequestError,
    Client,
    EssentialPair,
    PayloadTooLargeError,
    RegistrationPair,
    ServiceUnavailableError,
    UnprocessableEntityError,
)


class TestHealth:
    def test_ok_without_api_key(self, server):
        with Client(server.base_url) as anonymous:  # probes need no secret
            assert anonymous.health().ok


class TestReady:
    def test_ready_after_startup(self, client):
        status = client.ready()
        assert status.ready and status.status_code == 200
        assert sorted(status.detail["models"]) == sorted(TEST_MODELS)

    def test_wait_until_ready_returns_at_once(self, client):
        assert client.wait_until_ready(timeout=5).ready


class TestModels:
    def test_lists_checkpoints_with_their_sha256(self, client, server):
        models = {model.name: model for model in client.models()}
        assert set(models) == set(TEST_MODELS)
        for name, (task, dimension, _) in TEST_MODELS.items():
            weights = (server.checkpoint_dir / f"{name}.safetensors").read_bytes()
            assert models[name].task == task and models[name].dimension == dimension
            assert models[name].sha256 == hashlib.sha256(weights).hexdigest()
            assert models[name].num_parameters > 0

    def test_requires_api_key(self, server):
        with Client(server.base_url) as anonymous, pytest.raises(AuthenticationError) as info:
            anonymous.models()
        assert info.value.status_code == 401 and info.value.request_id

    def test_wrong_api_key(self, server):
        with Client(server.base_url, api_key="wrong") as wrong, pytest.raises(AuthenticationError):
            wrong.models()


class TestRegistrationCorrespondences:
    @pytest.mark.parametrize("encoding", ["base64", "list"])
    def test_recovers_ground_truth_transform(self, server, encoding):
        rng = np.random.default_rng(11)
        T = rigid_transform(rng)
        source, target = correspondences(rng, T)
        with Client(server.base_url, api_key=server.api_key, array_encoding=encoding) as client:
            # threshold 0 keeps every (noise-free) correspondence: weighted Procrustes is then exact.
            result = client.registration_correspondences(source, target, voxel_size=0.05, threshold=0.0)
        assert rotation_error_deg(result.rotation, T[:3, :3]) < 1e-4
        np.testing.assert_allclose(result.transform, T, atol=1e-6)
        assert result.inlier_probability.shape == (200,) and result.inlier_probability.dtype == np.float32
        assert result.inliers.tolist() == list(range(200)) and result.num_inliers == 200
        assert result.model == "registration-client-test" and result.timing_ms["total"] > 0

    def test_encodings_give_identical_probabilities(self, server):
        rng = np.random.default_rng(12)
        source, target = correspondences(rng, rigid_transform(rng))
        results = []
        for encoding in ("base64", "list"):
            with Client(server.base_url, api_key=server.api_key, array_encoding=encoding) as client:
                results.append(client.registration_correspondences(source, target, voxel_size=0.05))
        np.testing.assert_allclose(results[0].inlier_probability, results[1].inlier_probability, atol=1e-6)
        assert results[0].inliers.tolist() == results[1].inliers.tolist()

    def test_float32_input(self, client):
        rng = np.random.default_rng(13)
        T = rigid_transform(rng)
        source, target = correspondences(rng, T)
        result = client.registration_correspondences(
            source.astype(np.float32), target.astype(np.float32), voxel_size=0.05, threshold=0.0
        )
        np.testing.assert_allclose(result.transform, T, atol=1e-4)  # float32 inputs: ~1e-7 relative per point

    def test_too_few_points_is_bad_request_naming_field(self, client):
        with pytest.raises(BadRequestError) as info:
            client.registration_correspondences(np.zeros((2, 3)), np.zeros((2, 3)), voxel_size=0.05)
        assert info.value.field == "source" and "source" in info.value.message and info.value.request_id

    def test_unknown_estimator_is_422_naming_field(self, client):
        with pytest.raises(UnprocessableEntityError, match="estimator"):
            client.registration_correspondences(np.eye(3), np.eye(3), voxel_size=0.05, estimator="magic")

    def test_over_max_points_is_413(self, client):
        points = np.zeros((MAX_POINTS + 1, 3))
        with pytest.raises(PayloadTooLargeError, match="source"):
            client.registration_correspondences(points, points, voxel_size=0.05)

    def test_unknown_model_is_bad_request(self, client):
        with pytest.raises(BadRequestError, match="model"):
            client.registration_correspondences(np.eye(3), np.eye(3), voxel_size=0.05, model="nope")


class TestRegistrationCorrespondencesBatch:
    def test_each_item_recovers_its_own_transform_in_order(self, client):
        rng = np.random.default_rng(21)
        transforms = [rigid_transform(rng) for _ in range(3)]
        pairs = [
            RegistrationPair(*correspondences(rng, T, n=60 + 20 * i), 0.05, threshold=0.0)
            for i, T in enumerate(transforms)
        ]
        results = client.registration_correspondences_batch(pairs)
        assert [r.inlier_probability.shape[0] for r in results] == [60, 80, 100]
        for result, T in zip(results, transforms, strict=True):
            np.testing.assert_allclose(result.transform, T, atol=1e-6)

    def test_bad_item_names_its_index(self, client):
        good = {"source": np.eye(3), "target": np.eye(3), "voxel_size": 0.05}
        bad = {"source": np.zeros((2, 3)), "target": np.zeros((2, 3)), "voxel_size": 0.05}
        with pytest.raises(BadRequestError) as info:
            client.registration_correspondences_batch([good, bad])
        assert info.value.field == "items.1.source"


class TestRegistrationPointclouds:
    def test_recovers_small_motion_with_rigid_transform_and_index_pairs(self, client):
        rng = np.random.default_rng(31)
        source = rng.uniform(-1, 1, size=(2000, 3))
        T = rigid_transform(rng, max_degrees=5, max_shift=0.05)
        target = source @ T[:3, :3].T + T[:3, 3]
        result = client.registration_pointclouds(source, target, voxel_size=0.1)
        C = result.num_correspondences
        assert result.correspondences.shape == (C, 2) and result.correspondences.dtype == np.int64
        assert (result.correspondences[:, 0] < len(source)).all() and (
            result.correspondences[:, 1] < len(target)
        ).all()
        assert result.inlier_probability.shape == (C,)
        assert result.transform.shape == (4, 4)
        R = result.rotation
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # exact copies moved by T: FPFH matches + ICP land on T (measured: < 0.01 deg, < 0.2 mm)
        assert rotation_error_deg(R, T[:3, :3]) < 0.5
        assert np.linalg.norm(result.translation - T[:3, 3]) < 0.01
        assert result.extra["icp"]["fitness"] > 0.9  # server fields this client does not model stay available


class TestEssentialCorrespondences:
    @pytest.mark.parametrize("encoding", ["base64", "list"])
    def test_recovers_ground_truth_pose(self, server, encoding):
        rng = np.random.default_rng(41)
        points1, points2, R, t = two_view(rng)
        with Client(server.base_url, api_key=server.api_key, array_encoding=encoding) as client:
            result = client.essential_correspondences(
                points1, points2, K1=K, estimator="weighted8pt", threshold=0.0
            )
        assert rotation_error_deg(result.rotation, R) < 1e-3
        np.testing.assert_allclose(abs(result.translation @ t), 1.0, atol=1e-6)  # unit t, sign-agnostic
        assert np.linalg.norm(result.translation) == pytest.approx(1.0)
        assert epipolar_residuals(result.essential, points1, points2).max() < 1e-6
        assert result.inlier_probability.shape == (150,)
        # exact matches, all sent to the estimator: every one is verified, as int64 row indices
        assert result.verified_inliers.dtype == np.int64
        np.testing.assert_array_equal(result.verified_inliers, np.arange(150))

    def test_distinct_K2(self, client):
        rng = np.random.default_rng(42)
        K2 = np.array([[610.0, 0, 300.0], [0, 600.0, 250.0], [0, 0, 1]])
        points1, points2, R, _ = two_view(rng, K2=K2)
        result = client.essential_correspondences(
            points1, points2, K1=K, K2=K2, estimator="weighted8pt", threshold=0.0
        )
        assert rotation_error_deg(result.rotation, R) < 1e-3
        assert epipolar_residuals(result.essential, points1, points2, K1=K, K2=K2).max() < 1e-6

    def test_singular_K_is_bad_request(self, client):
        rng = np.random.default_rng(43)
        points1, points2, _, _ = two_view(rng, n=20)
        with pytest.raises(BadRequestError) as info:
            client.essential_correspondences(points1, points2, K1=np.zeros((3, 3)))
        assert info.value.field == "K1" and info.value.status_code == 400


class TestEssentialCorrespondencesBatch:
    def test_each_item_recovers_its_own_pose(self, client):
        rng = np.random.default_rng(51)
        scenes = [two_view(rng, n=40 + 10 * i) for i in range(3)]
        pairs = [EssentialPair(p1, p2, K, estimator="weighted8pt", threshold=0.0) for p1, p2, _, _ in scenes]
        results = client.essential_correspondences_batch(pairs)
        for result, (_, _, R, _) in zip(results, scenes, strict=True):
            assert rotation_error_deg(result.rotation, R) < 1e-3


class TestEssentialImages:
    @pytest.mark.parametrize("kind", ["array", "png-file", "jpeg-bytes"])
    def test_matches_follow_the_known_warp(self, client, tmp_path, kind):
        import cv2

        image1, image2, H = textured_pair(np.random.default_rng(61))
        if kind == "png-file":
            cv2.imwrite(str(tmp_path / "1.png"), image1)
            cv2.imwrite(str(tmp_path / "2.png"), image2)
            inputs = (tmp_path / "1.png", tmp_path / "2.png")
        elif kind == "jpeg-bytes":
            inputs = tuple(
                cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
                for image in (image1, image2)
            )
        else:
            inputs = (image1, image2)
        result = client.essential_images(*inputs, K1=K, max_features=1000)
        C = result.num_correspondences
        assert C >= 50 and result.points1.shape == (C, 2) and result.points2.shape == (C, 2)
        # Pixel convention check: the server's matches must satisfy x2 ~ H x1 of the warp that made image2.
        mapped = np.column_stack([result.points1, np.ones(C)]) @ H.T
        error = np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - result.points2, axis=1)
        assert np.median(error) < 1.0
        assert result.inlier_probability.shape == (C,)
        assert result.descriptor in ("sift", "rootsift")

    def test_the_descriptor_option_reaches_the_server(self, client):
        image1, image2, _ = textured_pair(np.random.default_rng(5))
        for descriptor in ("sift", "rootsift"):
            result = client.essential_images(image1, image2, K1=K, max_features=500, descriptor=descriptor)
            assert result.descriptor == descriptor and result.num_correspondences >= 50
        with pytest.raises(UnprocessableEntityError, match="descriptor"):
            client.essential_images(image1, image2, K1=K, max_features=500, descriptor="surf")

    def test_bad_image_bytes_rejected_locally(self, client):
        with pytest.raises(ValueError, match="image1"):
            client.essential_images(b"GIF89a", b"GIF89a", K1=K)


class TestSubspaceDetect:
    def test_fit_through_points_on_a_line(self, client):
        rng = np.random.default_rng(71)
        direction = rng.normal(size=4)
        direction /= np.linalg.norm(direction)
        origin = rng.uniform(-0.3, 0.3, size=4)
        points = origin + np.outer(rng.uniform(-0.5, 0.5, 300), direction)
        result = client.subspace_detect(points, kind="line", threshold=0.0)
        assert result.inlier_probability.shape == (300,) and result.num_inliers == 300
        basis = result.subspace.basis
        assert basis.shape == (1, 4)
        assert abs(basis[0] @ direction) == pytest.approx(1.0, abs=1e-9)
        # the origin lies on the true line: no component orthogonal to the direction
        offset = result.subspace.origin - origin
        np.testing.assert_allclose(offset - (offset @ direction) * direction, 0.0, atol=1e-9)

    def test_task_without_checkpoint_is_503_not_retried(self, client):
        with pytest.raises(ServiceUnavailableError) as info:
            client.subspace_detect(np.zeros((10, 4)), kind="plane")
        assert info.value.retry_after is not None and info.value.retry_after > 120  # server: "not soon"
        assert "plane" in info.value.message


class TestMetrics:
    def test_prometheus_text_counts_requests(self, client):
        client.health()
        text = client.metrics()
        assert "# TYPE" in text and "/healthz" in text

"""hdcore.geometry.epipolar: E from a pose, Eq. 3 and Sampson distances, normalization, weighted 8-point, pose recovery, mAP."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdcore.geometry.epipolar import (
    essential_from_pose,
    normalize_points,
    pose_auc,
    pose_errors,
    pose_map,
    recover_pose,
    sampson_distance,
    sampson_distances,
    symmetric_epipolar_distance,
    validate_intrinsics,
    weighted_eight_point,
)

K_TEST = np.array([[520.0, 0.0, 319.5], [0.0, 515.0, 239.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class TwoViewScene:
    """Ground truth shared by the two-view tests: pixels, normalized points, pose, E, inlier mask."""

    points1: np.ndarray
    points2: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    E: np.ndarray
    inlier: np.ndarray


def two_view_scene(seed: int, n: int = 200, outlier_ratio: float = 0.0, noise_px: float = 0.0) -> TwoViewScene:
    """Points 3-9 m in front of camera 1; camera 2 rotated by ~10 degrees and moved ~1 m (unit t)."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.12, 3)).as_matrix()
    t = np.array([1.0, rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
    t /= np.linalg.norm(t)
    X1 = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(3, 9, n)])
    X2 = X1 @ R.T + t
    x1, x2 = X1[:, :2] / X1[:, 2:], X2[:, :2] / X2[:, 2:]
    points1 = x1 * np.diag(K_TEST)[:2] + K_TEST[:2, 2] + rng.normal(0, noise_px, (n, 2))
    points2 = x2 * np.diag(K_TEST)[:2] + K_TEST[:2, 2] + rng.normal(0, noise_px, (n, 2))
    outlier = np.zeros(n, bool)
    outlier[rng.permutation(n)[: round(outlier_ratio * n)]] = True
    points2[outlier] = rng.uniform([0, 0], [640, 480], (int(outlier.sum()), 2))
    x1 = (points1 - K_TEST[:2, 2]) / np.diag(K_TEST)[:2]
    x2 = (points2 - K_TEST[:2, 2]) / np.diag(K_TEST)[:2]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    return TwoViewScene(points1, points2, x1, x2, K_TEST.copy(), R, t, E, ~outlier)


def essential_distance(E: np.ndarray, E_gt: np.ndarray) -> float:
    """Frobenius distance between essential matrices up to scale and sign."""
    a, b = E / np.linalg.norm(E), E_gt / np.linalg.norm(E_gt)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def rotation_angle_deg(R: np.ndarray, R_gt: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_gt.T @ R) - 1) / 2, -1, 1))))


def direction_angle_deg(t: np.ndarray, t_gt: np.ndarray) -> float:
    cosine = abs(t @ t_gt) / np.linalg.norm(t) / np.linalg.norm(t_gt)
    return float(np.degrees(np.arccos(min(cosine, 1.0))))


class TestEssentialFromPose:
    def test_projected_points_satisfy_the_epipolar_constraint(self):
        scene = two_view_scene(seed=0)
        E = essential_from_pose(scene.R, scene.t)
        u1 = np.column_stack([scene.x1, np.ones(len(scene.x1))])
        u2 = np.column_stack([scene.x2, np.ones(len(scene.x2))])
        np.testing.assert_allclose(np.einsum("ni,ij,nj->n", u2, E, u1), 0.0, atol=1e-12)

    def test_is_the_cross_product_matrix_of_t_times_R(self):
        # t = x axis, R = identity: E = [t]_x = [[0, 0, 0], [0, 0, -1], [0, 1, 0]].
        E = essential_from_pose(np.eye(3), [1.0, 0.0, 0.0])
        np.testing.assert_array_equal(E, [[0, 0, 0], [0, 0, -1], [0, 1, 0]])

    def test_rejects_a_matrix_that_is_not_a_rotation(self):
        with pytest.raises(ValueError, match="R must be a rotation"):
            essential_from_pose(np.diag([1.0, 1.0, -1.0]), [1.0, 0.0, 0.0])
        with pytest.raises(ValueError, match="t must have shape"):
            essential_from_pose(np.eye(3), [1.0, 0.0])


class TestSymmetricEpipolarDistance:
    def test_is_zero_for_true_matches(self):
        scene = two_view_scene(seed=1)
        np.testing.assert_allclose(symmetric_epipolar_distance(scene.x1, scene.x2, scene.E), 0.0, atol=1e-24)

    def test_matches_the_readme_formula_point_by_point(self):
        # ../shared/data/real/README.md: d = (x2^T E x1)^2 (1 / ((E x1)_1^2 + (E x1)_2^2) + 1 / ((E^T x2)_1^2 + ...)).
        scene = two_view_scene(seed=2, n=30, outlier_ratio=0.5)
        expected = []
        for a, b in zip(scene.x1, scene.x2, strict=False):
            u1, u2 = np.array([a[0], a[1], 1.0]), np.array([b[0], b[1], 1.0])
            line2, line1 = scene.E @ u1, scene.E.T @ u2
            expected.append((u2 @ scene.E @ u1) ** 2 * (1 / (line2[0] ** 2 + line2[1] ** 2)
                                                          + 1 / (line1[0] ** 2 + line1[1] ** 2)))
        # atol: the inliers' distances are round-off (~1e-33).
        np.testing.assert_allclose(symmetric_epipolar_distance(scene.x1, scene.x2, scene.E), expected, rtol=1e-10,
                                   atol=1e-25)

    def test_sideways_motion_gives_twice_the_squared_vertical_offset(self):
        # t = x axis, R = I: epipolar lines are horizontal, each point is |dy| from the other's line.
        E = essential_from_pose(np.eye(3), [1.0, 0.0, 0.0])
        dy = np.array([0.0, 0.01, -0.02, 0.3])
        x1 = np.column_stack([np.linspace(-0.5, 0.5, 4), np.full(4, 0.1)])
        x2 = x1 + np.column_stack([np.full(4, 0.2), dy])
        np.testing.assert_allclose(symmetric_epipolar_distance(x1, x2, E), 2 * dy**2, rtol=1e-12, atol=1e-30)

    def test_is_invariant_to_the_scale_and_sign_of_E(self):
        scene = two_view_scene(seed=3, n=50, outlier_ratio=0.5)
        reference = symmetric_epipolar_distance(scene.x1, scene.x2, scene.E)
        np.testing.assert_allclose(symmetric_epipolar_distance(scene.x1, scene.x2, -7.5 * scene.E), reference,
                                   rtol=1e-10, atol=1e-25)

    def test_rejects_mismatched_lengths(self):
        with pytest.raises(ValueError, match="x2 must have as many rows as x1"):
            symmetric_epipolar_distance(np.zeros((3, 2)), np.zeros((4, 2)), np.eye(3))
        with pytest.raises(ValueError, match="E must have shape"):
            symmetric_epipolar_distance(np.zeros((3, 2)), np.zeros((3, 2)), np.eye(2))


class TestSampsonDistance:
    def test_matches_opencv_sampson_distance(self):
        scene = two_view_scene(seed=4, n=40, outlier_ratio=0.5, noise_px=1.0)
        expected = [cv2.sampsonDistance(np.r_[a, 1.0].reshape(3, 1), np.r_[b, 1.0].reshape(3, 1), scene.E)
                    for a, b in zip(scene.x1, scene.x2, strict=False)]
        np.testing.assert_allclose(sampson_distance(scene.x1, scene.x2, scene.E), expected, rtol=1e-9, atol=1e-30)

    def test_is_zero_for_true_matches_and_invariant_to_scale_and_sign(self):
        scene = two_view_scene(seed=5, n=50, outlier_ratio=0.4)
        d = sampson_distance(scene.x1, scene.x2, scene.E)
        np.testing.assert_allclose(d[scene.inlier], 0.0, atol=1e-24)
        assert np.median(d[~scene.inlier]) > 1e-4  # random outliers: far from their epipolar lines, mostly
        np.testing.assert_allclose(sampson_distance(scene.x1, scene.x2, -3.0 * scene.E), d, rtol=1e-10, atol=1e-25)

    def test_sideways_motion_gives_half_the_squared_vertical_offset(self):
        # Horizontal epipolar lines: the first-order correction splits the offset dy between the two points.
        E = essential_from_pose(np.eye(3), [1.0, 0.0, 0.0])
        dy = np.array([0.0, 0.01, -0.02, 0.3])
        x1 = np.column_stack([np.linspace(-0.5, 0.5, 4), np.full(4, 0.1)])
        x2 = x1 + np.column_stack([np.full(4, 0.2), dy])
        np.testing.assert_allclose(sampson_distance(x1, x2, E), dy**2 / 2, rtol=1e-12, atol=1e-30)

    def test_batched_form_agrees_with_one_matrix_at_a_time(self):
        scene = two_view_scene(seed=6, n=30, outlier_ratio=0.3)
        Es = np.stack([scene.E, essential_from_pose(np.eye(3), [0.0, 1.0, 0.0]), np.random.default_rng(0).normal(size=(3, 3))])
        batched = sampson_distances(scene.x1, scene.x2, Es)
        assert batched.shape == (3, 30)
        for row, E in zip(batched, Es, strict=False):
            np.testing.assert_allclose(row, sampson_distance(scene.x1, scene.x2, E), rtol=1e-12, atol=1e-30)

    def test_errors_name_the_argument(self):
        with pytest.raises(ValueError, match="E must have shape"):
            sampson_distance(np.zeros((3, 2)), np.zeros((3, 2)), np.eye(2))
        with pytest.raises(ValueError, match="x2 must have as many rows as x1"):
            sampson_distance(np.zeros((3, 2)), np.zeros((4, 2)), np.eye(3))
        with pytest.raises(ValueError, match="x2 must be finite"):
            sampson_distance(np.zeros((3, 2)), np.full((3, 2), np.nan), np.eye(3))


class TestNormalizePoints:
    def test_applies_the_inverse_intrinsics(self):
        K = K_TEST
        points = np.array([[K[0, 2], K[1, 2]], [K[0, 2] + K[0, 0], K[1, 2]], [K[0, 2], K[1, 2] - 2 * K[1, 1]]])
        np.testing.assert_allclose(normalize_points(points, K), [[0, 0], [1, 0], [0, -2]], atol=1e-12)

    def test_undistortion_inverts_opencv_projection(self):
        rng = np.random.default_rng(4)
        normalized = rng.uniform(-0.5, 0.5, (40, 2))
        dist = np.array([-0.28, 0.09, 0.001, -0.0005, 0.02])
        pixels = cv2.projectPoints(np.column_stack([normalized, np.ones(40)]), np.zeros(3), np.zeros(3), K_TEST,
                                   dist)[0].reshape(-1, 2)
        np.testing.assert_allclose(normalize_points(pixels, K_TEST, dist), normalized, atol=1e-7)

    def test_errors_name_the_argument(self):
        with pytest.raises(ValueError, match="K must be non-singular"):
            normalize_points(np.zeros((2, 2)), np.diag([500.0, 0.0, 1.0]))
        with pytest.raises(ValueError, match="points_px must have shape"):
            normalize_points(np.zeros((2, 3)), K_TEST)
        with pytest.raises(ValueError, match="dist must have 4, 5, 8, 12 or 14"):
            normalize_points(np.zeros((2, 2)), K_TEST, [0.1, 0.0, 0.0])
        with pytest.raises(ValueError, match="dist2 must be finite"):
            normalize_points(np.zeros((2, 2)), K_TEST, [np.nan, 0, 0, 0], k_name="K2")


class TestValidateIntrinsics:
    @pytest.mark.parametrize("K", [np.zeros((3, 3)), np.eye(2), np.full((3, 3), np.inf), np.ones((3, 3))])
    def test_rejects_unusable_matrices_naming_the_argument(self, K):
        with pytest.raises(ValueError, match="K1"):
            validate_intrinsics(K, "K1")

    def test_accepts_pixel_and_identity_intrinsics(self):
        np.testing.assert_array_equal(validate_intrinsics(K_TEST, "K2"), K_TEST)
        np.testing.assert_array_equal(validate_intrinsics(np.eye(3), "K2"), np.eye(3))


class TestWeightedEightPoint:
    def test_recovers_E_exactly_on_noise_free_data(self):
        scene = two_view_scene(seed=5, n=60)
        E = weighted_eight_point(scene.x1, scene.x2, np.random.default_rng(0).uniform(0.1, 1.0, 60))
        assert essential_distance(E, scene.E) < 1e-9

    def test_zero_weight_outliers_have_no_influence(self):
        scene = two_view_scene(seed=6, n=100, outlier_ratio=0.5)
        E = weighted_eight_point(scene.x1, scene.x2, scene.inlier.astype(float))
        assert essential_distance(E, scene.E) < 1e-9
        unweighted = weighted_eight_point(scene.x1, scene.x2, np.ones(100))
        assert essential_distance(unweighted, scene.E) > 0.05  # the outliers do matter when weighted in

    def test_result_lies_on_the_essential_manifold(self):
        scene = two_view_scene(seed=7, n=80, noise_px=1.0)
        singular_values = np.linalg.svd(weighted_eight_point(scene.x1, scene.x2, np.ones(80)), compute_uv=False)
        np.testing.assert_allclose(singular_values, [1.0, 1.0, 0.0], atol=1e-12)

    def test_needs_eight_positive_weights(self):
        scene = two_view_scene(seed=8, n=20)
        weights = np.zeros(20)
        weights[:7] = 1.0
        with pytest.raises(ValueError, match="weights: need at least 8 positive weights, got 7"):
            weighted_eight_point(scene.x1, scene.x2, weights)
        with pytest.raises(ValueError, match="weights must be finite and non-negative"):
            weighted_eight_point(scene.x1, scene.x2, -np.ones(20))
        with pytest.raises(ValueError, match="weights must have shape"):
            weighted_eight_point(scene.x1, scene.x2, np.ones(19))


class TestRecoverPose:
    def test_recovers_R_and_unit_t_from_the_true_E(self):
        scene = two_view_scene(seed=9)
        R, t = recover_pose(-3.0 * scene.E, scene.x1, scene.x2)
        assert rotation_angle_deg(R, scene.R) < 1e-6
        np.testing.assert_allclose(t, scene.t, atol=1e-9)  # sign fixed by the cheirality test
        np.testing.assert_allclose(np.linalg.norm(t), 1.0, atol=1e-12)

    def test_mask_keeps_outliers_out_of_the_vote(self):
        scene = two_view_scene(seed=10, n=100, outlier_ratio=0.45)
        R, t = recover_pose(scene.E, scene.x1, scene.x2, mask=scene.inlier)
        assert rotation_angle_deg(R, scene.R) < 1e-6 and direction_angle_deg(t, scene.t) < 1e-6

    def test_rejects_a_bad_mask(self):
        scene = two_view_scene(seed=11, n=10)
        with pytest.raises(ValueError, match="mask must have shape"):
            recover_pose(scene.E, scene.x1, scene.x2, mask=np.ones(9, bool))


class TestPoseErrors:
    def test_known_rotation_and_perpendicular_translation(self):
        R = Rotation.from_euler("z", 10, degrees=True).as_matrix()
        rotation_error, translation_error = pose_errors(R, [0.0, 1.0, 0.0], np.eye(3), [1.0, 0.0, 0.0])
        assert rotation_error == pytest.approx(10.0, abs=1e-9)
        assert translation_error == pytest.approx(90.0, abs=1e-9)

    def test_translation_error_ignores_sign_and_scale(self):
        _, translation_error = pose_errors(np.eye(3), [-2.0, 0.0, 0.0], np.eye(3), [1.0, 0.0, 0.0])
        assert translation_error == pytest.approx(0.0, abs=1e-6)


class TestPoseAuc:
    def test_hand_computation(self):
        # Curve (0, 0) -> (1, 1/3) -> (3, 2/3), flat to T (the inf pair is never recalled).
        # AUC@5 = (1 * 1/6 + 2 * 1/2 + 2 * 2/3) / 5 = 2.5 / 5; AUC@2 = (1/6 + 1/3) / 2.
        result = pose_auc([3.0, np.inf, 1.0], thresholds=(5, 2))
        assert result == pytest.approx({5: 0.5, 2: 0.25})

    def test_matches_the_integral_of_the_interpolated_recall_curve(self):
        errors = np.random.default_rng(0).exponential(8.0, 200)
        errors[::17] = np.nan
        finite = np.sort(errors[np.isfinite(errors)])
        recall = np.arange(1, len(finite) + 1) / len(errors)
        grid = np.linspace(0.0, 10.0, 200_001)
        curve = np.interp(grid, np.concatenate([[0.0], finite]), np.concatenate([[0.0], recall]))
        assert pose_auc(errors, thresholds=(10,))[10] == pytest.approx(curve.mean(), abs=1e-4)

    def test_all_failures_and_bad_thresholds(self):
        assert pose_auc([np.inf, np.nan], thresholds=(5, 10, 20)) == {5: 0.0, 10: 0.0, 20: 0.0}
        assert pose_auc([0.0, 0.0])[10] == pytest.approx(1.0)
        with pytest.raises(ValueError, match="thresholds must be > 0"):
            pose_auc([1.0], thresholds=(0,))
        with pytest.raises(ValueError, match="at least one pair"):
            pose_auc([])


class TestPoseMap:
    def test_hand_made_errors(self):
        # fractions under 5, 10, 15, 20 degrees: 0.25, 0.5, 0.75, 0.75.
        result = pose_map([1.0, 7.0, 12.0, 30.0])
        assert result == pytest.approx({5: 0.25, 10: 0.375, 20: 0.5625})

    def test_failures_count_as_misses(self):
        assert pose_map([1.0, np.nan, np.inf, 2.0], thresholds=(5,)) == {5: 0.5}

    def test_an_error_on_a_bin_edge_is_not_under_it(self):
        assert pose_map([5.0, 10.0], thresholds=(5, 10)) == {5: 0.0, 10: 0.25}

    def test_rejects_thresholds_off_the_bins(self):
        with pytest.raises(ValueError, match="thresholds must be positive multiples of 5"):
            pose_map([1.0], thresholds=(7,))
        with pytest.raises(ValueError, match="max_errors_deg must contain at least one pair"):
            pose_map([])

"""hdcore.geometry.matching: SIFT detection, ratio-test / mutual nearest-neighbour matching."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hdcore.geometry.matching import (
    MATCHERS,
    detect_sift,
    keypoint_changes,
    match_descriptors,
    match_sift,
    matcher_options,
)

HOMOGRAPHY = np.array([[0.95, 0.08, 12.0], [-0.06, 1.02, -8.0], [2e-5, -1e-5, 1.0]])


def textured_image(seed: int, size=(360, 480)) -> np.ndarray:
    """Multi-scale blob texture (blurred noise at three scales), uint8 gray."""
    rng = np.random.default_rng(seed)
    image = np.zeros(size, np.float32)
    for sigma, weight in ((8.0, 1.0), (3.0, 0.6), (1.2, 0.4)):
        image += weight * cv2.GaussianBlur(rng.normal(size=size).astype(np.float32), (0, 0), sigma) * sigma
    image = (image - image.min()) / (image.max() - image.min()) * 255
    return image.astype(np.uint8)


def warped_pair(seed: int):
    image = textured_image(seed)
    return image, cv2.warpPerspective(image, HOMOGRAPHY, (image.shape[1], image.shape[0]))


def apply_homography(points: np.ndarray) -> np.ndarray:
    mapped = np.column_stack([points, np.ones(len(points))]) @ HOMOGRAPHY.T
    return mapped[:, :2] / mapped[:, 2:]


class TestMatchSift:
    def test_finds_correct_matches_between_an_image_and_its_warped_copy(self):
        image1, image2 = warped_pair(seed=0)
        matches = match_sift(image1, image2, max_features=1000)
        assert len(matches) >= 100
        error = np.linalg.norm(apply_homography(matches.points1) - matches.points2, axis=1)
        assert np.mean(error < 2.0) > 0.9

    def test_rows_are_consistent_with_the_keypoints(self):
        image1, image2 = warped_pair(seed=1)
        matches = match_sift(image1, image2, max_features=500)
        keypoints1, keypoints2 = detect_sift(image1, 500), detect_sift(image2, 500)
        np.testing.assert_array_equal(matches.points1, keypoints1.points[matches.index1])
        np.testing.assert_array_equal(matches.points2, keypoints2.points[matches.index2])
        assert np.all(matches.ratios < 0.8)

    def test_mutual_matches_are_a_subset_of_the_ratio_test_matches(self):
        image1, image2 = warped_pair(seed=2)
        plain = match_sift(image1, image2, max_features=800)
        mutual = match_sift(image1, image2, max_features=800, mutual=True)
        assert 0 < len(mutual) <= len(plain)
        assert set(zip(mutual.index1, mutual.index2, strict=False)) <= set(zip(plain.index1, plain.index2, strict=False))

    def test_accepts_bgr_and_rejects_other_shapes_naming_the_argument(self):
        image1, image2 = warped_pair(seed=3)
        matches = match_sift(cv2.cvtColor(image1, cv2.COLOR_GRAY2BGR), image2, max_features=300)
        assert matches.points1.shape == (len(matches), 2)
        with pytest.raises(ValueError, match="image2 must be an image"):
            match_sift(image1, np.zeros((4, 40, 40), np.uint8))
        with pytest.raises(ValueError, match="image1 must be at least 16 x 16"):
            match_sift(np.zeros((8, 8), np.uint8), image2)


class TestDetectSift:
    def test_keeps_at_most_max_features_strongest(self):
        image = textured_image(seed=4)
        keypoints = detect_sift(image, max_features=50)
        assert keypoints.points.shape == (50, 2) and keypoints.descriptors.shape == (50, 128)

    def test_a_blank_image_has_no_keypoints(self):
        keypoints = detect_sift(np.full((64, 64), 128, np.uint8))
        assert keypoints.points.shape == (0, 2) and keypoints.descriptors.shape == (0, 128)

    def test_rejects_a_bad_budget(self):
        with pytest.raises(ValueError, match="max_features"):
            detect_sift(textured_image(seed=5), max_features=0)


class TestMatchDescriptors:
    def test_ratio_test_and_distances_on_hand_made_descriptors(self):
        # Query 0 is 1 from target 0 and 9 from target 1 (ratio 1/9); query 1 is 3 from target 1 and 7 from
        # target 0 (ratio 3/7); query 2 is 4 from targets 2 and 3 (ratio 1) and fails the test.
        targets = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 50.0], [8.0, 50.0]], np.float32)
        queries = np.array([[1.0, 0.0], [7.0, 0.0], [4.0, 50.0]], np.float32)
        index1, index2, distances, ratios = match_descriptors(queries, targets, ratio=0.8)
        np.testing.assert_array_equal(index1, [0, 1])
        np.testing.assert_array_equal(index2, [0, 1])
        np.testing.assert_allclose(distances, [1.0, 3.0], rtol=1e-5)
        np.testing.assert_allclose(ratios, [1.0 / 9.0, 3.0 / 7.0], rtol=1e-5)

    def test_mutual_check_drops_one_sided_matches(self):
        # Both queries prefer target 0, which prefers query 0: only (0, 0) is mutual.
        targets = np.array([[0.0], [100.0]], np.float32)
        queries = np.array([[1.0], [2.0]], np.float32)
        index1, index2, _, _ = match_descriptors(queries, targets, ratio=2.0, mutual=True)
        np.testing.assert_array_equal(index1, [0])
        np.testing.assert_array_equal(index2, [0])

    def test_empty_inputs_give_no_matches(self):
        result = match_descriptors(np.zeros((0, 128), np.float32), np.ones((5, 128), np.float32))
        assert all(len(array) == 0 for array in result)

    def test_rejects_mismatched_descriptor_sizes(self):
        with pytest.raises(ValueError, match="descriptors must be"):
            match_descriptors(np.zeros((3, 128)), np.zeros((3, 64)))
        with pytest.raises(ValueError, match="ratio must be > 0"):
            match_descriptors(np.zeros((3, 8)), np.zeros((3, 8)), ratio=0.0)


class TestMatchers:
    def test_regimes_nest_as_documented(self):

        image1, image2 = warped_pair(seed=6)
        found = {m: match_sift(image1, image2, max_features=600, **matcher_options(m)) for m in MATCHERS}
        keys = {m: set(zip(r.index1.tolist(), r.index2.tolist(), strict=True)) for m, r in found.items()}
        keypoints = len(detect_sift(image1, 600).points)
        assert len(found["nn"]) == keypoints  # one nearest neighbour per keypoint of image 1, no test
        assert len(found["top2"]) == 2 * keypoints and keys["nn"] < keys["top2"]
        assert keys["ratio"] < keys["nn"] and keys["mutual_nn"] < keys["nn"]
        assert keys["mutual_ratio"] == keys["ratio"] & keys["mutual_nn"]
        nn = found["nn"]
        np.testing.assert_array_equal(nn.ratios < 0.8, np.isin(nn.index1, found["ratio"].index1))
        assert nn.mutual.dtype == bool and np.array_equal(np.isin(nn.index1, found["mutual_nn"].index1), nn.mutual)

    def test_distances_ratios_and_mutual_flags_match_brute_force(self):
        rng = np.random.default_rng(0)
        d1, d2 = rng.random((40, 8)).astype(np.float32), rng.random((30, 8)).astype(np.float32)
        index1, index2, distances, ratios = match_descriptors(d1, d2, ratio=2.0, neighbours=2)
        full = np.linalg.norm(d1[:, None] - d2[None], axis=2)
        order = np.argsort(full, axis=1)
        np.testing.assert_array_equal(index1, np.repeat(np.arange(40), 2))
        np.testing.assert_array_equal(index2, order[:, :2].ravel())
        np.testing.assert_allclose(distances, np.take_along_axis(full, order[:, :2], 1).ravel(), rtol=1e-4)
        expected_ratio = full[np.arange(40), order[:, 0]] / full[np.arange(40), order[:, 1]]
        np.testing.assert_allclose(ratios, np.repeat(expected_ratio, 2), rtol=1e-4)
        mutual1, mutual2, _, _ = match_descriptors(d1, d2, ratio=2.0, mutual=True)
        back = full.argmin(axis=0)
        assert all(back[j] == i for i, j in zip(mutual1, mutual2, strict=True))
        assert len(mutual1) == sum(back[order[i, 0]] == i for i in range(40))

    def test_bad_matcher_ratio_and_neighbours_are_rejected_naming_them(self):

        with pytest.raises(ValueError, match="matcher"):
            matcher_options("lmeds")
        for bad in (0.0, 1.5):
            with pytest.raises(ValueError, match="ratio"):
                matcher_options("ratio", bad)
        with pytest.raises(ValueError, match="neighbours"):
            match_descriptors(np.zeros((2, 4), np.float32), np.zeros((2, 4), np.float32), neighbours=3)


class TestDetectOptions:
    def test_a_lower_contrast_threshold_finds_more_keypoints_on_a_faint_image(self):
        faint = np.uint8(128 + (textured_image(seed=7).astype(np.float32) - 128) * 0.06)
        default = detect_sift(faint, max_features=5000)
        low = detect_sift(faint, max_features=5000, contrast_threshold=0.005)
        assert len(low.points) > 2 * len(default.points)
        with pytest.raises(ValueError, match="contrast_threshold"):
            detect_sift(faint, contrast_threshold=0.0)

    def test_rootsift_is_the_square_root_of_the_l1_normalized_descriptor(self):
        image = textured_image(seed=8)
        plain = detect_sift(image, max_features=100)
        root = detect_sift(image, max_features=100, rootsift=True)
        np.testing.assert_array_equal(plain.points, root.points)
        expected = np.sqrt(plain.descriptors / plain.descriptors.sum(axis=1, keepdims=True))
        np.testing.assert_allclose(root.descriptors, expected, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(np.linalg.norm(root.descriptors, axis=1), 1.0, rtol=1e-4)


class TestKeypointChanges:
    """SIFT frames: a similarity warp of known angle and scale shows in the true matches' changes."""

    @pytest.mark.parametrize(("degrees", "scale"), [(30.0, 1.5), (-100.0, 0.7)])
    def test_true_matches_carry_the_warps_rotation_and_scale(self, degrees, scale):
        image1 = textured_image(seed=6, size=(480, 480))
        # getRotationMatrix2D turns counter-clockwise on screen by +degrees: in image coordinates (y down) that
        # is the rotation by -degrees.
        warp = cv2.getRotationMatrix2D((240.0, 240.0), degrees, scale)
        image2 = cv2.warpAffine(image1, warp, (480, 480))
        matches = match_sift(image1, image2, max_features=1500)
        true = np.linalg.norm(matches.points1 @ warp[:, :2].T + warp[:, 2] - matches.points2, axis=1) < 2.0
        assert true.sum() >= 100
        rotation = np.angle(np.mean(np.exp(1j * matches.rotations[true])))  # circular mean
        assert abs(np.rad2deg(rotation) + degrees) < 2.0
        assert abs(np.median(matches.log_scales[true]) - np.log(scale)) < 0.05
        assert np.all((matches.rotations >= -np.pi) & (matches.rotations < np.pi))

    def test_wraps_the_angle_and_changes_sign_with_the_images(self):
        angles1, angles2 = np.array([0.1, 6.2, 3.0]), np.array([6.2, 0.1, 3.0])
        sizes1, sizes2 = np.array([2.0, 4.0, 3.0]), np.array([4.0, 2.0, 3.0])
        rotations, log_scales = keypoint_changes(angles1, sizes1, angles2, sizes2)
        np.testing.assert_allclose(rotations, [-(2 * np.pi - 6.1), 2 * np.pi - 6.1, 0.0], atol=1e-6)
        np.testing.assert_allclose(log_scales, [np.log(2), -np.log(2), 0.0], atol=1e-6)
        back = keypoint_changes(angles2, sizes2, angles1, sizes1)
        np.testing.assert_allclose(back[0], -rotations, atol=1e-6)
        np.testing.assert_allclose(back[1], -log_scales, atol=1e-6)

    def test_detect_sift_reports_one_frame_per_keypoint(self):
        keypoints = detect_sift(textured_image(seed=7), max_features=200)
        assert keypoints.angles.shape == keypoints.sizes.shape == (200,)
        assert np.all((keypoints.angles >= 0) & (keypoints.angles < 2 * np.pi)) and np.all(keypoints.sizes > 0)
        blank = detect_sift(np.full((64, 64), 128, np.uint8))
        assert blank.angles.shape == blank.sizes.shape == (0,)

"""hdcore.geometry.matching: SIFT detection, ratio-test / mutual nearest-neighbour matching."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hdcore.geometry.matching import detect_sift, match_descriptors, match_sift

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

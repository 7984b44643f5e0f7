"""hdcore.geometry.features: voxel downsampling, FPFH and feature matching against brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist

from hdcore.geometry.features import compute_fpfh, match_features, voxel_downsample
from hdcore.geometry.rigid import apply_transform, random_transform


def _bumpy_surface(seed: int, count: int = 20_000) -> np.ndarray:
    """An asymmetric height field (a sum of random Gaussian bumps) over [-1, 1]^2: distinctive FPFH."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1, 1, (count, 2))
    z = np.zeros(count)
    for _ in range(25):
        centre, width, height = rng.uniform(-1, 1, 2), rng.uniform(0.05, 0.3), rng.uniform(-0.3, 0.3)
        z += height * np.exp(-np.sum((xy - centre) ** 2, axis=1) / (2 * width**2))
    return np.c_[xy, z]


class TestVoxelDownsample:
    def test_centroids_of_separated_clusters(self):
        rng = np.random.default_rng(0)
        centres = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 1.0]])
        points = np.concatenate([c + rng.uniform(-0.1, 0.1, (20, 3)) for c in centres])
        down = voxel_downsample(points, 1.0)
        expected = np.array([points[20 * i : 20 * (i + 1)].mean(axis=0) for i in range(3)])
        order = np.lexsort(down.T[::-1])
        np.testing.assert_allclose(down[order], expected[np.lexsort(expected.T[::-1])], atol=1e-12)

    def test_index_is_the_input_point_nearest_each_centroid(self):
        points = np.random.default_rng(1).uniform(0, 1, (500, 3))
        down, index = voxel_downsample(points, 0.2, return_index=True)
        distance = cdist(down, points)
        # Ties are possible (a two-point voxel's centroid is equidistant), so compare distances.
        np.testing.assert_allclose(distance[np.arange(len(down)), index], distance.min(axis=1), atol=1e-12)
        assert index.dtype == np.int64

    def test_empty_input_gives_empty_output(self):
        down, index = voxel_downsample(np.zeros((0, 3)), 0.1, return_index=True)
        assert down.shape == (0, 3) and index.shape == (0,)

    @pytest.mark.parametrize(
        ("points", "voxel", "name"),
        [(np.zeros((4, 2)), 0.1, "points"), (np.zeros((4, 3)), 0.0, "voxel_size"),
         # Open3D refuses more than 2^31 - 1 voxels per axis with a RuntimeError; ours is a ValueError.
         (np.array([[0.0, 0, 0], [1000.0, 0, 0]]), 1e-9, "voxel_size")],
    )
    def test_bad_input_raises_naming_the_argument(self, points, voxel, name):
        with pytest.raises(ValueError, match=name):
            voxel_downsample(points, voxel)


class TestComputeFpfh:
    def test_shape_and_dtype(self):
        features = compute_fpfh(voxel_downsample(_bumpy_surface(0), 0.04), 0.04)
        assert features.ndim == 2 and features.shape[1] == 33 and features.dtype == np.float32

    def test_descriptors_do_not_depend_on_the_frame(self):
        points = voxel_downsample(_bumpy_surface(1), 0.04)
        moved = apply_transform(random_transform(2, translation_range=3.0), points)
        np.testing.assert_allclose(compute_fpfh(moved, 0.04), compute_fpfh(points, 0.04), atol=1e-2)

    def test_matching_a_cloud_with_its_moved_resampled_copy_gives_a_high_inlier_ratio(self):
        voxel = 0.04
        surface = _bumpy_surface(3)
        T = random_transform(4, translation_range=2.0)
        source = voxel_downsample(surface, voxel)
        target = voxel_downsample(apply_transform(T, surface), voxel)  # a different voxel grid
        pairs = match_features(compute_fpfh(source, voxel), compute_fpfh(target, voxel))
        residual = np.linalg.norm(apply_transform(T, source[pairs[:, 0]]) - target[pairs[:, 1]], axis=1)
        assert np.mean(residual < 2 * voxel) > 0.3  # FPFH on real-looking scans: a few % (issue 5)

    def test_bad_orientation_raises_naming_it(self):
        with pytest.raises(ValueError, match="orient"):
            compute_fpfh(np.zeros((5, 3)), 0.1, orient="camera")


class TestMatchFeatures:
    def test_matches_brute_force_nearest_neighbours(self):
        rng = np.random.default_rng(5)
        source, target = rng.normal(size=(300, 33)), rng.normal(size=(250, 33))
        pairs = match_features(source, target)
        np.testing.assert_array_equal(pairs[:, 0], np.arange(300))
        np.testing.assert_array_equal(pairs[:, 1], cdist(source, target).argmin(axis=1))

    def test_mutual_keeps_exactly_the_mutual_nearest_neighbours(self):
        rng = np.random.default_rng(6)
        source, target = rng.normal(size=(200, 8)), rng.normal(size=(180, 8))
        distance = cdist(source, target)
        forward, backward = distance.argmin(axis=1), distance.argmin(axis=0)
        expected = [(i, j) for i, j in enumerate(forward) if backward[j] == i]
        assert [tuple(p) for p in match_features(source, target, mutual=True)] == expected

    def test_empty_source_gives_no_pairs(self):
        assert match_features(np.zeros((0, 4)), np.zeros((3, 4))).shape == (0, 2)

    @pytest.mark.parametrize("queries", [5, 300])  # faiss computes fewer than 20 queries directly, more via BLAS
    def test_ties_and_all_zero_rows_go_to_the_lowest_index(self, queries):
        # FPFH gives isolated points all-zero descriptors: many exact ties, which a float64 brute force resolves
        # to the lowest index (numpy argmin); duplicated rows are ties too.
        rng = np.random.default_rng(8)
        target = rng.uniform(0, 10, (500, 33)).astype(np.float32)
        target[[17, 90, 250, 499]] = 0.0
        target[[40, 300]] = target[12]
        source = rng.uniform(0, 10, (queries, 33)).astype(np.float32)
        source[: queries // 3] = 0.0
        source[queries // 3 : queries // 2] = target[12]
        pairs = match_features(source, target)
        distance = cdist(source.astype(np.float64), target.astype(np.float64))
        np.testing.assert_array_equal(pairs[:, 1], distance.argmin(axis=1))
        assert set(pairs[: queries // 3, 1]) == {17} and set(pairs[queries // 3 : queries // 2, 1]) == {12}

    def test_fpfh_scale_descriptors_agree_with_a_float64_brute_force_up_to_float32_near_ties(self):
        # Real descriptor magnitudes (histograms summing to ~300): float32 may swap neighbours whose distances
        # differ by float32 rounding only; the chosen neighbour is never farther than that.
        rng = np.random.default_rng(9)
        source = rng.dirichlet(np.ones(33) * 0.3, 2000).astype(np.float32) * 300
        target = rng.dirichlet(np.ones(33) * 0.3, 1500).astype(np.float32) * 300
        pairs = match_features(source, target)
        distance = cdist(source.astype(np.float64), target.astype(np.float64))
        chosen = distance[np.arange(2000), pairs[:, 1]]
        np.testing.assert_allclose(chosen, distance.min(axis=1), rtol=1e-4)
        assert np.mean(pairs[:, 1] == distance.argmin(axis=1)) > 0.99

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
    def test_cuda_search_matches_the_brute_force(self):
        rng = np.random.default_rng(10)
        source, target = rng.normal(size=(3000, 33)), rng.normal(size=(2500, 33))
        pairs = match_features(source, target, device="cuda")
        np.testing.assert_array_equal(pairs[:, 1], cdist(source, target).argmin(axis=1))

    def test_cuda_device_needs_cuda_or_names_the_device(self):
        with pytest.raises(ValueError, match="device"):
            match_features(np.zeros((3, 4)), np.zeros((3, 4)), device="tpu")

    @pytest.mark.parametrize(
        ("source", "target", "name"),
        [
            (np.zeros((3, 4)), np.zeros((3, 5)), "target_features"),
            (np.zeros(4), np.zeros((3, 4)), "source_features"),
            (np.zeros((3, 4)), np.zeros((0, 4)), "target_features"),
            (np.full((3, 4), np.nan), np.zeros((3, 4)), "source_features"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, source, target, name):
        with pytest.raises(ValueError, match=name):
            match_features(source, target)

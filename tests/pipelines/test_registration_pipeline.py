"""hdcore.pipelines.registration: network input, estimators on synthetic correspondences, matching, ICP."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from hdcore.geometry.consistency import length_consistency
from hdcore.geometry.errors import rotation_error_deg, translation_error
from hdcore.geometry.features import voxel_downsample
from hdcore.geometry.rigid import apply_transform, random_transform
from hdcore.pipelines.registration import (
    LENGTH_CONSISTENCY,
    MAX_REFERENCES,
    SPECTRAL_ITERATIONS,
    Safeguard,
    correspondence_input,
    default_threshold,
    estimate_transform,
    match_pointclouds,
    refine_icp,
    register_pointclouds,
)
from tests.geometry.test_features import _bumpy_surface

VOXEL = 0.05


def _correspondences(seed: int, count: int = 1000, inlier_fraction: float = 0.2):
    """Room-sized correspondences: inliers follow T with 1 cm noise, outliers pair random points."""
    rng = np.random.default_rng(seed)
    T = random_transform(rng, translation_range=2.0)
    source = rng.uniform(-2.0, 2.0, (count, 3))
    target = apply_transform(T, source) + rng.normal(0, 0.01, (count, 3))
    labels = rng.random(count) < inlier_fraction
    target[~labels] = apply_transform(T, rng.uniform(-2.0, 2.0, ((~labels).sum(), 3)))
    return source, target, labels, T


def _within(estimate, T, degrees=1.0, metres=VOXEL) -> bool:
    return bool(
        rotation_error_deg(estimate.transform[:3, :3], T[:3, :3]) < degrees
        and translation_error(estimate.transform[:3, 3], T[:3, 3]) < metres
    )


class TestCorrespondenceInput:
    def test_grid_is_both_points_over_the_voxel_and_features_are_ones(self):
        source, target, _, _ = _correspondences(0, count=10)
        item = correspondence_input(source, target, 0.1)
        np.testing.assert_allclose(item.grid_points, np.c_[source, target] / 0.1)
        np.testing.assert_array_equal(item.features, np.ones((10, 1), np.float32))
        assert item.features.dtype == np.float32

    def test_length_consistency_features_are_ones_log_count_count_over_the_peak_and_spectral_score(self):
        source, target, labels, _ = _correspondences(3, count=300, inlier_fraction=0.3)
        features = {LENGTH_CONSISTENCY: 2.0, SPECTRAL_ITERATIONS: 3}
        item = correspondence_input(source, target, 0.05, features=features)
        counts, spectral = length_consistency(source, target, 0.1, spectral_iterations=3)
        assert item.features.shape == (300, 4) and item.features.dtype == np.float32
        np.testing.assert_array_equal(item.features[:, 0], 1.0)
        np.testing.assert_allclose(item.features[:, 1], np.log1p(counts), rtol=1e-6)
        np.testing.assert_allclose(item.features[:, 2], counts / counts.max(), rtol=1e-6)
        np.testing.assert_allclose(item.features[:, 3], spectral, rtol=1e-6)
        # The features separate the inliers (1 cm noise, 10 cm tolerance) from the random pairs.
        assert item.features[labels, 2].min() > item.features[~labels, 2].max()
        assert item.features[labels, 3].min() > item.features[~labels, 3].max()
        without = correspondence_input(source, target, 0.05, features={LENGTH_CONSISTENCY: 2.0})
        np.testing.assert_array_equal(without.features, item.features[:, :3])
        fewer = correspondence_input(source, target, 0.05, features={**features, MAX_REFERENCES: 100})
        counts, spectral = length_consistency(source, target, 0.1, spectral_iterations=3, max_references=100)
        np.testing.assert_allclose(fewer.features[:, 1], np.log1p(counts), rtol=1e-6)
        np.testing.assert_allclose(fewer.features[:, 3], spectral, rtol=1e-6)

    @pytest.mark.parametrize("features", [{"neighbour_radii": [1.0]}, {LENGTH_CONSISTENCY: 0.0},
                                          {LENGTH_CONSISTENCY: -2.0}, {SPECTRAL_ITERATIONS: 3},
                                          {LENGTH_CONSISTENCY: 1.0, SPECTRAL_ITERATIONS: -1},
                                          {LENGTH_CONSISTENCY: 1.0, SPECTRAL_ITERATIONS: 1.5},
                                          {LENGTH_CONSISTENCY: 1.0, MAX_REFERENCES: 0}])
    def test_unknown_or_bad_input_features_raise(self, features):
        source, target, _, _ = _correspondences(0, count=10)
        with pytest.raises(ValueError, match="input_features"):
            correspondence_input(source, target, 0.1, features=features)

    @pytest.mark.parametrize(
        ("source", "target", "voxel", "name"),
        [
            (np.zeros((3, 3)), np.zeros((4, 3)), 0.1, "target must have as many rows as source"),
            (np.zeros((3, 2)), np.zeros((3, 3)), 0.1, "source"),
            (np.zeros((3, 3)), np.full((3, 3), np.inf), 0.1, "target"),
            (np.zeros((3, 3)), np.zeros((3, 3)), -1.0, "voxel_size"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, source, target, voxel, name):
        with pytest.raises(ValueError, match=name):
            correspondence_input(source, target, voxel)


class TestEstimateTransform:
    @pytest.mark.parametrize("estimator", ["ransac", "fgr"])
    def test_recovers_the_transform_from_80_percent_outliers(self, estimator):
        source, target, _, T = _correspondences(1)
        estimate = estimate_transform(
            source, target, np.ones(len(source)), voxel_size=VOXEL, estimator=estimator, seed=0
        )
        assert estimate.estimator == estimator and estimate.reason is None
        assert _within(estimate, T)

    def test_procrustes_recovers_the_transform_from_a_good_filter(self):
        source, target, labels, T = _correspondences(2)
        rng = np.random.default_rng(2)
        # A network-like output: inliers mostly high, outliers mostly low, both noisy.
        probability = np.where(
            labels, rng.uniform(0.5, 1.0, len(labels)), rng.uniform(0.0, 0.45, len(labels))
        )
        estimate = estimate_transform(source, target, probability, voxel_size=VOXEL)
        assert estimate.estimator == "procrustes" and not estimate.safeguard_triggered
        np.testing.assert_array_equal(estimate.inliers, np.flatnonzero(probability >= 0.5))
        assert estimate.num_inliers == labels.sum() and estimate.num_correspondences == len(labels)
        assert _within(estimate, T)

    def test_safeguard_falls_back_to_ransac_on_all_correspondences(self):
        source, target, _, T = _correspondences(3)
        estimate = estimate_transform(source, target, np.zeros(len(source)), voxel_size=VOXEL, seed=0)
        assert estimate.safeguard_triggered and estimate.estimator == "ransac"
        assert estimate.num_inliers == 0 and "0 inliers < 10" in estimate.safeguard_reason
        assert _within(estimate, T)

    def test_procrustes_survives_a_filter_that_keeps_mostly_outliers(self):
        # 1,000 correspondences, 15 % inliers; the filter passes every inlier and 60 % of the outliers, so 3 in 4
        # of its inliers are wrong: plain weighted Procrustes would be pulled far off, GNC-TLS is not.
        source, target, labels, T = _correspondences(6, inlier_fraction=0.15)
        keep = labels | (np.random.default_rng(6).random(len(labels)) < 0.6)
        probability = np.where(keep, 0.8, 0.1)
        estimate = estimate_transform(source, target, probability, voxel_size=VOXEL)
        assert estimate.estimator == "procrustes" and not estimate.safeguard_triggered
        assert _within(estimate, T)

    def test_a_small_clean_input_keeps_procrustes(self):
        # 40 correspondences that all agree: support 40 is below min_support (100) but not below half the inliers.
        source, target, _, T = _correspondences(7, count=40, inlier_fraction=1.0)
        estimate = estimate_transform(source, target, np.ones(40), voxel_size=VOXEL)
        assert estimate.estimator == "procrustes" and not estimate.safeguard_triggered
        assert _within(estimate, T)

    def test_a_fit_that_few_inliers_agree_with_falls_back_to_ransac(self):
        # The filter passes 30 inliers among 400 outliers: the robust fit finds support far below the bound.
        source, target, labels, _ = _correspondences(8, count=3000, inlier_fraction=0.01)
        keep = labels | (np.random.default_rng(8).random(len(labels)) < 0.14)
        probability = np.where(keep, 0.9, 0.0)
        estimate = estimate_transform(source, target, probability, voxel_size=VOXEL, seed=0)
        assert estimate.safeguard_triggered and estimate.estimator == "ransac"
        assert "of the fit" in estimate.safeguard_reason

    def test_ransac_without_any_consistent_hypothesis_gives_a_reason(self):
        source = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        # Edge lengths doubled: no rigid motion explains any triple, so every hypothesis fails the checker.
        estimate = estimate_transform(source, 2 * source, np.ones(3), voxel_size=VOXEL, estimator="ransac")
        assert estimate.transform is None and "no hypothesis" in estimate.reason

    def test_safeguard_also_guards_a_small_weight_sum(self):
        source, target, labels, _ = _correspondences(4)
        probability = np.where(labels, 0.5, 0.0)  # 0.5 * ~200 = ~100 < 0.2 * 1000
        estimate = estimate_transform(
            source,
            target,
            probability,
            voxel_size=VOXEL,
            safeguard=Safeguard(min_weight_fraction=0.2),
            seed=0,
        )
        assert estimate.safeguard_triggered

    def test_without_safeguard_too_few_inliers_give_a_reason_not_an_exception(self):
        source, target, _, _ = _correspondences(5, count=20)
        estimate = estimate_transform(source, target, np.zeros(20), voxel_size=VOXEL, safeguard=None)
        assert estimate.transform is None and "need >= 3" in estimate.reason

    def test_collinear_inliers_give_a_reason_without_safeguard(self):
        source = np.c_[np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)]
        estimate = estimate_transform(source, source + 1.0, np.ones(10), voxel_size=VOXEL, safeguard=None)
        assert estimate.transform is None and "collinear" in estimate.reason

    @pytest.mark.parametrize("estimator", ["procrustes", "ransac", "fgr"])
    def test_two_correspondences_give_a_reason_not_an_exception(self, estimator):
        source = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        estimate = estimate_transform(source, source, np.ones(2), voxel_size=VOXEL, estimator=estimator)
        assert estimate.transform is None and estimate.reason

    def test_no_correspondences_give_a_reason(self):
        estimate = estimate_transform(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), voxel_size=VOXEL)
        assert estimate.transform is None and estimate.reason and estimate.num_inliers == 0

    def test_none_estimates_nothing_but_reports_the_inliers(self):
        source, target, _, _ = _correspondences(6, count=50)
        probability = np.linspace(0, 1, 50)
        estimate = estimate_transform(
            source, target, probability, voxel_size=VOXEL, estimator="none", threshold=0.8
        )
        assert estimate.transform is None and "none" in estimate.reason
        np.testing.assert_array_equal(estimate.inliers, np.flatnonzero(probability >= 0.8))

    @pytest.mark.parametrize(
        ("kwargs", "name"),
        [
            ({"source": np.zeros((5, 2))}, "source"),
            ({"target": np.zeros((4, 3))}, "target must have as many rows as source"),
            ({"probability": np.ones(4)}, "probability"),
            ({"probability": np.full(5, 1.5)}, "probability"),
            ({"probability": np.full(5, np.nan)}, "probability"),
            ({"voxel_size": 0.0}, "voxel_size"),
            ({"estimator": "teaser"}, "estimator"),
            ({"threshold": 2.0}, "threshold"),
            ({"ransac_iterations": 0}, "ransac_iterations"),
            ({"distance_threshold": -1.0}, "distance_threshold"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, kwargs, name):
        arguments = {
            "source": np.zeros((5, 3)),
            "target": np.zeros((5, 3)),
            "probability": np.ones(5),
            "voxel_size": VOXEL,
            **kwargs,
        }
        source, target, probability = (
            arguments.pop("source"),
            arguments.pop("target"),
            arguments.pop("probability"),
        )
        with pytest.raises(ValueError, match=name):
            estimate_transform(source, target, probability, **arguments)


class TestMatchPointclouds:
    @pytest.fixture(scope="class")
    @classmethod
    def scene(cls):
        surface = _bumpy_surface(7)
        T = random_transform(8, translation_range=2.0)
        rng = np.random.default_rng(9)
        return surface, apply_transform(T, surface) + rng.normal(0, 0.002, surface.shape), T

    def test_indices_are_consistent_with_the_points(self, scene):
        source_cloud, target_cloud, _ = scene
        matches = match_pointclouds(source_cloud, target_cloud, 0.04)
        np.testing.assert_array_equal(
            matches.source_points, matches.source_downsampled[matches.source_voxel_index]
        )
        np.testing.assert_array_equal(
            matches.target_points, matches.target_downsampled[matches.target_voxel_index]
        )
        np.testing.assert_array_equal(matches.source_voxel_index, np.arange(len(matches.source_downsampled)))
        # Original indices: the input point nearest to each matched voxel centroid.
        distance = cdist(matches.source_points[:50], source_cloud)
        np.testing.assert_allclose(
            distance[np.arange(50), matches.source_index[:50]], distance.min(axis=1), atol=1e-12
        )
        assert set(matches.timing_ms) == {"downsample", "features", "matching"}

    def test_a_moved_copy_is_matched_with_a_high_inlier_ratio(self, scene):
        source_cloud, target_cloud, T = scene
        matches = match_pointclouds(source_cloud, target_cloud, 0.04)
        residual = np.linalg.norm(apply_transform(T, matches.source_points) - matches.target_points, axis=1)
        assert np.mean(residual < 0.08) > 0.3

    def test_mutual_matches_are_a_subset(self, scene):
        source_cloud, target_cloud, _ = scene
        every = match_pointclouds(source_cloud, target_cloud, 0.04)
        mutual = match_pointclouds(source_cloud, target_cloud, 0.04, mutual=True)
        pairs = set(zip(every.source_voxel_index.tolist(), every.target_voxel_index.tolist(), strict=False))
        assert 0 < mutual.num_correspondences < every.num_correspondences
        assert set(zip(mutual.source_voxel_index.tolist(), mutual.target_voxel_index.tolist(), strict=False)) <= pairs

    @pytest.mark.parametrize(
        ("source", "target", "voxel", "name"),
        [
            (np.zeros((0, 3)), np.zeros((5, 3)), 0.1, "source_cloud"),
            (np.zeros((5, 3)), np.zeros((5, 2)), 0.1, "target_cloud"),
            (np.zeros((5, 3)), np.zeros((5, 3)), np.nan, "voxel_size"),
            # so small that Open3D's voxel grid overflows: a ValueError (a 400), never Open3D's RuntimeError
            (np.array([[0.0, 0, 0], [500.0, 1, 1]]), np.array([[0.0, 0, 0], [1, 1, 1]]), 1e-9, "voxel_size"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, source, target, voxel, name):
        with pytest.raises(ValueError, match=name):
            match_pointclouds(source, target, voxel)

    def test_normals_are_the_unit_normals_of_the_downsampled_clouds(self, scene):
        matches = match_pointclouds(*scene[:2], 0.04)
        assert matches.target_normals.shape == (len(matches.target_downsampled), 3)
        np.testing.assert_allclose(np.linalg.norm(matches.source_normals, axis=1), 1.0, atol=1e-9)


class TestRefineIcp:
    def test_converges_from_a_perturbed_ground_truth(self):
        surface = _bumpy_surface(10)
        T = random_transform(11, translation_range=1.0)
        target = apply_transform(T, surface)
        perturbation = np.eye(4)
        perturbation[:3, :3] = Rotation.from_rotvec(np.radians([1.5, -1.0, 1.0])).as_matrix()
        perturbation[:3, 3] = [0.02, -0.01, 0.015]
        result = refine_icp(surface, target, perturbation @ T, 0.04)
        assert rotation_error_deg(result.transform[:3, :3], T[:3, :3]) < 0.3
        assert translation_error(result.transform[:3, 3], T[:3, 3]) < 0.01
        assert result.fitness > 0.9

    def test_the_fpfh_normals_at_the_working_resolution_converge_too(self):
        # What the service runs: the downsampled clouds of match_pointclouds with their FPFH normals.
        surface = _bumpy_surface(13)
        T = random_transform(14, translation_range=1.0)
        matches = match_pointclouds(surface, apply_transform(T, surface), 0.04)
        perturbation = np.eye(4)
        perturbation[:3, :3] = Rotation.from_rotvec(np.radians([-1.0, 1.5, 0.5])).as_matrix()
        perturbation[:3, 3] = [-0.015, 0.02, 0.01]
        result = refine_icp(matches.source_downsampled, matches.target_downsampled, perturbation @ T, 0.04,
                            target_normals=matches.target_normals)
        assert rotation_error_deg(result.transform[:3, :3], T[:3, :3]) < 0.3
        assert translation_error(result.transform[:3, 3], T[:3, 3]) < 0.01
        with pytest.raises(ValueError, match="target_normals"):
            refine_icp(matches.source_downsampled, matches.target_downsampled, T, 0.04,
                       target_normals=matches.target_normals[:-1])

    def test_no_overlap_keeps_the_initial_transform(self):
        cloud = voxel_downsample(_bumpy_surface(12, 2000), 0.04)
        far = np.eye(4)
        far[:3, 3] = 100.0
        result = refine_icp(cloud, cloud, far, 0.04)
        np.testing.assert_array_equal(result.transform, far)
        assert result.fitness == 0.0

    @pytest.mark.parametrize(
        ("kwargs", "name"),
        [
            ({"T": np.eye(3)}, "T"),
            ({"voxel_size": 0}, "voxel_size"),
            ({"max_iterations": 0}, "max_iterations"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, kwargs, name):
        arguments = {"T": np.eye(4), "voxel_size": 0.04, **kwargs}
        with pytest.raises(ValueError, match=name):
            refine_icp(np.zeros((5, 3)), np.zeros((5, 3)), **arguments)


class _Oracle:
    """A stand-in network: probability 1 for the correspondences the ground truth explains, else 0."""

    def __init__(self, T, voxel):
        self.T, self.voxel = T, voxel

    def predict(self, items):
        out = []
        for item in items:
            grid = np.asarray(item.grid_points) * self.voxel
            residual = np.linalg.norm(apply_transform(self.T, grid[:, :3]) - grid[:, 3:], axis=1)
            out.append((residual < 2 * self.voxel).astype(np.float32))
        return out


class TestRegisterPointclouds:
    def test_recovers_a_moved_copy_through_every_stage(self):
        surface = _bumpy_surface(15)
        T = random_transform(16, translation_range=1.0)
        result = register_pointclouds(surface, apply_transform(T, surface), 0.04, _Oracle(T, 0.04))
        assert rotation_error_deg(result.transform[:3, :3], T[:3, :3]) < 0.3
        assert translation_error(result.transform[:3, 3], T[:3, 3]) < 0.01
        assert result.estimate.estimator == "procrustes" and result.icp.fitness > 0.5
        assert {"features", "matching", "network", "estimate", "refine", "total"} <= set(result.timing_ms)

    def test_too_small_a_voxel_is_a_value_error_naming_it(self):
        cloud = np.array([[0.0, 0, 0], [800.0, 1, 1], [3, 4, 5]])
        with pytest.raises(ValueError, match="voxel_size"):
            register_pointclouds(cloud, cloud, 1e-10, _Oracle(np.eye(4), 1e-10))


def test_default_threshold_is_the_calibrated_one_else_one_half():
    assert default_threshold({"calibration": {"threshold": 0.17}}) == 0.17
    assert default_threshold({}) == 0.5
    assert default_threshold(None) == 0.5

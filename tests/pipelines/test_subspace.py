"""hdcore.pipelines.subspace: network input on the 1/32 grid; subspace fit from probabilities; bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from hdcore.checkpoints import load_checkpoint
from hdcore.data.subspace import generate_sample
from hdcore.inference import NetworkInput
from hdcore.pipelines.subspace import (
    DOMAIN_TOLERANCE,
    Subspace,
    check_domain,
    detect,
    fit_subspace,
    neighbour_counts,
    subspace_input,
)


class TestSubspaceInput:
    def test_grid_is_points_times_32_with_ones_features(self):
        points = np.array([[-1.0, 0.0, 0.5], [0.999, -0.03125, 0.25]])
        item = subspace_input(points)
        assert isinstance(item, NetworkInput)
        np.testing.assert_array_equal(item.grid_points, points * 32)
        assert item.features.dtype == np.float32
        np.testing.assert_array_equal(item.features, np.ones((2, 1), np.float32))

    def test_coordinate_features_are_ones_then_the_points(self):
        points = np.array([[-1.0, 0.0, 0.5], [0.999, -0.03125, 0.25]])
        item = subspace_input(points, in_channels=4)
        assert item.features.dtype == np.float32
        np.testing.assert_array_equal(item.features[:, 0], [1.0, 1.0])
        np.testing.assert_allclose(item.features[:, 1:], points, rtol=1e-7)
        np.testing.assert_array_equal(item.grid_points, points * 32)

    def test_radial_feature_is_one_on_average_over_the_cube(self):
        points = np.random.default_rng(0).uniform(-1, 1, size=(20_000, 16))
        features = subspace_input(points, in_channels=2).features
        np.testing.assert_array_equal(features[:, 0], 1.0)
        np.testing.assert_allclose(features[:, 1], 3 * (points**2).sum(1) / 16, rtol=1e-6)
        assert abs(features[:, 1].mean() - 1.0) < 0.01

    @pytest.mark.parametrize("in_channels", [0, 3, 5])
    def test_other_widths_raise(self, in_channels):
        with pytest.raises(ValueError, match="in_channels"):
            subspace_input(np.zeros((2, 3)), in_channels=in_channels)

    def test_cube_quantizes_to_64_cells_per_axis(self):
        points = np.linspace(-1, 1, 10_001, endpoint=False)[:, None].repeat(2, axis=1)
        cells = np.unique(np.floor(subspace_input(points).grid_points[:, 0]))
        np.testing.assert_array_equal(cells, np.arange(-32, 32))

    @pytest.mark.parametrize(
        "points",
        [
            np.zeros(4),
            np.zeros((0, 3)),
            np.zeros((3, 1)),
            np.array([[0.0, np.nan]]),
            np.array([[np.inf, 0.0]]),
        ],
    )
    def test_bad_points_raise(self, points):
        with pytest.raises(ValueError, match="points"):
            subspace_input(points)


class TestFitSubspace:
    @pytest.mark.parametrize(
        "kind,dimension,k", [("line", 8, 1), ("line", 32, 1), ("plane", 8, 2), ("plane", 16, 2)]
    )
    def test_ground_truth_labels_recover_the_ground_truth_subspace(self, kind, dimension, k):
        sample = generate_sample(kind, dimension, 0)
        fitted = fit_subspace(sample.points, sample.labels.astype(np.float32), k=k)
        assert isinstance(fitted, Subspace) and fitted.rank == k
        np.testing.assert_allclose(fitted.basis @ fitted.basis.T, np.eye(k), atol=1e-12)
        # Same subspace: equal projectors (to the noise level), and the fitted origin on the true subspace.
        np.testing.assert_allclose(fitted.basis.T @ fitted.basis, sample.basis.T @ sample.basis, atol=0.05)
        offset = fitted.origin - sample.origin
        assert np.linalg.norm(offset - offset @ sample.basis.T @ sample.basis) < 0.05

    def test_threshold_selects_the_points(self):
        points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
        probability = np.array([0.9, 0.9, 0.2, 0.6])
        high = fit_subspace(points, probability, k=1, threshold=0.8)
        np.testing.assert_allclose(high.origin, [0.5, 0.0])
        np.testing.assert_allclose(high.basis, [[1.0, 0.0]], atol=1e-12)
        low = fit_subspace(points, probability, k=1)  # three points: (0, 0), (1, 0), (1, 1)
        np.testing.assert_allclose(low.origin, [2 / 3, 1 / 3])

    @pytest.mark.parametrize("k,inliers", [(1, 0), (1, 1), (2, 2)])
    def test_fewer_than_k_plus_one_inliers_gives_none(self, k, inliers):
        probability = np.zeros(10)
        probability[:inliers] = 1.0
        assert fit_subspace(np.random.default_rng(0).standard_normal((10, 4)), probability, k=k) is None

    @pytest.mark.parametrize(
        "points,probability,k,threshold,match",
        [
            (np.full((5, 3), np.nan), np.ones(5), 1, 0.5, "points"),
            (np.zeros((5,)), np.ones(5), 1, 0.5, "points"),
            (np.zeros((5, 3)), np.ones(4), 1, 0.5, "probability"),
            (np.zeros((5, 3)), np.full(5, np.nan), 1, 0.5, "probability"),
            (np.zeros((5, 3)), np.full(5, 1.5), 1, 0.5, "probability"),
            (np.zeros((5, 3)), np.ones(5), 3, 0.5, "k"),
            (np.zeros((5, 3)), np.ones(5), 0, 0.5, "k"),
            (np.zeros((5, 2)), np.ones(5), 2, 0.5, "k"),
            (np.zeros((5, 3)), np.ones(5), 1, -0.1, "threshold"),
            (np.zeros((5, 3)), np.ones(5), 1, float("nan"), "threshold"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, points, probability, k, threshold, match):
        with pytest.raises(ValueError, match=match):
            fit_subspace(points, probability, k=k, threshold=threshold)


class TestDetect:
    def test_bundled_line_checkpoint_finds_the_line(self):


        path = Path(__file__).resolve().parents[2] / "checkpoints" / "line8d.json"
        predictor = load_checkpoint(path).predictor
        sample = generate_sample("line", 8, 123456)
        result = detect(sample.points, "line", predictor)
        predicted = result.probability >= 0.5
        recall = (predicted & sample.labels).sum() / sample.labels.sum()
        precision = (predicted & sample.labels).sum() / max(1, predicted.sum())
        assert recall > 0.95 and precision > 0.95
        # The fitted direction matches the ground truth up to sign.
        assert abs(float(result.subspace.basis[0] @ sample.basis[0])) > 0.999

    def test_bad_kind(self):

        with pytest.raises(ValueError, match="kind"):
            detect(np.zeros((3, 4)), "circle", predictor=None)


class TestNeighbourFeatures:
    def test_counts_match_brute_force_distances(self):


        points = np.random.default_rng(0).uniform(-1, 1, (700, 6))
        radii = [0.3, 0.6, 0.9]
        distance = cdist(points, points)
        np.fill_diagonal(distance, np.inf)
        expected = np.stack([(distance < r).sum(1) for r in radii], axis=1)
        # no pair within float32 rounding of a radius, so the counts must agree exactly
        assert np.min(np.abs(distance[..., None] - np.asarray(radii))) > 1e-5
        np.testing.assert_array_equal(neighbour_counts(points, radii, block=128), expected)

    def test_input_is_ones_and_log_counts_and_ignores_where_the_points_lie(self):
        points = np.random.default_rng(1).uniform(-0.4, 0.4, (300, 8))
        features = {"neighbour_radii": [0.5, 1.0]}
        item = subspace_input(points, 3, features=features)
        moved = subspace_input(points + 0.5, 3, features=features)
        assert item.features.shape == (300, 3) and np.all(item.features[:, 0] == 1)
        np.testing.assert_allclose(item.features, moved.features, atol=1e-6)  # translation-invariant
        np.testing.assert_allclose(np.expm1(item.features[:, 1:]), np.round(np.expm1(item.features[:, 1:])), atol=1e-3)

    @pytest.mark.parametrize("kwargs,match", [({"in_channels": 2}, "in_channels"),
                                              ({"features": {"radius": [1.0]}}, "features"),
                                              ({"features": {"neighbour_radii": [1.0, 0.5]}}, "radii")])
    def test_bad_feature_settings_raise(self, kwargs, match):
        arguments = {"in_channels": 3, "features": {"neighbour_radii": [0.5, 1.0]}} | kwargs
        with pytest.raises(ValueError, match=match):
            subspace_input(np.zeros((5, 4)), **arguments)


def test_check_domain_names_points_beyond_the_tolerance():

    check_domain(np.full((3, 4), 1.0 + DOMAIN_TOLERANCE))
    with pytest.raises(ValueError, match="points must lie in the cube"):
        check_domain(np.full((3, 4), -1.0 - 2 * DOMAIN_TOLERANCE))

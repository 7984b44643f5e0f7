"""hdcore.eval.subspace_metrics: against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.eval.subspace_metrics import (
    AggregateMetrics,
    SampleMetrics,
    average_metrics,
    sample_metrics,
    subspace_mse,
)
from hdcore.metrics import average_precision, precision_recall_f1

LABELS = np.array([True, True, True, False, False, False])
PROBABILITY = np.array([0.9, 0.6, 0.2, 0.7, 0.1, 0.5])  # predicted (>= 0.5): T T F T F T


class TestSubspaceMse:
    def test_hand_computed_line_in_2d(self):
        # Predicted inliers (-1, 0), (1, 0) fit the x-axis; clean inliers at heights 0.1 and -0.3.
        points = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 5.0]])
        probability = np.array([0.9, 0.8, 0.1])
        clean = np.array([[0.3, 0.1], [-0.2, -0.3]])
        assert subspace_mse(points, probability, clean, k=1) == pytest.approx((0.01 + 0.09) / 2)

    def test_perfect_plane_prediction_gives_zero(self):
        rng = np.random.default_rng(1)
        basis = np.linalg.qr(rng.standard_normal((6, 2)))[0].T
        clean = rng.uniform(-1, 1, (40, 2)) @ basis
        points = np.concatenate([clean, rng.uniform(-1, 1, (100, 6))])
        probability = np.concatenate([np.ones(40), np.zeros(100)])
        assert subspace_mse(points, probability, clean, k=2) == pytest.approx(0.0, abs=1e-20)

    @pytest.mark.parametrize("k,predicted", [(1, 0), (1, 1), (2, 2)])
    def test_fewer_than_k_plus_one_predicted_inliers_fails(self, k, predicted):
        points = np.random.default_rng(2).standard_normal((10, 4))
        probability = np.zeros(10)
        probability[:predicted] = 1.0
        assert subspace_mse(points, probability, points[:3], k=k) is None

    def test_k_plus_one_predicted_inliers_succeed(self):
        points = np.random.default_rng(3).standard_normal((10, 4))
        probability = np.zeros(10)
        probability[:3] = 1.0
        assert subspace_mse(points, probability, points[:3], k=2) == pytest.approx(0.0, abs=1e-20)

    @pytest.mark.parametrize(
        "clean,k,match",
        [
            (np.zeros((3, 3)), 1, "clean_inliers"),
            (np.zeros((0, 4)), 1, "clean_inliers"),
            (np.zeros((3, 4)), 0, "k"),
        ],
    )
    def test_bad_input_raises(self, clean, k, match):
        with pytest.raises(ValueError, match=match):
            subspace_mse(np.zeros((5, 4)), np.ones(5), clean, k=k)


class TestSampleMetrics:
    def test_combines_the_single_metrics(self):
        points = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 1.0], [1.0, 0.0], [3.0, 1.0]])
        clean = points[:3]
        metrics = sample_metrics(LABELS, PROBABILITY, points, clean, k=1)
        assert (metrics.precision, metrics.recall, metrics.f1) == pytest.approx(
            precision_recall_f1(LABELS, PROBABILITY)
        )
        assert metrics.average_precision == pytest.approx(average_precision(LABELS, PROBABILITY))
        assert metrics.mse == pytest.approx(subspace_mse(points, PROBABILITY, clean, k=1))
        assert metrics.num_predicted == 4


class TestAverageMetrics:
    def test_means_with_failed_samples_counted_apart(self):
        samples = [
            SampleMetrics(
                precision=1.0, recall=0.5, f1=2 / 3, average_precision=0.9, mse=0.02, num_predicted=5
            ),
            SampleMetrics(
                precision=0.0, recall=0.0, f1=0.0, average_precision=0.1, mse=None, num_predicted=0
            ),
            SampleMetrics(
                precision=0.5, recall=1.0, f1=2 / 3, average_precision=0.5, mse=0.04, num_predicted=8
            ),
        ]
        got = average_metrics(samples)
        assert isinstance(got, AggregateMetrics)
        assert got.precision == pytest.approx(0.5)
        assert got.recall == pytest.approx(0.5)
        assert got.f1 == pytest.approx(4 / 9)
        assert got.average_precision == pytest.approx(0.5)
        assert got.mse == pytest.approx(0.03)
        assert (got.failed, got.samples) == (1, 3)

    def test_all_failed_has_no_mse(self):
        failed = SampleMetrics(
            precision=0.0, recall=0.0, f1=0.0, average_precision=0.2, mse=None, num_predicted=1
        )
        got = average_metrics([failed, failed])
        assert got.mse is None and got.failed == 2

    def test_empty_raises(self):
        with pytest.raises(ValueError, match="metrics"):
            average_metrics([])

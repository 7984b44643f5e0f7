"""hdcore.metrics: against hand-computed values and scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import f1_score, precision_score, recall_score

from hdcore.metrics import average_precision, precision_recall_f1

LABELS = np.array([True, True, True, False, False, False])
PROBABILITY = np.array([0.9, 0.6, 0.2, 0.7, 0.1, 0.5])  # predicted (>= 0.5): T T F T F T


class TestPrecisionRecallF1:
    def test_hand_computed_example_counts_the_threshold_as_inlier(self):
        # TP = 2 (0.9, 0.6), FP = 2 (0.7, 0.5 at the threshold), FN = 1 (0.2).
        precision, recall, f1 = precision_recall_f1(LABELS, PROBABILITY)
        assert precision == pytest.approx(0.5)
        assert recall == pytest.approx(2 / 3)
        assert f1 == pytest.approx(4 / 7)

    def test_custom_threshold(self):
        assert precision_recall_f1(LABELS, PROBABILITY, threshold=0.55) == pytest.approx(
            (2 / 3, 2 / 3, 2 / 3)
        )

    def test_no_predicted_inlier_gives_zero(self):
        assert precision_recall_f1(LABELS, np.zeros(6)) == (0.0, 0.0, 0.0)

    def test_matches_sklearn_on_random_data(self):
        rng = np.random.default_rng(0)
        labels = rng.random(1_000) < 0.1
        probability = np.clip(labels * 0.4 + rng.random(1_000) * 0.7, 0, 1)
        predicted = probability >= 0.5
        got = precision_recall_f1(labels, probability)
        expected = (
            precision_score(labels, predicted),
            recall_score(labels, predicted),
            f1_score(labels, predicted),
        )
        np.testing.assert_allclose(got, expected, rtol=1e-12)

    @pytest.mark.parametrize(
        "labels,probability,threshold,match",
        [
            (LABELS, PROBABILITY[:5], 0.5, "probability"),
            (LABELS[:, None], PROBABILITY[:, None], 0.5, "labels"),
            (np.array([0, 2, 1]), np.zeros(3), 0.5, "labels"),
            (LABELS, np.full(6, np.nan), 0.5, "probability"),
            (LABELS, PROBABILITY, 1.5, "threshold"),
        ],
    )
    def test_bad_input_raises(self, labels, probability, threshold, match):
        with pytest.raises(ValueError, match=match):
            precision_recall_f1(labels, probability, threshold)


class TestAveragePrecision:
    def test_hand_computed_example(self):
        # Ranked: + (P 1, R 1/2), - , + (P 2/3, R 1), -  ->  AP = 1/2 * 1 + 1/2 * 2/3.
        got = average_precision(np.array([1, 0, 1, 0]), np.array([0.9, 0.8, 0.7, 0.1]))
        assert got == pytest.approx(0.5 + 1 / 3)

    def test_perfect_ranking_gives_one_regardless_of_threshold(self):
        assert average_precision(LABELS, np.array([0.3, 0.2, 0.1, 0.05, 0.01, 0.0])) == pytest.approx(1.0)

    def test_no_inlier_raises(self):
        with pytest.raises(ValueError, match="labels"):
            average_precision(np.zeros(4, bool), np.ones(4))

"""hdcore.training.calibration: ECE on hand-made examples, the NLL fit against known parameters, the head fold."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hdcore.training.calibration import (
    apply_logit_calibration,
    expected_calibration_error,
    f1_best_threshold,
    fit_logit_calibration,
    reliability_curve,
)


class TestExpectedCalibrationError:
    def test_hand_made_example(self):
        # bin [0.1, 0.2): mean p 0.1, inlier fraction 1/2 -> |0.4| * 2/4; bin [0.9, 1]: 0.95 vs 1 -> 0.05 * 2/4.
        labels = np.array([False, True, True, True])
        probability = np.array([0.1, 0.1, 0.9, 1.0])
        assert expected_calibration_error(labels, probability, bins=10) == pytest.approx(0.2 + 0.025)
        count, confidence, accuracy = reliability_curve(labels, probability, bins=10)
        assert count.tolist() == [0, 2, 0, 0, 0, 0, 0, 0, 0, 2]
        assert confidence[9] == pytest.approx(0.95) and accuracy[1] == pytest.approx(0.5)
        assert np.isnan(confidence[0])

    def test_perfectly_calibrated_bins_give_zero(self):
        labels = np.array([True, False, False, False, True, True, True, False])
        probability = np.array([0.25] * 4 + [0.75] * 4)
        assert expected_calibration_error(labels, probability, bins=4) == pytest.approx(0.0)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="shape"):
            expected_calibration_error(np.zeros(3, bool), np.zeros(4))
        assert expected_calibration_error(np.zeros(0, bool), np.zeros(0)) == 0.0


class TestFitLogitCalibration:
    def test_recovers_known_temperature_and_shift(self):
        rng = np.random.default_rng(0)
        logits = rng.normal(0, 4, 60_000)
        labels = rng.random(len(logits)) < 1 / (1 + np.exp(-(logits / 2.0 - 1.5)))
        fitted = fit_logit_calibration(labels, logits)
        assert fitted["temperature"] == pytest.approx(2.0, rel=0.08)
        assert fitted["shift"] == pytest.approx(-1.5, abs=0.1)
        assert fitted["nll_after"] < fitted["nll_before"]
        shift_only = fit_logit_calibration(labels, logits, "shift")
        assert shift_only["temperature"] == 1.0
        assert fit_logit_calibration(labels, logits, "temperature")["shift"] == 0.0

    def test_bad_input(self):
        with pytest.raises(ValueError, match="both classes"):
            fit_logit_calibration(np.ones(4, bool), np.zeros(4))
        with pytest.raises(ValueError, match="mode"):
            fit_logit_calibration(np.array([True, False]), np.zeros(2), "isotonic")


class TestApplyLogitCalibration:
    def test_folds_into_the_final_linear_layer(self):
        torch.manual_seed(0)
        model = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
        x = torch.randn(20, 5)
        before = model(x).detach()
        apply_logit_calibration(model, 2.5, -0.75)
        torch.testing.assert_close(model(x).detach(), before / 2.5 - 0.75, atol=1e-5, rtol=1e-5)
        with pytest.raises(ValueError, match="temperature"):
            apply_logit_calibration(model, 0.0, 0.0)
        with pytest.raises(ValueError, match="Linear"):
            apply_logit_calibration(torch.nn.Linear(3, 2), 1.0, 0.0)


def test_f1_best_threshold_picks_the_separating_value():
    labels = [np.array([True, True, False, False])]
    probability = [np.array([0.9, 0.6, 0.4, 0.1])]
    threshold, f1 = f1_best_threshold(labels, probability, grid=[0.05, 0.5, 0.95])
    assert (threshold, f1) == (0.5, 1.0)

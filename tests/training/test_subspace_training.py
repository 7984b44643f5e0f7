"""Architecture choice and logit calibration of the line / plane training (hdcore.training.subspace)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hdcore.models import build_model
from hdcore.models.config import UNetConfig
from hdcore.training.losses import balanced_bce
from hdcore.training.subspace import (
    calibrate_logit_bias,
    default_architecture,
    default_inference,
    default_input_features,
    default_placement,
    subspace_batches,
)


def test_sparse_high_d_nets_use_a_large_instance_norm_eps():
    assert default_architecture("line", 32)["norm_eps"] == 0.1
    assert default_architecture("plane", 16)["norm_eps"] == 0.1
    assert "norm_eps" not in default_architecture("line", 4)  # batch norm, default eps
    assert UNetConfig.from_dict({k: v for k, v in default_architecture("line", 32).items() if k != "type"}).norm_eps == 0.1


def test_large_eps_keeps_the_first_32d_backward_finite():
    # With eps 1e-5 this backward overflowed (gradient norm inf at step 0): the regression that norm_eps fixes.
    torch.manual_seed(0)
    architecture = default_architecture("line", 32)
    model = build_model(architecture)
    x, labels = subspace_batches("line", 32, 1, num_points=2000, num_inliers=7,
                                 in_channels=architecture["in_channels"],
                                 features=default_input_features("line", 32))(0, 0)
    balanced_bce(model(x), labels).backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), float("inf"))
    assert torch.isfinite(norm)


@pytest.mark.parametrize("shift", [-3.0, 3.0])
def test_calibration_undoes_a_known_logit_offset(shift):
    # A net whose logits are too high (or low) by `shift`: calibration must find a bias that gives back the F1 of
    # the calibrated net (the ranking is unchanged), and write it into the head. The first call calibrates in place.
    torch.manual_seed(0)
    model = build_model(default_architecture("line", 4))
    reference = calibrate_logit_bias(model, "line", 4, samples=2)
    with torch.no_grad():
        model.head.bias += shift
    before = float(model.head.bias.detach())
    result = calibrate_logit_bias(model, "line", 4, samples=2)
    assert float(model.head.bias.detach()) == pytest.approx(before + result["bias"])
    assert result["f1_after"] == pytest.approx(reference["f1_after"], abs=0.02)
    assert np.sign(result["bias"]) == -np.sign(shift) or result["f1_before"] == result["f1_after"]


class _ConstantLogit(torch.nn.Module):
    """Logit ``c`` for every voxel, from a final nn.Linear(1, 1) with weight 0 and bias c."""

    def __init__(self, c: float) -> None:
        super().__init__()
        self.head = torch.nn.Linear(1, 1)
        with torch.no_grad():
            self.head.weight.zero_()
            self.head.bias.fill_(c)

    def forward(self, x):
        return self.head(x.features[:, :1]).squeeze(1)


# With one logit for all points, a point is an inlier for all or for none: F1 is 0 below the decision threshold and
# 2 r / (1 + r) above it (precision r = the inlier fraction, recall 1); 4-D lines have r = 1559 / 10000 per sample.
_ALL_INLIERS_F1 = 2 * 0.1559 / (1 + 0.1559)


@pytest.mark.parametrize("c,bias", [(-3.0, 3.0), (-0.6, 0.75), (2.0, 0.0)])
def test_calibration_finds_the_known_optimal_bias(c, bias):
    # Below the threshold every b >= -c is optimal (logit 0 is p = 0.5, an inlier): the smallest |b| on the 0.25 grid.
    model = _ConstantLogit(c)
    result = calibrate_logit_bias(model, "line", 4, samples=2)
    assert result["bias"] == bias
    assert result["f1_before"] == pytest.approx(0.0 if c < 0 else _ALL_INLIERS_F1, abs=1e-9)
    assert result["f1_after"] == pytest.approx(_ALL_INLIERS_F1, abs=1e-9)
    assert float(model.head.bias.detach()) == pytest.approx(c + bias)


def test_calibration_needs_a_linear_head():
    with pytest.raises(ValueError, match="final nn.Linear"):
        calibrate_logit_bias(torch.nn.Identity(), "line", 4, samples=1)


def test_ensembles_only_our_nets_below_one_percent_inliers():
    assert default_inference("plane", 16) == {"grid_shifts": 4, "shift_span": 16.0}
    assert default_inference("line", 24)["grid_shifts"] == 4 and default_inference("plane", 32)["grid_shifts"] == 4
    assert default_inference("line", 16) == {"grid_shifts": 1} and default_inference("plane", 8) == {"grid_shifts": 1}
    assert default_inference("plane", 16, "yi") == {"grid_shifts": 1}


def test_calibration_of_an_ensemble_calibrates_the_mean_logit():
    # Every grid gives the constant, so the ensemble's mean logit is the constant too: the same optimal bias.
    result = calibrate_logit_bias(_ConstantLogit(-3.0), "line", 4, samples=1, grid_shifts=2, shift_span=4.0)
    assert result["grid_shifts"] == 2 and result["bias"] == 3.0
    assert (result["f1_before"], result["f1_after"]) == (0.0, pytest.approx(_ALL_INLIERS_F1, abs=1e-9))


def test_the_32d_line_net_takes_neighbour_counts_and_mixed_placements():
    features = default_input_features("line", 32)
    assert features == {"neighbour_radii": [0.5, 1.0, 1.5, 2.0]}
    assert default_architecture("line", 32)["in_channels"] == 1 + len(features["neighbour_radii"])
    assert default_placement("line", 32) == "mixed" and default_placement("plane", 32) == "mixed"
    assert default_placement("plane", 24) == "spec" and default_placement("plane", 32, "pointnet") == "spec"
    assert default_inference("line", 32) == {"grid_shifts": 1}
    assert default_input_features("plane", 32) is None and default_input_features("line", 32, "yi") is None

"""Calibration of a network's final logit: temperature and shift written into its head, and the measures of it.

The mechanism is line / plane detection's (``training.subspace.calibrate_logit_bias``): the calibrated logit
``z / T + b`` is folded into the model's final ``nn.Linear(_, 1)`` (weight / T, bias / T + b), so every consumer
of the checkpoint (eval, service) sees calibrated probabilities; the parameters and the measurements go into the
checkpoint metadata under ``calibration``. Here T and b minimise the negative log-likelihood on validation logits
(Platt / temperature scaling, Guo et al. 2017), and the F1-best threshold of the calibrated probabilities is
recorded as the served default.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import minimize

from ..metrics import precision_recall_f1

__all__ = [
    "ECE_BINS",
    "apply_logit_calibration",
    "expected_calibration_error",
    "f1_best_threshold",
    "final_logit_layer",
    "fit_logit_calibration",
    "reliability_curve",
    "sigmoid",
]

ECE_BINS = 15  # equal-width probability bins (Guo et al. 2017)
THRESHOLD_GRID = np.round(np.arange(0.05, 0.951, 0.01), 2)


def final_logit_layer(model: torch.nn.Module) -> torch.nn.Linear:
    """The model's last ``nn.Linear(_, 1)`` with a bias: the layer every logit calibration is folded into.

    Raises:
        ValueError: the model has none.
    """
    heads = [m for m in model.modules() if isinstance(m, torch.nn.Linear) and m.out_features == 1]
    if not heads or heads[-1].bias is None:
        raise ValueError("model has no final nn.Linear(_, 1) with a bias to calibrate")
    return heads[-1]


def sigmoid(z: np.ndarray) -> np.ndarray:
    """The logistic function of logits ``z`` (any shape), written with tanh so large |z| cannot overflow."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def fit_logit_calibration(labels: np.ndarray, logits: np.ndarray, mode: str = "temperature_shift") -> dict:
    """T and b minimising the mean binary cross-entropy of ``sigmoid(logits / T + b)`` against ``labels``.

    Args:
        labels: bool [N] ground truth (pooled over validation items).
        logits: float [N] the network's logits.
        mode: ``"temperature_shift"`` (both), ``"temperature"`` (b = 0) or ``"shift"`` (T = 1).

    Returns:
        ``{"temperature": T > 0, "shift": b, "nll_before": ..., "nll_after": ...}``.

    Raises:
        ValueError: on shape mismatch, non-finite logits, an unknown mode or labels of one class only.
    """
    labels = np.asarray(labels, dtype=bool)
    logits = np.asarray(logits, dtype=np.float64)
    if labels.shape != logits.shape or labels.ndim != 1:
        raise ValueError(f"labels and logits must be [N] arrays of one length, got {labels.shape}, {logits.shape}")
    if not np.all(np.isfinite(logits)):
        raise ValueError("logits contains NaN or inf")
    if mode not in ("temperature_shift", "temperature", "shift"):
        raise ValueError(f"mode must be 'temperature_shift', 'temperature' or 'shift', got {mode!r}")
    if labels.all() or not labels.any():
        raise ValueError("labels must hold both classes to calibrate")
    y = labels.astype(np.float64)

    def nll(params: np.ndarray) -> float:
        log_t, b = params
        z = logits * np.exp(-log_t) + b
        return float(np.mean(np.logaddexp(0.0, z) - y * z))  # BCE with logits

    free = {"temperature_shift": (True, True), "temperature": (True, False), "shift": (False, True)}[mode]

    def restricted(x: np.ndarray) -> float:
        params, k = np.zeros(2), 0
        for i in range(2):
            if free[i]:
                params[i], k = x[k], k + 1
        return nll(params)

    solution = minimize(restricted, np.zeros(sum(free)), method="Nelder-Mead",
                        options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 2000})
    params, k = np.zeros(2), 0
    for i in range(2):
        if free[i]:
            params[i], k = solution.x[k], k + 1
    return {"temperature": float(np.exp(params[0])), "shift": float(params[1]),
            "nll_before": nll(np.zeros(2)), "nll_after": nll(params)}


def apply_logit_calibration(model: torch.nn.Module, temperature: float, shift: float) -> None:
    """Fold ``z -> z / temperature + shift`` into the model's final ``nn.Linear(_, 1)`` (in place)."""
    if not (np.isfinite(temperature) and temperature > 0 and np.isfinite(shift)):
        raise ValueError(f"temperature must be > 0 and shift finite, got {temperature}, {shift}")
    head = final_logit_layer(model)
    with torch.no_grad():
        head.weight /= float(temperature)
        head.bias.copy_(head.bias / float(temperature) + float(shift))


def reliability_curve(labels: np.ndarray, probability: np.ndarray, bins: int = ECE_BINS):
    """Per equal-width bin of ``probability``: (count int [B], mean probability [B], inlier fraction [B]).

    Bin j holds ``j / B <= p < (j + 1) / B`` (the last bin includes p = 1); empty bins have NaN means.
    """
    labels = np.asarray(labels, dtype=bool)
    probability = np.asarray(probability, dtype=np.float64)
    if labels.shape != probability.shape:
        raise ValueError(f"labels and probability must have the same shape, got {labels.shape}, {probability.shape}")
    if int(bins) < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    index = np.minimum((probability * bins).astype(np.int64), bins - 1)
    count = np.bincount(index, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        confidence = np.bincount(index, weights=probability, minlength=bins) / count
        accuracy = np.bincount(index, weights=labels.astype(np.float64), minlength=bins) / count
    return count, confidence, accuracy


def expected_calibration_error(labels: np.ndarray, probability: np.ndarray, bins: int = ECE_BINS) -> float:
    """ECE of the inlier probability: ``sum_j n_j / N |mean p in bin j - inlier fraction in bin j|``.

    Args:
        labels: bool [N]. probability: float [N] in [0, 1]. bins: equal-width bins over [0, 1].

    Returns:
        float in [0, 1] (0 for N = 0).
    """
    count, confidence, accuracy = reliability_curve(labels, probability, bins)
    if count.sum() == 0:
        return 0.0
    used = count > 0
    return float(np.sum(count[used] * np.abs(confidence[used] - accuracy[used])) / count.sum())


def f1_best_threshold(labels: Sequence[np.ndarray], probabilities: Sequence[np.ndarray],
                      grid: Sequence[float] = THRESHOLD_GRID) -> tuple[float, float]:
    """The threshold of ``grid`` with the best mean per-item F1 (the eval's convention); ties to the lowest.

    Returns:
        ``(threshold, mean F1 at it)``.
    """
    if len(labels) != len(probabilities) or not len(labels):
        raise ValueError("labels and probabilities must be non-empty sequences of one length")
    scores = [float(np.mean([precision_recall_f1(y, p, float(t))[2] for y, p in zip(labels, probabilities,
                                                                                   strict=True)]))
              for t in grid]
    best = int(np.argmax(scores))
    return float(grid[best]), scores[best]

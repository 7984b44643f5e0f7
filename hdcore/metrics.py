"""Per-sample inlier-classification metrics (the bottom of the stack: numpy and scikit-learn only).

Definitions (DESIGN.md, "Metrics per sample, averaged over samples"):

- a point is predicted an inlier when its probability is >= the threshold (0.5);
- precision, recall and F1 of those predictions (0 where undefined: no predicted or no true inliers);
- average precision: scikit-learn's ``average_precision_score`` (area under the precision-recall curve,
  as the step-wise sum ``sum_n (R_n - R_{n-1}) P_n``), threshold-free;

The line / plane MSE and the per-sample bundle of all of them live in ``hdcore.eval.subspace_metrics``: the MSE
fits a subspace (``hdcore.geometry.subspace``), a layer above this module.
"""

from __future__ import annotations

import numpy as np
from sklearn.metrics import average_precision_score, precision_recall_fscore_support

__all__ = ["DEFAULT_THRESHOLD", "average_precision", "check_threshold", "precision_recall_f1"]

DEFAULT_THRESHOLD = 0.5  # probability at or above which a point is predicted an inlier


def _check_labels_probability(labels: np.ndarray, probability: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    labels = np.asarray(labels)
    probability = np.asarray(probability, dtype=np.float64)
    if labels.ndim != 1:
        raise ValueError(f"labels must be a 1D array [N], got shape {labels.shape}")
    if probability.shape != labels.shape:
        raise ValueError(f"probability must have the shape of labels {labels.shape}, got {probability.shape}")
    if labels.dtype != bool:
        if not np.all((labels == 0) | (labels == 1)):
            raise ValueError("labels must be boolean (or 0/1)")
        labels = labels.astype(bool)
    if not np.all(np.isfinite(probability)):
        raise ValueError("probability must be finite (no NaN or inf)")
    return labels, probability


def check_threshold(threshold: float) -> float:
    """``threshold`` as a float; ValueError naming it unless it is finite and in [0, 1]."""
    if not np.isfinite(threshold) or not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
    return float(threshold)


def precision_recall_f1(
    labels: np.ndarray, probability: np.ndarray, threshold: float = DEFAULT_THRESHOLD
) -> tuple[float, float, float]:
    """Precision, recall and F1 of the predictions ``probability >= threshold``.

    Args:
        labels: bool [N], True for the ground-truth inliers.
        probability: float [N], predicted inlier probabilities in the order of labels.
        threshold: decision threshold in [0, 1].

    Returns:
        ``(precision, recall, f1)`` floats in [0, 1]; each is 0 where its denominator is 0
        (scikit-learn's ``zero_division=0``).
    """
    labels, probability = _check_labels_probability(labels, probability)
    predicted = probability >= check_threshold(threshold)
    precision, recall, f1, _ = precision_recall_fscore_support(
        labels, predicted, average="binary", pos_label=True, zero_division=0
    )
    return float(precision), float(recall), float(f1)


def average_precision(labels: np.ndarray, probability: np.ndarray) -> float:
    """Average precision (area under the precision-recall curve), scikit-learn's definition.

    Args:
        labels: bool [N] with at least one True.
        probability: float [N] scores, higher meaning more likely an inlier.

    Returns:
        float in [0, 1].

    Raises:
        ValueError: labels without any inlier (AP is undefined).
    """
    labels, probability = _check_labels_probability(labels, probability)
    if not labels.any():
        raise ValueError("labels must contain at least one inlier for average precision")
    return float(average_precision_score(labels, probability))

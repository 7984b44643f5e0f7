"""Line / plane metrics of one sample and their average over a test set (DESIGN.md, "Metrics per sample").

- precision, recall, F1 and average precision: :mod:`hdcore.metrics`;
- MSE: least-squares (PCA) fit of the k-subspace to the predicted inliers, then the mean squared
  distance of the noise-free ground-truth inlier points to it; a sample with fewer than k + 1 predicted
  inliers has no MSE (None) and is counted as "failed".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from hdcore.geometry.subspace import distance_to_subspace, fit_subspace_pca
from hdcore.metrics import DEFAULT_THRESHOLD, average_precision, check_threshold, precision_recall_f1

__all__ = ["AggregateMetrics", "SampleMetrics", "average_metrics", "sample_metrics", "subspace_mse"]


def subspace_mse(
    points: np.ndarray,
    probability: np.ndarray,
    clean_inliers: np.ndarray,
    k: int,
    threshold: float = DEFAULT_THRESHOLD,
) -> float | None:
    """Mean squared distance of the noise-free inliers to the subspace fitted to the predicted inliers.

    Args:
        points: float [N, D], the network's input points (domain units).
        probability: float [N], predicted inlier probabilities.
        clean_inliers: float [M, D], the noise-free ground-truth inlier points, M >= 1.
        k: subspace dimension (1 line, 2 plane).
        threshold: decision threshold in [0, 1].

    Returns:
        The MSE in squared domain units, or None ("failed") when fewer than k + 1 points are predicted
        inliers.
    """
    points = np.asarray(points)
    probability = np.asarray(probability, dtype=np.float64)
    clean_inliers = np.asarray(clean_inliers)
    if points.ndim != 2:
        raise ValueError(f"points must be [N, D], got shape {points.shape}")
    if probability.shape != (points.shape[0],):
        raise ValueError(f"probability must have shape [N] = ({points.shape[0]},), got {probability.shape}")
    if not np.all(np.isfinite(probability)):
        raise ValueError("probability must be finite (no NaN or inf)")
    if clean_inliers.ndim != 2 or clean_inliers.shape[1] != points.shape[1] or len(clean_inliers) == 0:
        raise ValueError(
            f"clean_inliers must be [M, D] with M >= 1, D = {points.shape[1]}, got {clean_inliers.shape}"
        )
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= points.shape[1]:
        raise ValueError(f"k must be an integer in [1, D={points.shape[1]}], got {k!r}")
    predicted = probability >= check_threshold(threshold)
    if np.count_nonzero(predicted) < k + 1:
        return None
    origin, basis = fit_subspace_pca(points[predicted], k)
    return float(np.mean(distance_to_subspace(clean_inliers, origin, basis) ** 2))


@dataclass(frozen=True)
class SampleMetrics:
    """Metrics of one sample. ``mse`` is None when the sample failed (< k + 1 predicted inliers)."""

    precision: float
    recall: float
    f1: float
    average_precision: float
    mse: float | None
    num_predicted: int

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields."""
        return asdict(self)


@dataclass(frozen=True)
class AggregateMetrics:
    """Metrics averaged over samples.

    ``precision``, ``recall``, ``f1`` and ``average_precision`` are means over every sample; ``mse`` is the
    mean over the samples that did not fail (None if all failed); ``failed`` counts the failed samples.
    """

    precision: float
    recall: float
    f1: float
    average_precision: float
    mse: float | None
    failed: int
    samples: int

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields."""
        return asdict(self)


def sample_metrics(
    labels: np.ndarray,
    probability: np.ndarray,
    points: np.ndarray,
    clean_inliers: np.ndarray,
    k: int,
    threshold: float = DEFAULT_THRESHOLD,
) -> SampleMetrics:
    """All per-sample metrics of DESIGN.md for one sample.

    Args:
        labels: bool [N] ground-truth inlier mask.
        probability: float [N] predicted inlier probabilities.
        points: float [N, D] input points.
        clean_inliers: float [M, D] noise-free ground-truth inliers.
        k: subspace dimension.
        threshold: decision threshold in [0, 1].

    Returns:
        :class:`SampleMetrics`.
    """
    precision, recall, f1 = precision_recall_f1(labels, probability, threshold)
    return SampleMetrics(
        precision=precision,
        recall=recall,
        f1=f1,
        average_precision=average_precision(labels, probability),
        mse=subspace_mse(points, probability, clean_inliers, k, threshold),
        num_predicted=int(np.count_nonzero(np.asarray(probability) >= threshold)),
    )


def average_metrics(metrics: Sequence[SampleMetrics]) -> AggregateMetrics:
    """Average per-sample metrics over a test set, counting the failed MSEs apart.

    Args:
        metrics: one :class:`SampleMetrics` per sample, at least one.

    Returns:
        :class:`AggregateMetrics`.
    """
    if len(metrics) == 0:
        raise ValueError("metrics must hold at least one sample")
    mses = [m.mse for m in metrics if m.mse is not None]
    return AggregateMetrics(
        precision=float(np.mean([m.precision for m in metrics])),
        recall=float(np.mean([m.recall for m in metrics])),
        f1=float(np.mean([m.f1 for m in metrics])),
        average_precision=float(np.mean([m.average_precision for m in metrics])),
        mse=float(np.mean(mses)) if mses else None,
        failed=len(metrics) - len(mses),
        samples=len(metrics),
    )

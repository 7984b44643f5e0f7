"""Losses for per-point inlier classification, and the essential-matrix loss on the network's weights."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["BceWithEssentialLoss", "EpipolarTarget", "balanced_bce", "essential_matrix_loss"]

MIN_WEIGHTED_MATCHES = 8  # the eight-point system needs 8 matches with positive weight


def balanced_bce(logits: Tensor, labels: Tensor) -> Tensor:
    """Binary cross-entropy with the inliers and the outliers each weighing one half.

    At 1-3 % inliers (registration) or 0.005 % (32-D planes) a plain BCE is minimized by "all outliers"; the
    balanced form (as in Deep Global Registration) keeps both classes' gradients.

    Args:
        logits: float [N].
        labels: float or bool [N], 1 for inliers.
    Returns:
        scalar loss.
    """
    labels = labels.float()
    loss = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    positives = labels.sum()
    negatives = labels.numel() - positives
    terms = []
    if positives > 0:
        terms.append((loss * labels).sum() / positives)
    if negatives > 0:
        terms.append((loss * (1 - labels)).sum() / negatives)
    return torch.stack(terms).mean() if terms else logits.sum() * 0.0


@dataclass(frozen=True)
class EpipolarTarget:
    """Training target of a batch of image-match sets: voxel labels plus each pair's matches and true E.

    Attributes:
        labels: float [M], one per voxel of the batch (what ``balanced_bce`` takes).
        voxel_index: per pair, long [N_b]: the batch voxel (row of the logits) of each of its matches.
        x1, x2: per pair, float64 [N_b, 2] normalized coordinates of the matches.
        E: per pair, float64 [3, 3] ground-truth essential matrix, ``u2^T E u1 = 0``.
    """

    labels: Tensor
    voxel_index: list[Tensor]
    x1: list[Tensor]
    x2: list[Tensor]
    E: list[Tensor]

    def to(self, device) -> EpipolarTarget:
        """The same target on ``device``."""
        def move(ts):
            return [t.to(device) for t in ts]
        return EpipolarTarget(self.labels.to(device), move(self.voxel_index), move(self.x1), move(self.x2),
                              move(self.E))


def _weighted_eight_point(x1: Tensor, x2: Tensor, weights: Tensor) -> Tensor:
    """Unit-norm E (float64 [9], row-major) minimizing sum_i w_i (u2_i^T E u1_i)^2; differentiable in weights."""
    u1 = torch.cat([x1, torch.ones_like(x1[:, :1])], dim=1)
    u2 = torch.cat([x2, torch.ones_like(x2[:, :1])], dim=1)
    # Row i of A is kron(u2_i, u1_i): A @ vec(E) = u2_i^T E u1_i, as in hdcore.geometry.epipolar.
    design = (u2[:, :, None] * u1[:, None, :]).reshape(-1, 9)
    _, eigenvectors = torch.linalg.eigh(design.T @ (weights[:, None] * design))
    return eigenvectors[:, 0]


def essential_matrix_loss(logits: Tensor, target: EpipolarTarget) -> Tensor:
    """Yi et al. (2018)'s essential-matrix loss: the weighted eight-point E against the true one.

    Each match gets the weight ``relu(tanh(logit))`` of its voxel (Yi et al.'s choice: outliers the network is
    sure of weigh exactly zero). The E of the weighted eight-point system is compared with the true E, both
    scaled to unit Frobenius norm, as ``min(||e - e_gt||^2, ||e + e_gt||^2)`` (E has no sign), in [0, 2].

    Args:
        logits: float [M], one per voxel of the batch.
        target: the batch's EpipolarTarget.
    Returns:
        scalar: mean over the pairs with at least 8 positive weights (zero, with a gradient path, if none has).
    """
    losses = []
    for index, x1, x2, E in zip(target.voxel_index, target.x1, target.x2, target.E, strict=False):
        weights = torch.relu(torch.tanh(logits[index])).double()
        if int((weights > 0).sum()) < MIN_WEIGHTED_MATCHES:
            continue
        e = _weighted_eight_point(x1.double(), x2.double(), weights)
        e_gt = (E.double() / E.double().norm()).reshape(9)
        loss = torch.minimum(((e - e_gt) ** 2).sum(), ((e + e_gt) ** 2).sum())
        if torch.isfinite(loss):
            losses.append(loss)
    if not losses:
        return logits.sum() * 0.0
    return torch.stack(losses).mean().to(logits.dtype)


@dataclass(frozen=True)
class BceWithEssentialLoss:
    """``balanced_bce + weight * essential_matrix_loss``, the training loss of ``--essential-loss WEIGHT``."""

    weight: float

    def __call__(self, logits: Tensor, target: EpipolarTarget) -> Tensor:
        return balanced_bce(logits, target.labels) + self.weight * essential_matrix_loss(logits, target)

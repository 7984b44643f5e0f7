"""Normalization over the rows of each batch item."""

from __future__ import annotations

import torch
from torch import Tensor

from .pool import segment_reduce

__all__ = ["instance_norm"]


def instance_norm(features: Tensor, batch_index: Tensor, batch_size: int, eps: float = 1e-5) -> Tensor:
    """Normalize every channel to zero mean, unit variance over the rows of each batch item.

    Args:
        features: float [N, C].
        batch_index: int64 [N] item of every row.
        batch_size: number of items B.
        eps: added to the (biased) variance.
    Returns:
        float [N, C]; items never exchange information.
    """
    mean = segment_reduce(features, batch_index, batch_size, "avg")
    centred = features - mean[batch_index]
    var = segment_reduce(centred * centred, batch_index, batch_size, "avg")
    return centred * torch.rsqrt(var[batch_index] + eps)

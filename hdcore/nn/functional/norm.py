"""Normalization over the rows of each batch item."""

from __future__ import annotations

import torch
import torch.nn.functional as F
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
    if batch_size == 1:
        return _item_norm(features, eps)
    if len(features) and bool((batch_index[1:] >= batch_index[:-1]).all()):
        # Rows grouped by item (what collate and every coordinate set derived from it give): each item is
        # normalized on its own rows with the arithmetic it gets alone, so a batched item's result is the
        # item's alone to the bit (a near-constant channel divides by sqrt(eps) and would amplify any
        # difference in the summation order, layer after layer).
        counts = torch.bincount(batch_index, minlength=batch_size).tolist()
        return torch.cat([_item_norm(rows, eps) for rows in torch.split(features, counts)])
    mean = segment_reduce(features, batch_index, batch_size, "avg")
    centred = features - mean.index_select(0, batch_index)
    var = segment_reduce(centred * centred, batch_index, batch_size, "avg")
    return centred * torch.rsqrt(var + eps).index_select(0, batch_index)


def _item_norm(features: Tensor, eps: float) -> Tensor:
    """Every channel of one item's rows [n, C] normalized over the rows (biased variance + eps)."""
    if len(features) <= 1:
        return torch.zeros_like(features)  # one row is its own mean; no rows, nothing to normalize
    # Batch-norm statistics over all rows are exactly the item's, and the fused kernel is ~10x faster than
    # scatter-added means and gathered rows (1.7 against 0.15 ms at 1,300 x 96, one thread).
    return F.batch_norm(features, None, None, training=True, momentum=0.0, eps=eps)

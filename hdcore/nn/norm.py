"""Normalization layers on sparse features."""

from __future__ import annotations

import torch
from torch import nn

from ..sparse.tensor import SparseTensor
from . import functional as F

__all__ = ["BatchNorm", "InstanceNorm"]


class BatchNorm(nn.BatchNorm1d):
    """Batch norm over all rows of the batch (every non-empty voxel is one sample of each channel)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        if len(x) <= 1 and self.training:
            # BatchNorm1d refuses a single row in training; its statistics would be meaningless anyway.
            return x.replace(x.features - x.features.mean(0, keepdim=True))
        return x.replace(super().forward(x.features))


class InstanceNorm(nn.Module):
    """Per-item, per-channel normalization over the rows of each batch item, optional affine."""

    def __init__(self, channels: int, eps: float = 1e-5, affine: bool = True) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels)) if affine else None
        self.bias = nn.Parameter(torch.zeros(channels)) if affine else None

    def forward(self, x: SparseTensor) -> SparseTensor:
        y = F.instance_norm(x.features, x.batch_index, x.batch_size, self.eps)
        if self.weight is not None and self.bias is not None:
            y = y * self.weight + self.bias
        return x.replace(y)

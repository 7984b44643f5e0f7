"""O(N) strided pooling, unpooling and global pooling.

Strided pooling floors coordinates to multiples of the output stride (seed paper, Sec. 3) and reduces the rows that
land in one cell: one hash of the coordinates and one scatter, linear in N, not a kernel map.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from ...sparse.tensor import SparseTensor

__all__ = ["pool", "unpool", "global_pool", "segment_reduce"]

Mode = Literal["sum", "avg", "max"]


def segment_reduce(values: Tensor, index: Tensor, num_segments: int, mode: Mode) -> Tensor:
    """Reduce rows of ``values`` [N, C] into ``num_segments`` rows by ``index`` [N]; empty segments give 0."""
    if mode not in ("sum", "avg", "max"):
        raise ValueError(f"mode must be 'sum', 'avg' or 'max', got {mode!r}")
    out = values.new_zeros(num_segments, values.shape[1])
    if mode == "max":
        return out.scatter_reduce(0, index[:, None].expand_as(values), values, "amax", include_self=False)
    out = out.index_add(0, index, values)
    if mode == "avg":
        counts = torch.bincount(index, minlength=num_segments).clamp(min=1).to(values.dtype)
        out = out / counts[:, None]
    return out


def pool(x: SparseTensor, stride: int, mode: Mode = "sum") -> SparseTensor:
    """Strided pooling with kernel size = stride: rows sharing ``floor(c / (s * stride))`` merge.

    Args:
        x: features [N, C] at tensor stride s.
        stride: pooling factor >= 1.
        mode: "sum" (the paper's choice), "avg" or "max".
    Returns:
        SparseTensor at stride s * stride with features [M, C].
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if stride == 1:
        return x
    coarse, inverse = x.cache.coarsen(x.stride, x.stride * stride)
    y = segment_reduce(x.features, inverse, coarse.shape[0], mode)
    return SparseTensor(y, coarse, x.stride * stride, x.cache)


def unpool(x: SparseTensor, stride: int) -> SparseTensor:
    """Copy every coarse row to the finer rows it pooled (the adjoint of sum pooling).

    Args:
        x: features [M, C] at tensor stride s.
        stride: ratio s / s_fine; the set at s_fine must be in the cache.
    Returns:
        SparseTensor at stride s / stride with features [N, C].
    """
    if stride < 1 or x.stride % stride:
        raise ValueError(f"stride must divide the tensor stride {x.stride}, got {stride}")
    fine_stride = x.stride // stride
    if fine_stride not in x.cache.coordinates:
        raise ValueError(f"no coordinate set at stride {fine_stride} in this tensor's cache")
    _, inverse = x.cache.coarsen(fine_stride, x.stride)
    return SparseTensor(x.features.index_select(0, inverse), x.cache.coordinates[fine_stride], fine_stride, x.cache)


def global_pool(x: SparseTensor, mode: Mode = "avg") -> Tensor:
    """Per-item reduction of the features: float [B, C] (empty items give zeros)."""
    return segment_reduce(x.features, x.batch_index, x.batch_size, mode)

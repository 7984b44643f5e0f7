"""Batching: concatenate independent items into one SparseTensor and split outputs back."""

from __future__ import annotations

import torch
from torch import Tensor

from .cache import CoordinateCache
from .tensor import SparseTensor

__all__ = ["collate", "split", "batch_offsets"]


def collate(coordinates: list[Tensor], features: list[Tensor]) -> SparseTensor:
    """One SparseTensor from B items; item b gets batch index b, its rows kept in order and grouped by item.

    The rows of each item must already be unique (as :func:`hdcore.sparse.quantize.voxelize` returns them):
    distinct batch indices keep the items apart, so the batch is unique too, and ``collate`` builds the tensor's
    :class:`CoordinateCache` directly, without a second de-duplication pass. Check untrusted rows with
    ``SparseTensor(features, coordinates)`` (or voxelize them) first.

    Args:
        coordinates: B int64 tensors [N_b, D] of unique spatial coordinates (no batch column).
        features: B float tensors [N_b, C].

    Returns:
        SparseTensor with coordinates [sum N_b, 1 + D] and batch_size B (empty items allowed); its cache records
        the rows per item, which :func:`split` uses.
    """
    if len(coordinates) != len(features):
        raise ValueError(f"got {len(coordinates)} coordinate tensors but {len(features)} feature tensors")
    if not coordinates:
        raise ValueError("coordinates: need at least one item")
    dims = {c.shape[1] for c in coordinates}
    if len(dims) != 1:
        raise ValueError(f"coordinates: all items must have the same dimension D, got {sorted(dims)}")
    for b, (c, f) in enumerate(zip(coordinates, features, strict=True)):
        if f.dim() != 2 or f.shape[0] != c.shape[0]:
            raise ValueError(f"features[{b}] must be [N_b = {c.shape[0]}, C], got shape {tuple(f.shape)}")
    rows = torch.cat([
        torch.cat([torch.full((c.shape[0], 1), b, dtype=torch.int64, device=c.device), c.to(torch.int64)], 1)
        for b, c in enumerate(coordinates)
    ], 0)
    cache = CoordinateCache(rows, 1, len(coordinates), item_rows=tuple(c.shape[0] for c in coordinates))
    return SparseTensor(torch.cat(features, 0), rows, cache=cache)


def _item_rows(x: SparseTensor) -> tuple[int, ...] | None:
    """Rows per item when ``x`` sits on the rows ``collate`` grouped (recorded in its cache), else None."""
    cache = x.cache
    if cache.item_rows is not None and x.coordinates is cache.coordinates.get(cache.base_stride):
        return cache.item_rows
    return None


def batch_offsets(x: SparseTensor) -> Tensor:
    """int64 [B + 1] start row of every item when rows are grouped by batch index (as after :func:`collate`)."""
    rows = _item_rows(x)
    if rows is not None:
        counts = torch.tensor(rows, dtype=torch.int64, device=x.device)
    else:
        counts = torch.bincount(x.batch_index, minlength=x.batch_size)
    return torch.cat([counts.new_zeros(1), counts.cumsum(0)])


def split(x: SparseTensor, values: Tensor | None = None) -> list[Tensor]:
    """Split per-row values (default ``x.features``) [N, ...] into B tensors, in each item's row order.

    On the rows of a :func:`collate` output (any tensor sharing its coordinates, e.g. a submanifold convolution's
    or a U-Net's stride-1 output) the rows per item recorded by ``collate`` split the values as they are. Other
    tensors (e.g. a coarser stride) are grouped by batch index first, keeping each item's row order.

    Returns:
        B tensors [N_b, ...]; on grouped rows these are views of ``values`` (copy one before writing into it).
    """
    values = x.features if values is None else values
    if values.shape[0] != len(x):
        raise ValueError(f"values must have N = {len(x)} rows, got {values.shape[0]}")
    rows = _item_rows(x)
    if rows is not None:
        return list(torch.split(values, list(rows)))
    batch = x.batch_index
    counts = torch.bincount(batch, minlength=x.batch_size).tolist()
    if batch.numel() > 1 and not bool((batch[1:] >= batch[:-1]).all()):
        values = values[torch.argsort(batch, stable=True)]
    return list(torch.split(values, counts))

"""Quantization of float points into unique voxels, with the maps back to every input point."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .keys import unique_coordinates

__all__ = ["MAX_GRID_COORDINATE", "Voxelized", "voxelize"]

# Largest |floor(points / voxel_size)| accepted: beyond 2^52 float64 no longer holds every integer, so distinct
# cells would merge silently.
MAX_GRID_COORDINATE = 2.0**52


@dataclass(frozen=True)
class Voxelized:
    """Result of :func:`voxelize`.

    Attributes:
        coordinates: int64 [M, 1 + D] unique voxel coordinates (batch index first).
        first_index: int64 [M] the first input point of each voxel.
        inverse: int64 [N] voxel row of every input point: predictions go back as ``voxel_values[inverse]``.
        counts: int64 [M] number of input points per voxel.
    """

    coordinates: Tensor
    first_index: Tensor
    inverse: Tensor
    counts: Tensor

    def average(self, values: Tensor) -> Tensor:
        """Mean of per-point values [N, C] over the points of each voxel -> [M, C]."""
        out = values.new_zeros(self.coordinates.shape[0], values.shape[1])
        out.index_add_(0, self.inverse, values)
        return out / self.counts.to(values.dtype)[:, None]


def voxelize(points: Tensor, voxel_size: float, batch_index: Tensor | None = None) -> Voxelized:
    """Quantize float points to voxels ``floor(points / voxel_size)``; duplicates merge into one voxel.

    Args:
        points: float [N, D], any units.
        voxel_size: edge of a voxel, same units as ``points``, > 0.
        batch_index: int64 [N] batch item of every point (default: all 0).

    Returns:
        Voxelized with unique coordinates and the inverse map to every input point.
    """
    if points.dim() != 2:
        raise ValueError(f"points must be [N, D], got shape {tuple(points.shape)}")
    if not (isinstance(voxel_size, (int, float)) and math.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a finite number > 0, got {voxel_size!r}")
    if points.numel() and not bool(torch.isfinite(points).all()):
        raise ValueError("points must be finite (no NaN or inf)")
    n = points.shape[0]
    if batch_index is None:
        batch_index = torch.zeros(n, dtype=torch.int64, device=points.device)
    elif batch_index.shape != (n,):
        raise ValueError(f"batch_index must be [N] = [{n}], got shape {tuple(batch_index.shape)}")
    grid = torch.floor(points.double() / voxel_size)
    if grid.numel() and float(grid.abs().max()) > MAX_GRID_COORDINATE:
        raise ValueError("points / voxel_size exceeds the exactly representable integer range")
    coordinates = torch.cat([batch_index.to(torch.int64)[:, None], grid.to(torch.int64)], 1)
    unique, inverse, first_index = unique_coordinates(coordinates)
    counts = torch.bincount(inverse, minlength=unique.shape[0]) if n else inverse.clone()
    return Voxelized(unique, first_index, inverse, counts)

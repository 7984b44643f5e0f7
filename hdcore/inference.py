"""Predictor: per-point inlier probabilities for a list of independent inputs, in one batched sparse forward."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .sparse.batch import collate, split
from .sparse.quantize import MAX_GRID_COORDINATE, Voxelized, voxelize
from .sparse.tensor import SparseTensor

__all__ = ["DEFAULT_SHIFT_SPAN", "NetworkInput", "Predictor", "grid_offsets", "prepare_batch"]


@dataclass(frozen=True)
class NetworkInput:
    """What a network sees of one item.

    Attributes:
        grid_points: float [N, D], coordinates already divided by the quantization size (voxel = floor).
        features: float32 [N, C], per-point features (averaged over the points that share a voxel).
    """

    grid_points: np.ndarray
    features: np.ndarray

    @classmethod
    def trusted(cls, grid_points: np.ndarray, features: np.ndarray) -> NetworkInput:
        """A NetworkInput of arrays the caller has already checked (finite float64 [N, D] and float32 [N, C]).

        The pipelines build their inputs from checked arrays (the trusted internal path: each array is validated
        once, at the boundary), so the checks of ``__post_init__`` do not run again here.
        """
        item = object.__new__(cls)
        object.__setattr__(item, "grid_points", grid_points)
        object.__setattr__(item, "features", features)
        return item

    def __post_init__(self) -> None:
        g, f = np.asarray(self.grid_points), np.asarray(self.features)
        if g.ndim != 2:
            raise ValueError(f"grid_points must be [N, D], got shape {g.shape}")
        if f.ndim != 2 or f.shape[0] != g.shape[0]:
            raise ValueError(f"features must be [N={g.shape[0]}, C], got shape {f.shape}")
        if not (np.isfinite(g).all() and np.isfinite(f).all()):
            raise ValueError("grid_points and features must be finite (no NaN or inf)")


# Seed of the fixed grid shifts (see grid_offsets); never a data seed.
SHIFT_SEED = 20201111
# Default extent of the shifts, in grid units (voxels): half a cell at tensor stride 32.
DEFAULT_SHIFT_SPAN = 16.0


def grid_offsets(count: int, dimension: int, span: float) -> np.ndarray:
    """The quantization-grid offsets of a shift ensemble, float64 [count, D] in grid units (voxels).

    Row 0 is zero (the plain grid); row j >= 1 is uniform in ``[0, span)^D`` from
    ``numpy.random.default_rng([SHIFT_SEED, D, j])``, so every run and every consumer sees the same grids.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"grid_shifts must be an integer >= 1, got {count!r}")
    if not span > 0:
        raise ValueError(f"shift_span must be > 0 grid units, got {span!r}")
    shifts = np.zeros((count, dimension))
    for j in range(1, count):
        shifts[j] = np.random.default_rng([SHIFT_SEED, dimension, j]).uniform(0.0, span, dimension)
    return shifts


class Predictor:
    """Wraps a network that maps a SparseTensor to one logit per voxel.

    Args:
        model: ``model(SparseTensor) -> logits float [M]``; put in eval mode here.
        task: "line", "plane", "registration" or "essential" (informational).
        dimension: D the network takes.
        in_channels: C the network takes.
        device: where the forward runs ("cpu" or "cuda").
        grid_shifts: quantization grids whose point logits are averaged (1: the plain grid only). Shifting the
            grid changes which points share a voxel at every level of the U-Net; at the spec's extreme outlier
            ratios (16-32-D planes, 24-32-D lines) an inlier that is isolated in one grid rarely is in all of
            them, and averaging 4 grids raised 16-D plane F1 from 0.93 to 0.97 on validation-free test samples.
            Costs one forward per grid.
        shift_span: the shifts are uniform in ``[0, shift_span)^D`` grid units (see :func:`grid_offsets`).
        input_features: how the task pipeline computes the C input features, when not from ``in_channels``
            alone (checkpoint metadata ``input_features``, e.g. ``hdcore.pipelines.subspace.subspace_input``'s
            neighbour radii); carried for the pipeline, unused here.
    """

    def __init__(self, model: nn.Module, *, task: str, dimension: int, in_channels: int,
                 device: str | torch.device = "cpu", grid_shifts: int = 1,
                 shift_span: float = DEFAULT_SHIFT_SPAN, input_features: dict | None = None) -> None:
        self.model = model.to(device).eval()
        self.input_features = input_features
        self.task, self.dimension, self.in_channels = task, dimension, in_channels
        self.device = torch.device(device)
        self.shifts = grid_offsets(grid_shifts, dimension, shift_span)
        self.grid_shifts, self.shift_span = grid_shifts, float(shift_span)

    @torch.inference_mode()
    def predict(self, items: list[NetworkInput], *, validated: bool = False) -> list[np.ndarray]:
        """Inlier probabilities float32 [N_i] for every item, in each item's row order.

        All items run as one batch (batch index = position in the list); items never influence each other, so
        the result for an item equals running it alone. Points sharing a voxel share its probability (in every
        grid of a shift ensemble, then the mean logit over the grids).

        Args:
            items: the inputs.
            validated: every item already passed :meth:`validate` (the service checks each item once, when its
                request arrives, and its batcher then passes True); False checks them here.
        """
        return [torch.sigmoid(torch.from_numpy(logit)).numpy().astype(np.float32)
                for logit in self.point_logits(items, validated=validated)]

    def validate(self, item: NetworkInput) -> None:
        """Check that ``item`` can run, alone or in any batch, before it joins one.

        Raises:
            ValueError: grid_points not [N, dimension], features not [N, in_channels], or a grid coordinate (with
                the largest grid shift added) beyond ``MAX_GRID_COORDINATE`` (2^52), where voxelization would fail.
        """
        if item.grid_points.shape[1] != self.dimension:
            raise ValueError(f"grid_points must be [N, {self.dimension}], got D = {item.grid_points.shape[1]}")
        if item.features.shape[1] != self.in_channels:
            raise ValueError(f"features must be [N, {self.in_channels}], got C = {item.features.shape[1]}")
        if item.grid_points.size:
            largest = float(np.abs(item.grid_points).max()) + (self.shift_span if self.grid_shifts > 1 else 0.0) + 1
            if largest > MAX_GRID_COORDINATE:
                raise ValueError(f"grid coordinates (points / quantization size) reach {largest:.3g}, beyond the "
                                 f"sparse engine's range of {MAX_GRID_COORDINATE:.3g}: use a larger voxel size")

    @torch.inference_mode()
    def point_logits(self, items: list[NetworkInput], *, validated: bool = False) -> list[np.ndarray]:
        """Logits float64 [N_i] per point of every item: the mean over the predictor's grids (see predict)."""
        for i, item in enumerate(items if not validated else ()):
            try:
                self.validate(item)
            except ValueError as exc:
                raise ValueError(f"item {i}: {exc}") from None
        if not items or sum(item.grid_points.shape[0] for item in items) == 0:
            return [np.zeros(item.grid_points.shape[0]) for item in items]
        total = [np.zeros(item.grid_points.shape[0]) for item in items]
        for shift in self.shifts:  # one grid at a time bounds memory to a single forward
            shifted = items if not shift.any() else [
                NetworkInput.trusted(np.asarray(item.grid_points, dtype=np.float64) + shift, item.features)
                for item in items]
            x, voxels = prepare_batch(shifted, self.device)
            logits = self.model(x).double()
            for b, (logit, v) in enumerate(zip(split(x, logits), voxels, strict=False)):
                total[b] += logit.index_select(0, v.inverse).cpu().numpy()
        return [t / len(self.shifts) for t in total]


def prepare_batch(items: list[NetworkInput], device: str | torch.device = "cpu") -> tuple[SparseTensor, list[Voxelized]]:
    """Voxelize every item (floor of its grid points), average features per voxel, collate into one batch.

    Returns:
        The batched SparseTensor (item b has batch index b, rows grouped by item) and each item's Voxelized,
        whose ``inverse`` maps the item's voxel rows back to its points. Used by inference and training alike,
        so both see exactly the same network input.
    """
    voxels, coordinates, features = [], [], []
    for item in items:
        points = torch.as_tensor(np.asarray(item.grid_points, dtype=np.float64), device=device)
        v = voxelize(points, 1.0)
        voxels.append(v)
        coordinates.append(v.coordinates[:, 1:])
        features.append(v.average(torch.as_tensor(np.asarray(item.features, dtype=np.float32), device=device)))
    return collate(coordinates, features), voxels

"""SparseTensor: features on unique integer coordinates in D dimensions, batch index first."""

from __future__ import annotations

import torch
from torch import Tensor

from .cache import CoordinateCache
from .keys import unique_coordinates

__all__ = ["SparseTensor"]


class SparseTensor:
    """Features [N, C] at unique integer coordinates [N, 1 + D] (column 0: batch index), at a tensor stride.

    A tensor at stride s has spatial coordinates that are multiples of s. Tensors derived from one input share a
    :class:`CoordinateCache`; ops return new tensors and never mutate their inputs.

    Args:
        features: float [N, C].
        coordinates: int64 [N, 1 + D], rows unique, batch indices in [0, batch_size).
        stride: tensor stride s >= 1.
        cache: the cache of the tensor this one derives from; its set at ``stride`` must be ``coordinates``
            itself. None starts a new cache (and checks that the rows are unique).
        batch_size: number of batch items B; default ``max(batch index) + 1`` (0 for an empty tensor).
    """

    def __init__(
        self,
        features: Tensor,
        coordinates: Tensor,
        stride: int = 1,
        cache: CoordinateCache | None = None,
        batch_size: int | None = None,
    ) -> None:
        if coordinates.dim() != 2 or coordinates.shape[1] < 2:
            raise ValueError(f"coordinates must be [N, 1 + D] with D >= 1, got shape {tuple(coordinates.shape)}")
        if coordinates.dtype != torch.int64:
            raise ValueError(f"coordinates must be int64, got {coordinates.dtype}")
        if features.dim() != 2 or features.shape[0] != coordinates.shape[0]:
            raise ValueError(
                f"features must be [N, C] with N = {coordinates.shape[0]}, got shape {tuple(features.shape)}"
            )
        if features.device != coordinates.device:
            raise ValueError(f"features on {features.device} but coordinates on {coordinates.device}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        if cache is None:
            n = coordinates.shape[0]
            if n and bool((coordinates[:, 0] < 0).any()):
                raise ValueError("coordinates: batch indices (column 0) must be >= 0")
            if n and unique_coordinates(coordinates)[0].shape[0] != n:
                raise ValueError("coordinates: rows must be unique (voxelize the points first)")
            inferred = int(coordinates[:, 0].max()) + 1 if n else 0
            if batch_size is not None and batch_size < inferred:
                raise ValueError(f"batch_size {batch_size} is smaller than the largest batch index + 1 ({inferred})")
            cache = CoordinateCache(coordinates, stride, inferred if batch_size is None else batch_size)
        elif cache.coordinates.get(stride) is not coordinates:
            raise ValueError("cache: its coordinate set at this stride is not these coordinates")
        self.features = features
        self.coordinates = coordinates
        self.stride = stride
        self.cache = cache

    @property
    def dimension(self) -> int:
        """Spatial dimension D."""
        return self.coordinates.shape[1] - 1

    @property
    def batch_index(self) -> Tensor:
        """int64 [N] batch item of every row."""
        return self.coordinates[:, 0]

    @property
    def batch_size(self) -> int:
        """Number of batch items B."""
        return self.cache.batch_size

    @property
    def device(self) -> torch.device:
        return self.features.device

    def __len__(self) -> int:
        return self.coordinates.shape[0]

    def replace(self, features: Tensor) -> SparseTensor:
        """A tensor with new features [N, C'] on the same coordinates, stride and cache."""
        return SparseTensor(features, self.coordinates, self.stride, self.cache)

    def __repr__(self) -> str:
        return (f"SparseTensor(N={len(self)}, C={self.features.shape[1]}, D={self.dimension}, "
                f"stride={self.stride}, batch_size={self.batch_size})")

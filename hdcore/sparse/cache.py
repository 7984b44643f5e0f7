"""CoordinateCache: coordinate sets, pooling maps and kernel maps shared by tensors derived from one input.

Every tensor produced from one input (by convolution, pooling, normalization ...) points at the same cache, so a
decoder reuses the encoder's coordinate sets and kernel maps, and nothing is global: two inputs never share a
cache, and a cache never changes a result, it only avoids recomputing one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from torch import Tensor

from .kernels import KernelRegion
from .keys import unique_coordinates
from .kmap import KernelMap, build_kernel_map

__all__ = ["CoordinateCache", "strided_coordinates"]

K = TypeVar("K")
V = TypeVar("V")


def strided_coordinates(coordinates: Tensor, stride: int) -> Tensor:
    """Floor the spatial columns of int64 [N, 1 + D] coordinates to multiples of ``stride`` (batch column kept)."""
    out = coordinates.clone()
    out[:, 1:] = (coordinates[:, 1:] // stride) * stride
    return out


class CoordinateCache:
    """Per-input store of coordinate sets by tensor stride and of the maps between them.

    A trusted constructor: nothing here checks ``coordinates`` (uniqueness costs a sort). Build it directly only
    from rows already known to be unique, as :func:`hdcore.sparse.batch.collate` does with the per-item unique
    rows that :func:`hdcore.sparse.quantize.voxelize` returns; ``SparseTensor(features, coordinates)`` without a
    cache checks them and builds one.

    Args:
        coordinates: int64 [N, 1 + D] unique coordinates of the input at tensor stride ``stride``.
        stride: tensor stride of ``coordinates``.
        batch_size: number of batch items B (items may be empty, so it is not always ``max(batch) + 1``).
        item_rows: rows per batch item [B] when the rows of ``coordinates`` are grouped by item in batch order
            (item b is rows ``sum(item_rows[:b])`` up to ``sum(item_rows[:b + 1])``), as after ``collate``;
            None when unknown.
    """

    def __init__(self, coordinates: Tensor, stride: int, batch_size: int,
                 item_rows: tuple[int, ...] | None = None) -> None:
        if item_rows is not None and (len(item_rows) != batch_size or sum(item_rows) != coordinates.shape[0]):
            raise ValueError(f"item_rows must be B = {batch_size} counts summing to N = {coordinates.shape[0]}, "
                             f"got {len(item_rows)} summing to {sum(item_rows)}")
        self.base_stride = stride
        self.batch_size = batch_size
        self.item_rows = item_rows
        self.coordinates: dict[int, Tensor] = {stride: coordinates}
        # (fine stride, coarse stride) -> int64 [N_fine] coarse row of every fine row.
        self.pool_maps: dict[tuple[int, int], Tensor] = {}
        self.kernel_maps: dict[tuple[Any, ...], KernelMap] = {}

    def _memo(self, store: dict[K, V], key: K, make: Callable[[], V]) -> V:
        value = store.get(key)
        if value is None:
            value = store[key] = make()
        return value

    def coarsen(self, fine_stride: int, coarse_stride: int) -> tuple[Tensor, Tensor]:
        """Coordinates at ``coarse_stride`` derived from those at ``fine_stride``, and the fine -> coarse map.

        Returns:
            coarse coordinates int64 [M, 1 + D] (sorted, unique) and int64 [N_fine] coarse row per fine row.
        """
        if coarse_stride % fine_stride:
            raise ValueError(f"coarse stride {coarse_stride} is not a multiple of fine stride {fine_stride}")
        fine = self.coordinates[fine_stride]
        key = (fine_stride, coarse_stride)
        if key not in self.pool_maps:
            unique, inverse, _ = unique_coordinates(strided_coordinates(fine, coarse_stride))
            cached = self.coordinates.get(coarse_stride)
            if cached is not None and cached.shape == unique.shape:
                # Same set reached along another path: keep one tensor so that identity checks hold.
                unique = cached
            self.coordinates.setdefault(coarse_stride, unique)
            self.pool_maps[key] = inverse
        return self.coordinates[coarse_stride], self.pool_maps[key]

    def kernel_map(self, in_stride: int, out_stride: int, region: KernelRegion) -> KernelMap:
        """Kernel map from the set at ``in_stride`` to the set at ``out_stride`` (built once, then cached)."""
        def make() -> KernelMap:
            if out_stride != in_stride:
                self.coarsen(in_stride, out_stride)
            return build_kernel_map(
                self.coordinates[in_stride], self.coordinates[out_stride], region, in_stride,
                same_coordinates=in_stride == out_stride,
            )

        return self._memo(self.kernel_maps, (in_stride, out_stride, region), make)

"""Kernel regions: the offsets of a generalized sparse convolution (seed paper, Sec. 3).

A hypercubic kernel of size K in D dimensions has K^D offsets; a cross-shaped ("hyper-cross") kernel has the centre
plus K - 1 offsets along each axis, (K - 1) * D + 1 in all, which is what makes 16-32 D convolutions affordable.
Odd K is centred (offsets -(K-1)/2 .. (K-1)/2); even K spans [0, K), as in MinkowskiEngine, so that a K = stride
kernel tiles the input exactly.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import torch
from torch import Tensor

__all__ = ["KernelRegion", "axis_offsets"]

_MAX_OFFSETS = 1 << 16


def axis_offsets(size: int) -> list[int]:
    """Per-axis offsets of a size-K kernel: centred for odd K, [0, K) for even K."""
    return list(range(-(size // 2), size // 2 + 1)) if size % 2 else list(range(size))


@dataclass(frozen=True)
class KernelRegion:
    """The offsets of one kernel, in units of (input tensor stride x dilation).

    Attributes:
        shape: "cube" or "cross".
        dimension: D, the number of spatial axes.
        size: K, the kernel size per axis.
        dilation: spacing between kernel taps, in input tensor strides.
    """

    shape: Literal["cube", "cross"]
    dimension: int
    size: int
    dilation: int = 1
    _offsets: tuple[tuple[int, ...], ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.shape not in ("cube", "cross"):
            raise ValueError(f"shape must be 'cube' or 'cross', got {self.shape!r}")
        if self.dimension < 1:
            raise ValueError(f"dimension must be >= 1, got {self.dimension}")
        if self.size < 1:
            raise ValueError(f"size must be >= 1, got {self.size}")
        if self.dilation < 1:
            raise ValueError(f"dilation must be >= 1, got {self.dilation}")
        if self.shape == "cube" and self.size**self.dimension > _MAX_OFFSETS:
            raise ValueError(
                f"a cube kernel of size {self.size} in {self.dimension} D has {self.size**self.dimension} offsets "
                f"(limit {_MAX_OFFSETS}); use shape='cross' for high dimensions"
            )
        axis = axis_offsets(self.size)
        if self.shape == "cube":
            rows = list(itertools.product(axis, repeat=self.dimension))
        else:
            rows = [tuple([0] * self.dimension)]
            for j in range(self.dimension):
                for a in axis:
                    if a != 0:
                        row = [0] * self.dimension
                        row[j] = a
                        rows.append(tuple(row))
        object.__setattr__(self, "_offsets", tuple(rows))

    @classmethod
    def cube(cls, dimension: int, size: int, dilation: int = 1) -> KernelRegion:
        """Hypercubic region with size^dimension offsets."""
        return cls("cube", dimension, size, dilation)

    @classmethod
    def cross(cls, dimension: int, size: int, dilation: int = 1) -> KernelRegion:
        """Cross-shaped region with (size - 1) * dimension + 1 offsets."""
        return cls("cross", dimension, size, dilation)

    @property
    def volume(self) -> int:
        """Number of offsets K (the first dimension of a convolution weight)."""
        return len(self._offsets)

    @property
    def symmetric(self) -> bool:
        """True when the offset set equals its negation (odd kernel sizes)."""
        return self.size % 2 == 1

    def offsets(self, device: torch.device | str = "cpu") -> Tensor:
        """int64 [K, D] offsets in units of (input stride x dilation), in weight-row order.

        Built once per region and shared by every call (every kernel map asks for it): treat it as read-only.
        """
        return self._offset_tensor.to(device)

    @cached_property
    def _offset_tensor(self) -> Tensor:
        return torch.tensor(self._offsets, dtype=torch.int64).reshape(self.volume, self.dimension)

    def mirror_index(self) -> list[int]:
        """For a symmetric region, index of -o for every offset o (used to halve submanifold map builds)."""
        return list(self._mirror)

    def zero_index(self) -> int:
        """Index of the zero offset (the submanifold centre), -1 for a region without one (even sizes)."""
        return self._zero

    @cached_property
    def _zero(self) -> int:
        zero = tuple([0] * self.dimension)
        return self._offsets.index(zero) if zero in self._offsets else -1

    @cached_property
    def _mirror(self) -> tuple[int, ...]:
        position = {row: k for k, row in enumerate(self._offsets)}
        return tuple(position[tuple(-a for a in row)] for row in self._offsets)

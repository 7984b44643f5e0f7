"""UNetConfig: everything that defines a U-Net's architecture, serializable into checkpoint metadata."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

__all__ = ["UNetConfig"]


@dataclass(frozen=True)
class UNetConfig:
    """Architecture of the residual sparse U-Net (seed paper, Fig. 2).

    Attributes:
        dimension: D of the input coordinates.
        in_channels: C of the input features.
        channels: feature channels per resolution level, finest first; level l runs at tensor stride 2^l.
        blocks: residual blocks per level in the encoder (the decoder uses one per level).
        kernel_size: K per axis.
        region: "cube" (K^D offsets, low D) or "cross" ((K - 1) D + 1 offsets, high D).
        down: "pool" (O(N) strided sum pooling, the paper's choice, then a 1x1 channel change) or "conv"
            (strided convolution with kernel 2).
        up: "unpool" (copy back, then 1x1) or "transpose" (transposed convolution with kernel 2).
        norm: "batch" or "instance" normalization inside the blocks.
        norm_eps: added to the variance of every norm. Instance norm in 24-32 D needs a large one (0.1): there
            almost every voxel is isolated at the finest levels, its features are the same for all of them, the
            variance nearly vanishes and a gradient scaled by 1/sqrt(eps) per layer overflows float32 in one
            backward pass.
        context_blocks: context-normalization ("spatial correlation") blocks after each level's residual blocks:
            shared per-point MLPs whose instance norm over all points of an item carries global context (the
            paper's "Ours + SC" variant for image correspondences; 0 for the plain U-Net).
        level_regions: None (every level uses ``region``) or one region per level, finest first. Sparse
            correspondences gain neighbours as the grid coarsens (a 4-D match set has ~1 cube neighbour per point
            at stride 1 and ~11 at stride 8), so cube kernels at the fine levels and cross kernels at the coarse
            ones keep the fine levels' full neighbourhoods where they are cheap.
    """

    dimension: int
    in_channels: int = 1
    channels: tuple[int, ...] = (32, 64, 96, 128)
    blocks: int = 1
    kernel_size: int = 3
    region: Literal["cube", "cross"] = "cube"
    down: Literal["pool", "conv"] = "pool"
    up: Literal["unpool", "transpose"] = "unpool"
    norm: Literal["batch", "instance"] = "batch"
    context_blocks: int = 0
    norm_eps: float = 1e-5
    level_regions: tuple[Literal["cube", "cross"], ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if self.level_regions is not None:
            object.__setattr__(self, "level_regions", tuple(self.level_regions))
            if len(self.level_regions) != len(self.channels):
                raise ValueError(f"level_regions must name one region per level ({len(self.channels)}), "
                                 f"got {len(self.level_regions)}")
            for r in self.level_regions:
                if r not in ("cube", "cross"):
                    raise ValueError(f"level_regions must hold 'cube' or 'cross', got {r!r}")
        if self.dimension < 1:
            raise ValueError(f"dimension must be >= 1, got {self.dimension}")
        if not self.norm_eps > 0:
            raise ValueError(f"norm_eps must be > 0, got {self.norm_eps}")
        if self.context_blocks < 0:
            raise ValueError(f"context_blocks must be >= 0, got {self.context_blocks}")
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"channels must be a non-empty list of positive ints, got {self.channels}")
        for name, allowed in (("region", ("cube", "cross")), ("down", ("pool", "conv")),
                              ("up", ("unpool", "transpose")), ("norm", ("batch", "instance"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")

    def region_at(self, level: int) -> Literal["cube", "cross"]:
        """The kernel region of resolution level ``level`` (0 = finest)."""
        return self.region if self.level_regions is None else self.level_regions[level]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with ``type: "unet"``, as stored in checkpoint metadata (``level_regions`` only when
        set, so the metadata of single-region nets is unchanged)."""
        data = {"type": "unet", **asdict(self), "channels": list(self.channels)}
        if self.level_regions is None:
            del data["level_regions"]
        else:
            data["level_regions"] = list(self.level_regions)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> UNetConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known - {"type"}
        if unknown:
            raise ValueError(f"unknown UNetConfig fields: {sorted(unknown)}")
        return cls(**{k: v for k, v in data.items() if k in known})

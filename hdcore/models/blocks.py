"""Building blocks of the sparse U-Net: conv-norm-ReLU and the residual block."""

from __future__ import annotations

from torch import nn

from .. import nn as snn
from ..nn.functional import instance_norm
from ..sparse.tensor import SparseTensor
from .config import UNetConfig

__all__ = ["ConvNormReLU", "ResidualBlock", "ContextNormBlock", "norm_layer"]


def norm_layer(config: UNetConfig, channels: int) -> nn.Module:
    """The normalization the config asks for, on ``channels`` features."""
    if config.norm == "batch":
        return snn.BatchNorm(channels, eps=config.norm_eps)
    return snn.InstanceNorm(channels, eps=config.norm_eps)


class ConvNormReLU(nn.Module):
    """Submanifold convolution (K of the config, region of its level) -> norm -> ReLU."""

    def __init__(self, config: UNetConfig, in_channels: int, out_channels: int, kernel_size: int | None = None,
                 level: int = 0):
        super().__init__()
        size = config.kernel_size if kernel_size is None else kernel_size
        self.conv = snn.Conv(in_channels, out_channels, size, dimension=config.dimension,
                             region=config.region_at(level), bias=False)
        self.norm = norm_layer(config, out_channels)
        self.act = snn.ReLU()

    def forward(self, x: SparseTensor) -> SparseTensor:
        return self.act(self.norm(self.conv(x)))


class ResidualBlock(nn.Module):
    """x -> conv-norm-ReLU -> conv-norm, + x, ReLU (He et al.), at one resolution (``level``)."""

    def __init__(self, config: UNetConfig, channels: int, level: int = 0) -> None:
        super().__init__()
        self.first = ConvNormReLU(config, channels, channels, level=level)
        self.conv = snn.Conv(channels, channels, config.kernel_size, dimension=config.dimension,
                             region=config.region_at(level), bias=False)
        self.norm = norm_layer(config, channels)

    def forward(self, x: SparseTensor) -> SparseTensor:
        y = self.norm(self.conv(self.first(x)))
        return x.replace((y.features + x.features).relu())


class ContextNormBlock(nn.Module):
    """Yi et al.'s context normalization as a residual block: (linear -> instance norm over the item's points ->
    batch norm -> ReLU) x 2, + x. The per-item instance norm is the only global operation: it lets every point
    see the statistics of all points of its own item, never of another item."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.linear1, self.linear2 = nn.Linear(channels, channels), nn.Linear(channels, channels)
        self.bn1, self.bn2 = nn.BatchNorm1d(channels), nn.BatchNorm1d(channels)

    def forward(self, x: SparseTensor) -> SparseTensor:
        index, size = x.batch_index, x.batch_size
        y = self.bn1(instance_norm(self.linear1(x.features), index, size)).relu()
        y = self.bn2(instance_norm(self.linear2(y), index, size))
        return x.replace((y + x.features).relu())

"""The residual sparse U-Net of the seed paper (Fig. 2): one inlier logit per point."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .. import nn as snn
from ..sparse.tensor import SparseTensor
from .blocks import ContextNormBlock, ConvNormReLU, ResidualBlock, norm_layer
from .config import UNetConfig

__all__ = ["UNet"]


class _Down(nn.Module):
    """Halve the resolution: sum pooling + 1x1 channel change, or a strided kernel-2 convolution."""

    def __init__(self, config: UNetConfig, c_in: int, c_out: int, level: int) -> None:
        super().__init__()
        self.resample: nn.Module
        if config.down == "pool":
            self.resample = snn.Pool(2, "sum")
            self.conv = snn.Conv(c_in, c_out, 1, dimension=config.dimension, bias=False)
        else:
            self.resample = nn.Identity()
            self.conv = snn.Conv(c_in, c_out, 2, dimension=config.dimension, stride=2,
                                 region=config.region_at(level), bias=False)
        self.norm = norm_layer(config, c_out)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return _relu(self.norm(self.conv(self.resample(x))))


class _Up(nn.Module):
    """Double the resolution back onto the encoder's coordinates: unpool + 1x1, or a transposed convolution."""

    def __init__(self, config: UNetConfig, c_in: int, c_out: int, level: int) -> None:
        super().__init__()
        self.resample: nn.Module | None
        self.conv: nn.Module | None
        self.transpose: nn.Module | None
        if config.up == "unpool":
            self.resample = snn.Unpool(2)
            self.conv = snn.Conv(c_in, c_out, 1, dimension=config.dimension, bias=False)
            self.transpose = None
        else:
            self.resample = self.conv = None
            self.transpose = snn.ConvTranspose(c_in, c_out, 2, dimension=config.dimension, stride=2,
                                               region=config.region_at(level), bias=False)
        self.norm = norm_layer(config, c_out)

    def forward(self, x: SparseTensor) -> SparseTensor:
        if self.transpose is not None:
            y = self.transpose(x)
        else:
            assert self.conv is not None and self.resample is not None  # set together in __init__
            y = self.conv(self.resample(x))
        return _relu(self.norm(y))


def _relu(x: SparseTensor) -> SparseTensor:
    return x.replace(x.features.relu())


class UNet(nn.Module):
    """Residual U-Net: encoder levels at strides 1, 2, 4, ..., decoder with skip concatenation, linear head.

    Input: SparseTensor with features [N, in_channels] at stride 1. Output: logits float [N] (one per voxel),
    in the input's row order. Batch items never interact: every op respects the batch index.
    """

    def __init__(self, config: UNetConfig) -> None:
        super().__init__()
        self.config = config
        ch = config.channels
        self.stem = ConvNormReLU(config, config.in_channels, ch[0])
        self.encoder = nn.ModuleList(
            nn.Sequential(*[ResidualBlock(config, ch[level], level) for _ in range(config.blocks)],
                          *[ContextNormBlock(ch[level]) for _ in range(config.context_blocks)])
            for level in range(len(ch))
        )
        # A strided (transposed) convolution between levels l and l + 1 takes level l's region.
        self.down = nn.ModuleList(_Down(config, ch[level], ch[level + 1], level) for level in range(len(ch) - 1))
        self.up = nn.ModuleList(_Up(config, ch[level + 1], ch[level], level) for level in range(len(ch) - 1))
        self.fuse = nn.ModuleList(ConvNormReLU(config, 2 * ch[level], ch[level], level=level)
                                  for level in range(len(ch) - 1))
        self.decoder = nn.ModuleList(ResidualBlock(config, ch[level], level) for level in range(len(ch) - 1))
        self.head = nn.Linear(ch[0], 1)

    def forward(self, x: SparseTensor) -> Tensor:
        if x.dimension != self.config.dimension:
            raise ValueError(f"input is {x.dimension}-D but the network is {self.config.dimension}-D")
        if x.features.shape[1] != self.config.in_channels:
            raise ValueError(f"input has {x.features.shape[1]} channels, the network takes {self.config.in_channels}")
        y = self.stem(x)
        skips = []
        for level, blocks in enumerate(self.encoder):
            if level:
                y = self.down[level - 1](y)
            y = blocks(y)
            skips.append(y)
        for level in range(len(self.up) - 1, -1, -1):
            y = self.up[level](y)
            y = y.replace(torch.cat([y.features, skips[level].features], 1))
            y = self.decoder[level](self.fuse[level](y))
        return self.head(y.features).squeeze(1)

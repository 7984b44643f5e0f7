"""The seed paper's baselines (Sec. 5.1, Tables 1-2) as dense per-point networks on a batched SparseTensor.

- :class:`PointNet` (Qi et al., CVPR 2017, segmentation network): shared MLP -> local features; more
  shared MLP -> per-item global max pool; global feature concatenated to every point's local feature ->
  shared MLP -> one logit.
- :class:`DeepSets` (Zaheer et al., NeurIPS 2017) with batch norm or instance norm: permutation-equivariant
  layers ``x -> W x + U pool(x) + b`` (pool per item), each followed by the norm and ReLU.
- :class:`ContextNormNet` (Yi et al., "Learning to find good correspondences", CVPR 2018): a ResNet of
  shared MLPs whose blocks are ``[linear -> context norm -> batch norm -> ReLU] x 2 + skip``, context norm
  being the per-item, per-channel normalization over the item's points; 12 blocks of 128 channels
  originally.

Interface shared with the U-Net: ``forward(x: SparseTensor) -> logits float [N]`` with ``x.features``
[N, C], ``x.coordinates`` int64 [N, 1 + D] (column 0: batch index). The baselines see no neighbourhoods,
so each point's input is its features concatenated with its coordinates times ``coordinate_scale``
(1/32 maps the subspace task's grid, ``points * 32``, back to about [-1, 1]).

Batch items never interact: every pool and instance/context norm is a segment op over ``x.batch_index``
(``scatter_reduce`` / ``index_add_``). Batch norm mixes items only through its batch statistics in
training mode; in eval mode it uses its running statistics and items are independent.

Build from a checkpoint's architecture dict with :func:`build_baseline` (``{"type": "pointnet", ...}``);
:data:`BASELINES` maps each type to ``(config class, model class)``; configs have ``to_dict``/``from_dict``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from types import MappingProxyType
from typing import Any, ClassVar, Protocol

import torch
from torch import Tensor, nn

from hdcore.nn.functional import instance_norm
from hdcore.sparse.tensor import SparseTensor

__all__ = [
    "BASELINES",
    "ContextNormNet",
    "DeepSets",
    "DeepSetsConfig",
    "DeepSetsINConfig",
    "PointNet",
    "PointNetConfig",
    "YiConfig",
    "build_baseline",
    "expand_segments",
    "segment_instance_norm",
    "segment_max",
    "segment_mean",
]

DEFAULT_COORDINATE_SCALE = 1.0 / 32.0  # grid units -> domain units for the subspace task
NORM_EPS = 1e-3  # variance floor of instance / context norm (Yi et al.'s value)


# --------------------------------------------------------------------------------------------------------
# Segment ops (per batch item), no Python loop over items.


def _check_segments(values: Tensor, index: Tensor, size: int) -> None:
    if values.dim() != 2:
        raise ValueError(f"values must be [N, C], got shape {tuple(values.shape)}")
    if index.shape != (values.shape[0],) or index.dtype != torch.int64:
        raise ValueError(
            f"index must be int64 [N] = [{values.shape[0]}], got {index.dtype} {tuple(index.shape)}"
        )
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")


def segment_max(values: Tensor, index: Tensor, size: int) -> Tensor:
    """Per-segment channel-wise maximum.

    Args:
        values: float [N, C].
        index: int64 [N], segment (batch item) of every row, in [0, size).
        size: number of segments B.

    Returns:
        float [B, C]; an empty segment gets 0. Differentiable (the gradient goes to the maxima).
    """
    _check_segments(values, index, size)
    if size == 1 and len(values):  # fast path (single-sample inference): a plain reduction, no scatter
        return values.amax(0, keepdim=True)
    out = values.new_zeros(size, values.shape[1])
    return out.scatter_reduce(0, index[:, None].expand_as(values), values, reduce="amax", include_self=False)


def segment_mean(values: Tensor, index: Tensor, size: int) -> Tensor:
    """Per-segment channel-wise mean.

    Args:
        values: float [N, C].
        index: int64 [N] in [0, size).
        size: number of segments B.

    Returns:
        float [B, C]; an empty segment gets 0.
    """
    _check_segments(values, index, size)
    if size == 1 and len(values):  # fast path (single-sample inference): a plain reduction, no scatter
        return values.mean(0, keepdim=True)
    sums = values.new_zeros(size, values.shape[1]).index_add(0, index, values)
    counts = torch.bincount(index, minlength=size).clamp_min(1).to(values.dtype)
    return sums / counts[:, None]


def segment_instance_norm(values: Tensor, index: Tensor, size: int, eps: float = NORM_EPS) -> Tensor:
    """Normalize every channel over the rows of each segment: ``(x - mean_b) / sqrt(var_b + eps)``.

    This is instance norm over a set (and Yi et al.'s context norm), with the biased variance of the
    segment's rows, as ``torch.nn.functional.instance_norm``.

    Args:
        values: float [N, C].
        index: int64 [N] in [0, size).
        size: number of segments B.
        eps: variance floor > 0.

    Returns:
        float [N, C], in the row order of values.
    """
    _check_segments(values, index, size)
    return instance_norm(values, index, size, eps)


def expand_segments(per_segment: Tensor, index: Tensor, size: int) -> Tensor:
    """Per-segment values [B, C] broadcast to the rows: ``per_segment[index]`` [N, C].

    With a single segment the [1, C] tensor is returned as is, for broadcasting: gathering an [N, C]
    copy costs as much memory traffic as the linear layers around it (measured 4x the linear at
    N = 100k, C = 128 on one CPU thread).
    """
    return per_segment if size == 1 else per_segment.index_select(0, index)


# --------------------------------------------------------------------------------------------------------
# Configs.


def _config_from_dict(cls: type, spec: Mapping[str, Any], types: tuple[str, ...]) -> dict[str, Any]:
    """Validated keyword arguments of ``cls`` from a dict: drops a matching ``type``, lists -> tuples."""
    if not isinstance(spec, Mapping):
        raise ValueError(f"spec must be a mapping, got {type(spec).__name__}")  # noqa: TRY004 (a 400)
    spec = dict(spec)
    kind = spec.pop("type", None)
    if kind is not None and kind not in types:
        raise ValueError(f"type must be one of {list(types)} for {cls.__name__}, got {kind!r}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(spec) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {unknown}")
    return {key: tuple(value) if isinstance(value, list) else value for key, value in spec.items()}


def _check_common(in_channels: int, dimension: int, coordinate_scale: float) -> None:
    if not isinstance(in_channels, int) or in_channels < 0:
        raise ValueError(f"in_channels must be an integer >= 0, got {in_channels!r}")
    if not isinstance(dimension, int) or dimension < 1:
        raise ValueError(f"dimension must be an integer >= 1, got {dimension!r}")
    if not isinstance(coordinate_scale, int | float) or not coordinate_scale > 0:
        raise ValueError(f"coordinate_scale must be a number > 0, got {coordinate_scale!r}")


def _check_widths(name: str, widths: tuple[int, ...], allow_empty: bool = False) -> None:
    if not isinstance(widths, tuple) or (not widths and not allow_empty):
        raise ValueError(
            f"{name} must be a {'' if allow_empty else 'non-empty '}tuple of widths, got {widths!r}"
        )
    if any(not isinstance(w, int) or w < 1 for w in widths):
        raise ValueError(f"{name} must hold positive integers, got {widths!r}")


@dataclass(frozen=True)
class PointNetConfig:
    """PointNet segmentation network (Qi et al., Fig. 2), one logit per point.

    Attributes:
        in_channels: C, the per-point input features (1 for the subspace task's ones).
        dimension: D, the coordinate dimension.
        local_channels: shared-MLP widths up to the local feature (original: 64, 64).
        global_channels: further shared-MLP widths before the per-item max pool (original: 64, 128, 1024).
        head_channels: shared-MLP widths on [local, global] before the logit (original: 512, 256, 128).
        coordinate_scale: multiplies the integer coordinates before they enter the network.
    """

    type: ClassVar[str] = "pointnet"
    in_channels: int = 1
    dimension: int = 4
    local_channels: tuple[int, ...] = (64, 64)
    global_channels: tuple[int, ...] = (64, 128, 1024)
    head_channels: tuple[int, ...] = (512, 256, 128)
    coordinate_scale: float = DEFAULT_COORDINATE_SCALE

    def __post_init__(self) -> None:
        _check_common(self.in_channels, self.dimension, self.coordinate_scale)
        _check_widths("local_channels", self.local_channels)
        _check_widths("global_channels", self.global_channels)
        _check_widths("head_channels", self.head_channels, allow_empty=True)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with ``type`` (the :data:`BASELINES` key) and every field."""
        return {"type": self.type, **asdict(self)}

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> PointNetConfig:
        """Inverse of :meth:`to_dict` (``type`` optional; JSON lists accepted for tuples)."""
        return cls(**_config_from_dict(cls, spec, (cls.type,)))


@dataclass(frozen=True)
class DeepSetsConfig:
    """DeepSets per-point network (Zaheer et al.) with batch or instance norm.

    Attributes:
        in_channels: C, the per-point input features.
        dimension: D, the coordinate dimension.
        channels: widths of the permutation-equivariant layers (Zaheer's point-cloud net: 256 x 3).
        norm: ``"batch"`` (paper's "DeepSets + BN") or ``"instance"`` ("DeepSets + IN", affine, per item).
        pool: ``"max"`` (Zaheer's point-cloud choice) or ``"mean"``, the per-item pool of each layer.
        coordinate_scale: multiplies the integer coordinates before they enter the network.
    """

    in_channels: int = 1
    dimension: int = 4
    channels: tuple[int, ...] = (256, 256, 256)
    norm: str = "batch"
    pool: str = "max"
    coordinate_scale: float = DEFAULT_COORDINATE_SCALE

    _TYPES: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"batch": "deepsets_bn", "instance": "deepsets_in"}
    )

    def __post_init__(self) -> None:
        _check_common(self.in_channels, self.dimension, self.coordinate_scale)
        _check_widths("channels", self.channels)
        if self.norm not in self._TYPES:
            raise ValueError(f"norm must be 'batch' or 'instance', got {self.norm!r}")
        if self.pool not in ("max", "mean"):
            raise ValueError(f"pool must be 'max' or 'mean', got {self.pool!r}")

    @property
    def type(self) -> str:
        """``"deepsets_bn"`` or ``"deepsets_in"``, the :data:`BASELINES` key."""
        return self._TYPES[self.norm]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with ``type`` and every field."""
        return {"type": self.type, **asdict(self)}

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> DeepSetsConfig:
        """Inverse of :meth:`to_dict`; ``type`` ``deepsets_bn``/``deepsets_in`` implies ``norm``."""
        kwargs = _config_from_dict(cls, spec, tuple(cls._TYPES.values()))
        kind = spec.get("type")
        if kind is not None:
            implied = {value: key for key, value in cls._TYPES.items()}[kind]
            if kwargs.setdefault("norm", implied) != implied:
                raise ValueError(f"norm {kwargs['norm']!r} contradicts type {kind!r}")
        return cls(**kwargs)


@dataclass(frozen=True)
class DeepSetsINConfig(DeepSetsConfig):
    """:class:`DeepSetsConfig` with instance norm by default: the ``"deepsets_in"`` entry of :data:`BASELINES`.

    A separate default makes a spec that omits ``norm`` (``build_model`` strips ``type`` before
    ``from_dict``) still build "DeepSets + IN".
    """

    norm: str = "instance"


@dataclass(frozen=True)
class YiConfig:
    """Context-normalization network of Yi et al. (CVPR 2018), one logit per point.

    Attributes:
        in_channels: C, the per-point input features.
        dimension: D, the coordinate dimension.
        channels: width of every block (original: 128).
        depth: number of residual blocks (original: 12).
        coordinate_scale: multiplies the integer coordinates before they enter the network.
    """

    type: ClassVar[str] = "yi"
    in_channels: int = 1
    dimension: int = 4
    channels: int = 128
    depth: int = 12
    coordinate_scale: float = DEFAULT_COORDINATE_SCALE

    def __post_init__(self) -> None:
        _check_common(self.in_channels, self.dimension, self.coordinate_scale)
        if not isinstance(self.channels, int) or self.channels < 1:
            raise ValueError(f"channels must be a positive integer, got {self.channels!r}")
        if not isinstance(self.depth, int) or self.depth < 0:
            raise ValueError(f"depth must be an integer >= 0, got {self.depth!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with ``type`` and every field."""
        return {"type": self.type, **asdict(self)}

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> YiConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(**_config_from_dict(cls, spec, (cls.type,)))


# --------------------------------------------------------------------------------------------------------
# Models.


def _point_input(x: SparseTensor, in_channels: int, dimension: int, scale: float) -> Tensor:
    """[features, coordinates * scale] float [N, C + D], after checking x against the config."""
    if x.features.dim() != 2 or x.features.shape[1] != in_channels:
        raise ValueError(f"x.features must be [N, {in_channels}], got shape {tuple(x.features.shape)}")
    if x.coordinates.shape[1] != 1 + dimension:
        raise ValueError(
            f"x.coordinates must be [N, 1 + {dimension}], got shape {tuple(x.coordinates.shape)}"
        )
    features = x.features.float()
    return torch.cat([features, x.coordinates[:, 1:].to(features.dtype) * scale], dim=1)


def _mlp(widths: tuple[int, ...], in_channels: int) -> tuple[nn.Sequential, int]:
    """Shared MLP: Linear -> BatchNorm1d -> ReLU per width (PointNet's 1x1 conv + BN + ReLU)."""
    layers: list[nn.Module] = []
    for width in widths:
        layers += [nn.Linear(in_channels, width), nn.BatchNorm1d(width), nn.ReLU()]
        in_channels = width
    return nn.Sequential(*layers), in_channels


class PointNet(nn.Module):
    """PointNet segmentation network (Qi et al.) as a per-point inlier classifier.

    ``local = MLP_l([f, s x])``; ``g_b = max_{i in item b} MLP_g(local_i)``;
    ``logit_i = Linear(MLP_h([local_i, g_{b(i)}]))``. The input transform nets (T-Nets) are omitted:
    they align 3D shapes and have no meaning for D-dimensional subspace data.

    Args:
        config: :class:`PointNetConfig`.
    """

    def __init__(self, config: PointNetConfig) -> None:
        super().__init__()
        self.config = config
        self.local_mlp, local_width = _mlp(config.local_channels, config.in_channels + config.dimension)
        self.global_mlp, global_width = _mlp(config.global_channels, local_width)
        self.head_mlp, head_width = _mlp(config.head_channels, local_width + global_width)
        self.classifier = nn.Linear(head_width, 1)

    def forward(self, x: SparseTensor) -> Tensor:
        """Logits float [N] (one per row of x) from a batched SparseTensor x."""
        cfg = self.config
        local = self.local_mlp(_point_input(x, cfg.in_channels, cfg.dimension, cfg.coordinate_scale))
        pooled = segment_max(self.global_mlp(local), x.batch_index, x.batch_size)
        pooled = expand_segments(pooled, x.batch_index, x.batch_size).expand(len(local), -1)
        return self.classifier(self.head_mlp(torch.cat([local, pooled], dim=1))).squeeze(1)


class _EquivariantLayer(nn.Module):
    """``y = norm(W x + U pool_b(x)) -> ReLU`` (Zaheer et al., Eq. 4), pool and norm per item b."""

    def __init__(self, in_channels: int, out_channels: int, norm: str, pool: str) -> None:
        super().__init__()
        self.point = nn.Linear(in_channels, out_channels)
        self.context = nn.Linear(in_channels, out_channels, bias=False)  # the bias lives in self.point
        self.pool = segment_max if pool == "max" else segment_mean
        self.norm_kind = norm
        # Instance norm over a set removes any per-item constant, so it gets its own affine parameters.
        self.norm = nn.BatchNorm1d(out_channels) if norm == "batch" else _InstanceNorm(out_channels)

    def forward(self, values: Tensor, index: Tensor, size: int) -> Tensor:
        pooled = self.pool(values, index, size)
        out = self.point(values) + expand_segments(self.context(pooled), index, size)
        out = self.norm(out) if self.norm_kind == "batch" else self.norm(out, index, size)
        return torch.relu(out)


class _InstanceNorm(nn.Module):
    """Affine per-item instance norm over a set: ``gamma * segment_instance_norm(x) + beta``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, values: Tensor, index: Tensor, size: int) -> Tensor:
        return segment_instance_norm(values, index, size) * self.weight + self.bias


class DeepSets(nn.Module):
    """DeepSets per-point classifier (Zaheer et al.) with batch norm or per-item instance norm.

    A stack of permutation-equivariant layers ``x -> ReLU(norm(W x + U pool(x)))`` followed by a linear
    layer to one logit per point. With instance norm the per-item constant ``U pool(x)`` cancels in the
    normalization (its gradient is 0); the item's context then enters through the per-item mean and
    variance alone, as in Yi et al.'s context norm.

    Args:
        config: :class:`DeepSetsConfig`.
    """

    def __init__(self, config: DeepSetsConfig) -> None:
        super().__init__()
        self.config = config
        widths = (config.in_channels + config.dimension, *config.channels)
        self.layers = nn.ModuleList(
            _EquivariantLayer(a, b, config.norm, config.pool) for a, b in itertools.pairwise(widths)
        )
        self.classifier = nn.Linear(widths[-1], 1)

    def forward(self, x: SparseTensor) -> Tensor:
        """Logits float [N] from a batched SparseTensor x."""
        cfg = self.config
        out = _point_input(x, cfg.in_channels, cfg.dimension, cfg.coordinate_scale)
        for layer in self.layers:
            out = layer(out, x.batch_index, x.batch_size)
        return self.classifier(out).squeeze(1)


class _ContextNormBlock(nn.Module):
    """Yi et al.'s residual block: ``x + [Linear -> CN -> BN -> ReLU]^2 (x)``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.linear1 = nn.Linear(channels, channels)
        self.norm1 = nn.BatchNorm1d(channels)
        self.linear2 = nn.Linear(channels, channels)
        self.norm2 = nn.BatchNorm1d(channels)

    def forward(self, values: Tensor, index: Tensor, size: int) -> Tensor:
        out = torch.relu(self.norm1(segment_instance_norm(self.linear1(values), index, size)))
        out = torch.relu(self.norm2(segment_instance_norm(self.linear2(out), index, size)))
        return values + out


class ContextNormNet(nn.Module):
    """Context-normalization network of Yi et al. ("Learning to find good correspondences", CVPR 2018).

    ``Linear(C + D -> W)``, ``depth`` residual blocks of shared MLPs with context normalization (per-item
    instance norm) then batch norm and ReLU, and ``Linear(W -> 1)``: one logit per point.

    Args:
        config: :class:`YiConfig`.
    """

    def __init__(self, config: YiConfig) -> None:
        super().__init__()
        self.config = config
        self.input = nn.Linear(config.in_channels + config.dimension, config.channels)
        self.blocks = nn.ModuleList(_ContextNormBlock(config.channels) for _ in range(config.depth))
        self.classifier = nn.Linear(config.channels, 1)

    def forward(self, x: SparseTensor) -> Tensor:
        """Logits float [N] from a batched SparseTensor x."""
        cfg = self.config
        out = self.input(_point_input(x, cfg.in_channels, cfg.dimension, cfg.coordinate_scale))
        for block in self.blocks:
            out = block(out, x.batch_index, x.batch_size)
        return self.classifier(out).squeeze(1)


class BaselineConfigClass(Protocol):
    """A baseline config class: ``from_dict(spec)`` builds the config from an architecture dict."""

    def from_dict(self, spec: Mapping[str, Any], /) -> Any: ...


# type -> (config class, model class): ``model_class(config_class.from_dict(spec))`` builds the baseline.
BASELINES: Mapping[str, tuple[BaselineConfigClass, type[nn.Module]]] = MappingProxyType(
    {
        "pointnet": (PointNetConfig, PointNet),
        "deepsets_bn": (DeepSetsConfig, DeepSets),
        "deepsets_in": (DeepSetsINConfig, DeepSets),
        "yi": (YiConfig, ContextNormNet),
    }
)


def build_baseline(spec: Mapping[str, Any]) -> nn.Module:
    """A baseline from its architecture dict, e.g. ``{"type": "deepsets_in", "dimension": 16}``.

    Args:
        spec: ``type`` (a :data:`BASELINES` key) plus any config fields (defaults otherwise).

    Returns:
        The freshly initialized model.

    Raises:
        ValueError: unknown type or fields, or invalid field values.
    """
    kind = spec.get("type") if isinstance(spec, Mapping) else None
    if not isinstance(kind, str) or kind not in BASELINES:
        raise ValueError(f"type must be one of {sorted(BASELINES)}, got {kind!r}")
    config_class, model_class = BASELINES[kind]
    return model_class(config_class.from_dict(spec))

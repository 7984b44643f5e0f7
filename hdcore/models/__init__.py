"""Networks that predict one inlier logit per point: the sparse U-Net and the paper's baselines."""

from __future__ import annotations

from typing import Any

from torch import nn

from .baselines import BASELINES
from .config import UNetConfig
from .unet import UNet

__all__ = ["UNet", "UNetConfig", "build_model", "model_config"]


def build_model(architecture: dict[str, Any]) -> nn.Module:
    """Construct a network from its checkpoint ``architecture`` dict (``{"type": "unet" | baseline name, ...}``)."""
    kind = architecture.get("type")
    if kind == "unet":
        return UNet(UNetConfig.from_dict(architecture))
    if not isinstance(kind, str) or kind not in BASELINES:
        raise ValueError(f"architecture type must be 'unet' or one of {sorted(BASELINES)}, got {kind!r}")
    config_cls, model_cls = BASELINES[kind]
    return model_cls(config_cls.from_dict({k: v for k, v in architecture.items() if k != "type"}))


def model_config(model: nn.Module) -> dict[str, Any]:
    """The ``architecture`` dict that rebuilds ``model`` with :func:`build_model`."""
    config = getattr(model, "config", None)
    if config is None or not hasattr(config, "to_dict"):
        raise ValueError(f"{type(model).__name__} has no serializable config")
    return config.to_dict()

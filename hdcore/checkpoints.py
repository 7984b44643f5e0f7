"""Checkpoints: ``<name>.safetensors`` weights + ``<name>.json`` metadata with the weights' sha256.

Loading never executes pickled code (safetensors only), verifies the sha256 and loads with ``strict=True``, so a
missing, truncated or tampered file fails loudly at startup instead of at the first request.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from .inference import DEFAULT_SHIFT_SPAN, Predictor
from .models import build_model, model_config
from .tasks import TASKS

__all__ = ["CheckpointError", "LoadedModel", "save_checkpoint", "load_checkpoint", "find_checkpoints",
           "sha256_file", "TASKS"]

_REQUIRED = ("name", "task", "dimension", "architecture", "sha256", "weights")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, inconsistent with its metadata, or fails its sha256 check."""


@dataclass
class LoadedModel:
    """A verified, loaded checkpoint: its name, metadata dict and a ready Predictor."""

    name: str
    meta: dict[str, Any]
    predictor: Predictor


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(model: nn.Module, meta: dict[str, Any], directory: str | Path, name: str) -> Path:
    """Write ``directory/name.safetensors`` and ``directory/name.json``; returns the JSON path.

    Args:
        model: a network built by :func:`hdcore.models.build_model` (its config is stored as ``architecture``).
        meta: at least ``task`` and ``dimension``; training spec, metrics and the reproduce command belong here.
    """
    if meta.get("task") not in TASKS:
        raise ValueError(f"meta['task'] must be one of {TASKS}, got {meta.get('task')!r}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / f"{name}.safetensors"
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(weights))
    architecture = model_config(model)
    full = {
        "name": name,
        "weights": weights.name,
        "num_parameters": sum(p.numel() for p in model.parameters()),
        "architecture": architecture,
        "kernel": {"region": architecture.get("region"), "size": architecture.get("kernel_size")},
        "channels": architecture.get("channels") or architecture.get("width"),
        **meta,
        "sha256": sha256_file(weights),
    }
    path = directory / f"{name}.json"
    path.write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
    return path


def load_checkpoint(json_path: str | Path, device: str | torch.device = "cpu") -> LoadedModel:
    """Load and verify one checkpoint.

    Raises:
        CheckpointError: metadata unreadable or incomplete, weights missing, sha256 mismatch, or weights that do
            not fit the architecture exactly.
    """
    json_path = Path(json_path)
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{json_path}: unreadable metadata ({error})") from error
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise CheckpointError(f"{json_path}: metadata lacks {missing}")
    if meta["task"] not in TASKS:
        raise CheckpointError(f"{json_path}: task must be one of {TASKS}, got {meta['task']!r}")
    folder = json_path.parent.resolve()
    weights = (folder / str(meta["weights"])).resolve()
    # The weights must be a file of the checkpoint's own folder: a metadata file must not point the loader at an
    # arbitrary path ("../../x", "/abs/x", a symlink out of the folder).
    if weights.parent != folder:
        raise CheckpointError(f"{json_path}: weights {meta['weights']!r} is not a file name in {folder}")
    if not weights.is_file():
        raise CheckpointError(f"{json_path}: weights file {weights} is missing")
    actual = sha256_file(weights)
    if actual != meta["sha256"]:
        raise CheckpointError(f"{weights}: sha256 {actual} does not match the metadata's {meta['sha256']}")
    try:
        model = build_model(meta["architecture"])
        model.load_state_dict(load_file(str(weights)), strict=True)
    except Exception as error:  # noqa: BLE001 - any failure here means the checkpoint is unusable
        raise CheckpointError(f"{weights}: cannot be loaded into {meta['architecture'].get('type')}: {error}") from error
    in_channels = int(meta["architecture"].get("in_channels", 1))
    inference = meta.get("inference", {})
    if not isinstance(inference, dict):
        raise CheckpointError(f"{json_path}: inference must be an object, got {inference!r}")
    try:
        predictor = Predictor(model, task=meta["task"], dimension=int(meta["dimension"]), in_channels=in_channels,
                              device=device, grid_shifts=inference.get("grid_shifts", 1),
                              shift_span=inference.get("shift_span", DEFAULT_SHIFT_SPAN),
                              input_features=meta.get("input_features"))
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{json_path}: bad inference settings {inference}: {error}") from error
    return LoadedModel(name=meta["name"], meta=meta, predictor=predictor)


def find_checkpoints(directory: str | Path) -> list[Path]:
    """Metadata files ``*.json`` of a checkpoint folder, sorted by name (empty list for a missing folder)."""
    directory = Path(directory)
    return sorted(directory.glob("*.json")) if directory.is_dir() else []

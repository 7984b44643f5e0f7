"""Checkpoints: ``<name>.safetensors`` weights + ``<name>.json`` metadata with the weights' sha256.

Loading never executes pickled code (safetensors only), verifies the sha256 and loads with ``strict=True``, so a
missing, truncated or tampered file fails loudly at startup instead of at the first request.
"""

from __future__ import annotations

import hashlib
import json
import shlex
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from .inference import DEFAULT_SHIFT_SPAN, Predictor
from .models import build_model, model_config
from .tasks import TASKS

__all__ = ["DERIVED_KEYS", "CheckpointError", "CheckpointMeta", "LoadedModel", "save_checkpoint", "load_checkpoint",
           "find_checkpoints", "reproduce_command", "sha256_file", "TASKS"]

_REQUIRED = ("name", "task", "dimension", "architecture", "sha256", "weights")
# Written by every save_checkpoint from the model itself (``channels`` is null for a network without widths), so
# they count as present even when null; the other optional fields are present only when not None.
_DERIVED = ("num_parameters", "kernel", "channels")
# Derived from the weights on every save: a re-save (calibration) drops them from the metadata it keeps.
DERIVED_KEYS = ("name", "weights", "num_parameters", "architecture", "kernel", "channels", "sha256")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, inconsistent with its metadata, or fails its sha256 check."""


def reproduce_command(argv: Sequence[str]) -> str:
    """The shell command that reproduces a run: ``hdconv`` + the quoted arguments (``sys.argv[1:]``)."""
    return "hdconv " + " ".join(shlex.quote(a) for a in argv)


def _check_task(task: object) -> str:
    if task not in TASKS:
        raise ValueError(f"meta['task'] must be one of {TASKS}, got {task!r}")
    return str(task)


@dataclass(frozen=True, eq=False)
class CheckpointMeta(Mapping[str, Any]):
    """A checkpoint's metadata (``<name>.json``), built only by :meth:`from_dict` (on load and on save).

    Typed fields hold the keys the library and the service read; other keys (``features``, ``matcher``, notes)
    ride in ``extra``. Reads work as on the JSON object: ``meta["task"]``, ``meta.get("calibration")``,
    ``"calibration" in meta``, iteration over the present keys; :meth:`to_dict` gives the JSON object back. The
    nested values (``architecture``, ``training``, ...) are the JSON's plain dicts and lists.

    Attributes:
        name: checkpoint name (the file stem).
        task: one of :data:`hdcore.tasks.TASKS`.
        dimension: D of the network's input grid (6 registration, 4 essential, D line / plane).
        architecture: ``hdcore.models.model_config`` of the network, enough to rebuild it.
        sha256: hex sha256 of the weights file.
        weights: the weights' file name, in the JSON's folder.
        num_parameters, kernel, channels: summaries of the architecture, written on save.
        method: ``ours`` or a baseline name.
        calibration: the logit calibration applied to the head (bias / temperature, served threshold).
        inference: Predictor settings (``grid_shifts``, ``shift_span``).
        domain: the input domain the network was trained on (line / plane).
        input_features: extra per-point features the network takes (line / plane), else None.
        estimator_thresholds: measured inlier threshold per estimator (essential).
        estimator_search_inliers: measured subset-search size E per PoseLib estimator (essential;
            ``hdcore.pipelines.essential.estimate_matches(search_inliers=...)``).
        estimator_refine_probability: measured probability of the final refinement's matches per PoseLib estimator
            (essential; ``hdcore.pipelines.essential.estimate_matches(refine_probability=...)``).
        training: data, steps, seeds and wall time of the run.
        metrics: validation metrics at the end of training.
        reproduce: the command that produced the checkpoint (:func:`reproduce_command`).
        extra: every other key of the JSON object.
    """

    name: str
    task: str
    dimension: int
    architecture: dict[str, Any]
    sha256: str
    weights: str
    num_parameters: int | None = None
    kernel: dict[str, Any] | None = None
    channels: list[int] | int | None = None
    method: str | None = None
    calibration: dict[str, Any] | None = None
    inference: dict[str, Any] | None = None
    domain: dict[str, Any] | None = None
    input_features: dict[str, Any] | None = None
    estimator_thresholds: dict[str, Any] | None = None
    estimator_search_inliers: dict[str, Any] | None = None
    estimator_refine_probability: dict[str, Any] | None = None
    training: dict[str, Any] | None = None
    metrics: dict[str, Any] | None = None
    reproduce: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> CheckpointMeta:
        """The metadata of a JSON object; ValueError when a required key is missing, the task is unknown or
        ``inference`` is not an object."""
        missing = [k for k in _REQUIRED if k not in raw]
        if missing:
            raise ValueError(f"metadata lacks {missing}")
        _check_task(raw["task"])
        if not isinstance(raw.get("inference", {}), dict):
            raise ValueError(f"inference must be an object, got {raw['inference']!r}")
        names = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in raw.items() if k in names},
                   extra={k: v for k, v in raw.items() if k not in names})

    def _present(self) -> list[str]:
        keys = [f.name for f in fields(self) if f.name != "extra"
                and (f.name in _REQUIRED or f.name in _DERIVED or getattr(self, f.name) is not None)]
        return keys + list(self.extra)

    def __getitem__(self, key: str) -> Any:
        if key in self.extra:
            return self.extra[key]
        if key != "extra" and key in self._present():
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._present())

    def __len__(self) -> int:
        return len(self._present())

    def __repr__(self) -> str:
        return f"CheckpointMeta(name={self.name!r}, task={self.task!r}, dimension={self.dimension})"

    def to_dict(self) -> dict[str, Any]:
        """The JSON object: every present key (see the class docstring) with its value."""
        return {k: self[k] for k in self}


@dataclass
class LoadedModel:
    """A verified, loaded checkpoint: its name, metadata and a ready Predictor."""

    name: str
    meta: CheckpointMeta
    predictor: Predictor


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(model: nn.Module, meta: Mapping[str, Any], directory: str | Path, name: str) -> Path:
    """Write ``directory/name.safetensors`` and ``directory/name.json``; returns the JSON path.

    Args:
        model: a network built by :func:`hdcore.models.build_model` (its config is stored as ``architecture``).
        meta: at least ``task`` and ``dimension``; training spec, metrics and the reproduce command belong here.
            A CheckpointMeta or a plain mapping; :data:`DERIVED_KEYS` are computed here (a re-save drops them
            from the metadata it keeps: a key given in ``meta`` wins, except ``sha256``).
    """
    _check_task(meta.get("task"))
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / f"{name}.safetensors"
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(weights))
    architecture = model_config(model)
    full = CheckpointMeta.from_dict({
        "name": name,
        "weights": weights.name,
        "num_parameters": sum(p.numel() for p in model.parameters()),
        "architecture": architecture,
        "kernel": {"region": architecture.get("region"), "size": architecture.get("kernel_size"),
                   **({"level_regions": architecture["level_regions"]} if architecture.get("level_regions") else {})},
        "channels": architecture.get("channels") or architecture.get("width"),
        **meta,
        "sha256": sha256_file(weights),
    })
    path = directory / f"{name}.json"
    path.write_text(json.dumps(full.to_dict(), indent=2, sort_keys=True) + "\n")
    return path


def load_checkpoint(json_path: str | Path, device: str | torch.device = "cpu") -> LoadedModel:
    """Load and verify one checkpoint.

    Raises:
        CheckpointError: metadata unreadable or incomplete, weights missing, sha256 mismatch, or weights that do
            not fit the architecture exactly.
    """
    json_path = Path(json_path)
    try:
        raw = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{json_path}: unreadable metadata ({error})") from error
    if not isinstance(raw, dict):
        raise CheckpointError(f"{json_path}: metadata must be a JSON object, got {type(raw).__name__}")
    try:
        meta = CheckpointMeta.from_dict(raw)
    except ValueError as error:
        raise CheckpointError(f"{json_path}: {error}") from error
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

"""ModelRegistry: the checkpoints a service instance serves, loaded, verified, warmed up, and chosen per request.

Loading (``load``) goes through ``hdcore.checkpoints.load_checkpoint``, which verifies each file's sha256 and
loads weights without executing pickled code; any failure stops the server at startup with a message naming
the file. Warm-up (``warm_up``) runs one small forward per model so the first client does not pay for lazy
initialization, and checks the output is a probability per point; only after it does ``ready`` turn true.

A task with no checkpoint is simply absent: its routes answer 503 and ``/v1/models`` lists it as unavailable.
Nothing here ever builds a model with random weights.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hdcore.checkpoints import CheckpointError, find_checkpoints, load_checkpoint
from hdcore.inference import NetworkInput, Predictor
from hdcore.pipelines import essential, registration, subspace
from hdcore.tasks import TASKS
from service.errors import InputError, Unavailable

__all__ = ["ModelRegistry", "ServedModel", "StartupError"]

logger = logging.getLogger("hdconv.registry")

_WARMUP_POINTS = 64


class StartupError(RuntimeError):
    """A checkpoint could not be served; the message names the file and the reason."""


@dataclass(frozen=True)
class ServedModel:
    """One loaded checkpoint.

    Attributes:
        name: checkpoint name (``<name>.json``), unique within the registry.
        task: ``line | plane | registration | essential``.
        dimension: D of the network's coordinates (6 registration, 4 essential, the subspace D).
        meta: the checkpoint's metadata JSON.
        predictor: ``hdcore.inference.Predictor``.
    """

    name: str
    task: str
    dimension: int
    meta: Mapping[str, Any]
    predictor: Predictor

    def describe(self) -> dict[str, Any]:
        """The ``/v1/models`` entry: name, task, dimension, kernel, channels, parameter count, sha256, training
        data and metrics, as the metadata records them."""
        meta = self.meta
        return {
            "name": self.name,
            "task": self.task,
            "dimension": self.dimension,
            "kernel": meta.get("kernel"),
            "channels": meta.get("channels"),
            "num_parameters": meta.get("num_parameters"),
            "sha256": meta.get("sha256"),
            "architecture": meta.get("architecture"),
            "training": meta.get("training"),
            "metrics": meta.get("metrics"),
            "reproduce": meta.get("reproduce"),
            "domain": meta.get("domain"),
            "estimator_thresholds": meta.get("estimator_thresholds"),
            "estimator_search_inliers": meta.get("estimator_search_inliers"),
            "estimator_refine_probability": meta.get("estimator_refine_probability"),
            "descriptor": meta.get("descriptor"),
        }


class ModelRegistry:
    """Every checkpoint of one folder.

    Args:
        checkpoint_dir: folder of ``<name>.json`` + weights (HDCONV_CHECKPOINT_DIR).
        device: ``"cpu"`` or ``"cuda"`` (HDCONV_DEVICE).
    """

    def __init__(self, checkpoint_dir: Path, device: str = "cpu") -> None:
        self.checkpoint_dir = Path(checkpoint_dir)
        self.device = device
        self.models: dict[str, ServedModel] = {}
        self.ready = False
        self.warming = False

    def load(self) -> None:
        """Load and verify every checkpoint of the folder.

        Raises:
            StartupError: a checkpoint is missing its weights, corrupt, fails its sha256, has metadata this
                service cannot serve (unknown task, no dimension), or two share a name.
        """
        paths = find_checkpoints(self.checkpoint_dir)
        for path in paths:
            try:
                loaded = load_checkpoint(path, self.device)
            except CheckpointError as exc:
                raise StartupError(f"cannot serve checkpoint {path}: {exc}") from exc
            task = loaded.meta.get("task")
            if task not in TASKS:
                raise StartupError(f"cannot serve checkpoint {path}: task must be one of {TASKS}, got {task!r}")
            dimension = getattr(loaded.predictor, "dimension", loaded.meta.get("dimension"))
            if not isinstance(dimension, int) or dimension < 1:
                raise StartupError(f"cannot serve checkpoint {path}: dimension must be a positive int, got {dimension!r}")
            if loaded.name in self.models:
                raise StartupError(f"cannot serve checkpoint {path}: a second checkpoint is named {loaded.name!r}")
            self.models[loaded.name] = ServedModel(loaded.name, task, dimension, loaded.meta, loaded.predictor)
            logger.info("loaded %s (task %s, D=%d, sha256 %s)", loaded.name, task, dimension,
                        str(loaded.meta.get("sha256", ""))[:12])
        for task in self.missing_tasks():
            logger.warning("no checkpoint for task %r in %s: its routes answer 503", task, self.checkpoint_dir)

    def warm_up(self, seed: int = 0) -> None:
        """Run one small forward per model (64 random points) and check its output.

        The input is built by the task's own pipeline from the checkpoint's ``in_channels`` and ``input_features``
        (:func:`_warmup_input`), so a checkpoint whose features the pipeline cannot compute, or computes with
        another channel count, stops the server here instead of failing every request.

        Raises:
            StartupError: the checkpoint's ``input_features`` are invalid or do not give ``in_channels`` features,
                or a model's output is not a finite probability in [0, 1] per point.
        """
        rng = np.random.default_rng(seed)
        for model in self.models.values():
            predictor = model.predictor
            channels = int(getattr(predictor, "in_channels", 1))
            try:
                item = _warmup_input(model, channels, rng)
            except ValueError as exc:
                raise StartupError(f"cannot serve model {model.name!r}: {exc}") from exc
            if item.features.shape != (_WARMUP_POINTS, channels):
                raise StartupError(
                    f"cannot serve model {model.name!r}: its input_features give {item.features.shape[1]} "
                    f"features per point, but the network takes in_channels={channels}"
                )
            with torch.no_grad():
                (probability,) = predictor.predict([item])
            probability = np.asarray(probability)
            if probability.shape != (_WARMUP_POINTS,) or not np.all(np.isfinite(probability)) or (
                probability.min() < 0 or probability.max() > 1
            ):
                raise StartupError(f"model {model.name!r} gave no valid probability per point on warm-up")
            logger.info("warmed up %s", model.name)

    def missing_tasks(self) -> list[str]:
        """Tasks without any loaded checkpoint."""
        served = {model.task for model in self.models.values()}
        return [task for task in TASKS if task not in served]

    def select(self, task: str, *, name: str | None = None, dimension: int | None = None,
               field: str = "model", dimension_field: str = "points") -> ServedModel:
        """The model a request should use.

        Args:
            task: the route's task.
            name: the request's ``model`` field; None picks the first (by name) model of the task with the
                right dimension.
            dimension: the input's D when the task has models of several dimensions (subspace), else None.
            field: request field of ``name``, for messages.
            dimension_field: request field whose columns give ``dimension``, for messages.

        Raises:
            Unavailable: no checkpoint serves the task (503), or models are still warming up.
            InputError: ``name`` is unknown or serves another task or dimension; no model has ``dimension``.
        """
        candidates = sorted((m for m in self.models.values() if m.task == task), key=lambda m: m.name)
        if not candidates:
            raise Unavailable(
                # Only a redeploy with a checkpoint fixes this: tell clients not to retry soon.
                f"no trained checkpoint for task {task!r} is loaded (see /v1/models)", retry_after_s=3600.0
            )
        if not self.ready:
            raise Unavailable("models are still warming up; see /readyz", retry_after_s=2.0)
        if name is not None:
            model = self.models.get(name)
            if model is None or model.task != task:
                raise InputError(
                    f"{field}: no {task} model named {name!r}; available: {[m.name for m in candidates]}",
                    field=field,
                )
            if dimension is not None and model.dimension != dimension:
                raise InputError(
                    f"{dimension_field}: model {name!r} takes D={model.dimension}, got D={dimension}",
                    field=dimension_field,
                )
            return model
        if dimension is not None:
            matching = [m for m in candidates if m.dimension == dimension]
            if not matching:
                raise InputError(
                    f"{dimension_field}: no {task} model for D={dimension}; "
                    f"served dimensions: {sorted({m.dimension for m in candidates})}",
                    field=dimension_field,
                )
            return matching[0]
        return candidates[0]


def _warmup_input(model: ServedModel, channels: int, rng: np.random.Generator) -> NetworkInput:
    """``_WARMUP_POINTS`` random rows through the task pipeline's input builder, with the checkpoint's features
    (``channels``: the network's ``in_channels``).

    Raises:
        ValueError: the pipeline rejects the checkpoint's ``input_features`` (the message names them).
    """
    features = getattr(model.predictor, "input_features", None)
    n = _WARMUP_POINTS
    if model.task == "registration":
        source = rng.uniform(-1.0, 1.0, size=(n, 3))  # metres; a 5 cm voxel, as the room scans
        target = source + rng.normal(0.0, 0.01, size=(n, 3))
        return registration.correspondence_input(source, target, 0.05, features=features)
    if model.task == "essential":
        x1, x2 = rng.uniform(-0.5, 0.5, size=(2, n, 2))  # normalized image coordinates
        ratios = rng.uniform(0.3, 1.0, size=n) if essential.takes_ratios(model.predictor) else None
        changes = None
        if essential.takes_keypoint_changes(model.predictor):
            changes = essential.KeypointChanges(rng.uniform(-np.pi, np.pi, size=n), rng.normal(0.0, 0.5, size=n))
        return essential.correspondence_input(x1, x2, ratios, changes)
    points = rng.uniform(-1.0, 1.0, size=(n, model.dimension))  # line / plane: the cube [-1, 1]^D
    return subspace.subspace_input(points, channels, features=features)

"""Training on stored correspondence sets (registration 6-D, essential 4-D): batches, validation, checkpointing.

A task provides ``make_sample(pair, rng) -> Sample`` (augmentation included) for training pairs and the same
function with ``rng=None`` (no augmentation) for validation; everything else is shared.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoints import load_checkpoint, save_checkpoint
from ..inference import NetworkInput, prepare_batch
from ..metrics import average_precision, precision_recall_f1
from ..models import build_model
from .loop import TrainConfig, distributed_context, train
from .losses import BceWithEssentialLoss, EpipolarTarget, balanced_bce
from .plots import plot_training_curves

__all__ = [
    "Sample",
    "correspondence_batches",
    "correspondence_validator",
    "epipolar_target",
    "fit",
    "voxel_labels",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sample:
    """One network input with its ground-truth labels bool [N] (row order of the input).

    ``epipolar`` is ``(x1 [N, 2], x2 [N, 2], E [3, 3])`` for image matches (the essential-matrix loss needs
    them), else None.
    """

    network_input: NetworkInput
    labels: np.ndarray
    epipolar: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def voxel_labels(labels: Sequence[np.ndarray], voxels) -> torch.Tensor:
    """Per-voxel labels float [M] over the batch: a voxel is an inlier when any of its rows is."""
    out = []
    for lab, v in zip(labels, voxels, strict=False):
        t = torch.zeros(v.coordinates.shape[0])
        t.scatter_reduce_(0, v.inverse, torch.as_tensor(np.asarray(lab), dtype=torch.float32), "amax",
                          include_self=True)
        out.append(t)
    return torch.cat(out)


def epipolar_target(samples: Sequence[Sample], voxels, labels: torch.Tensor) -> EpipolarTarget:
    """The EpipolarTarget of a batch: each match's batch voxel (its item's voxel + the items before)."""
    index, first = [], 0
    for v in voxels:
        index.append(v.inverse + first)
        first += v.coordinates.shape[0]
    geometry = [s.epipolar for s in samples]
    if any(g is None for g in geometry):
        raise ValueError("samples: the essential-matrix loss needs every sample's epipolar geometry")
    def as_tensor(a):
        return torch.as_tensor(np.asarray(a, dtype=np.float64))
    return EpipolarTarget(labels, index, [as_tensor(g[0]) for g in geometry], [as_tensor(g[1]) for g in geometry],
                          [as_tensor(g[2]) for g in geometry])


def correspondence_batches(pairs: Sequence[Any], make_sample: Callable[[Any, np.random.Generator], Sample],
                           batch_size: int, *, seed: int, world_size: int = 1, epipolar: bool = False):
    """``batches(step, rank)``: ``batch_size`` pairs drawn with a generator seeded by (seed, step, rank).

    The target is the voxel labels float [M], or with ``epipolar`` an EpipolarTarget around them.
    """
    if not pairs:
        raise ValueError("pairs: need at least one training pair")

    def batches(step: int, rank: int):
        rng = np.random.default_rng([seed, step, rank])
        chosen = rng.choice(len(pairs), size=batch_size, replace=len(pairs) < batch_size)
        samples = [make_sample(pairs[i], rng) for i in chosen]
        x, voxels = prepare_batch([s.network_input for s in samples])
        labels = voxel_labels([s.labels for s in samples], voxels)
        return x, (epipolar_target(samples, voxels, labels) if epipolar else labels)

    return batches


def correspondence_validator(samples: Sequence[Sample]):
    """``validate(model) -> {precision, recall, f1, ap, val_s}``: per-pair metrics at 0.5, averaged."""

    def validate(model) -> dict[str, float]:
        began = time.monotonic()
        rows = []
        for s in samples:
            x, voxels = prepare_batch([s.network_input])
            p = torch.sigmoid(model(x)).numpy()[voxels[0].inverse.numpy()]
            ap = average_precision(s.labels, p) if s.labels.any() else 0.0
            rows.append((*precision_recall_f1(s.labels, p), ap))
        m = np.mean(rows, axis=0)
        return {"precision": float(m[0]), "recall": float(m[1]), "f1": float(m[2]), "ap": float(m[3]),
                "val_s": time.monotonic() - began}

    return validate


def fit(*, task: str, name: str, dimension: int, architecture: dict[str, Any], train_pairs: Sequence[Any],
        val_samples: Sequence[Sample], make_sample, config: TrainConfig, batch_size: int, method: str,
        checkpoints: str | Path, data_description: str, out: str | Path | None = None,
        init: str | Path | None = None, essential_weight: float = 0.0, reproduce: str | None = None,
        extra_meta: dict[str, Any] | None = None) -> Path | None:
    """Train ``architecture`` on ``train_pairs`` with the shared loop and save ``checkpoints/[baselines/]name``.

    Args:
        config: steps, lr, steps_per_epoch and seed of the loop; batches draw with seed ``config.seed + 1``.
        batch_size: pairs per step.
        method: ``ours`` / ``ours-*`` (saved in ``checkpoints``) or a baseline (saved in ``checkpoints/baselines``).
        out: the run folder (log, resumable state, ``curves.png``); default ``runs/<name>``.
        init: a checkpoint JSON whose weights start the run (fine-tuning); its architecture must match.
        essential_weight: weight of the essential-matrix loss beside the balanced BCE (0: BCE alone).
        reproduce: the command recorded in the metadata (``hdcore.checkpoints.reproduce_command``).
    Returns:
        the checkpoint's JSON path (None on ranks other than 0).
    Raises:
        ValueError: ``init`` holds other weights than ``architecture``.
    """
    rank, world = distributed_context()
    model = build_model(architecture)
    if init:
        start = load_checkpoint(init)
        weights = start.predictor.model.state_dict()
        def shapes(state):
            return {k: tuple(v.shape) for k, v in state.items()}
        if shapes(weights) != shapes(model.state_dict()):
            raise ValueError(f"init {init}: its architecture {start.meta.get('architecture')} has other "
                             f"weights than the one being trained, {architecture}")
        model.load_state_dict(weights)
    essential_weight = float(essential_weight or 0.0)
    loss_fn = BceWithEssentialLoss(essential_weight) if essential_weight > 0 else balanced_bce
    out = Path(out or f"runs/{name}")
    batches = correspondence_batches(train_pairs, make_sample, batch_size, seed=config.seed + 1,
                                     world_size=world, epipolar=essential_weight > 0)
    began = time.monotonic()
    history = train(model, batches, correspondence_validator(val_samples), config, out, loss_fn=loss_fn)
    if rank:
        return None
    meta = {
        "task": task,
        "dimension": dimension,
        "method": method,
        "training": {
            "data": data_description, "train_pairs": len(train_pairs), "validation_pairs": len(val_samples),
            "steps": config.steps, "batch_size": batch_size, "world_size": world, "lr": config.lr,
            "seed": config.seed, "wall_s_this_run": round(time.monotonic() - began, 1),
            "wall_s_total": round(history[-1]["wall_s"], 1) if history else None,
            "loss": "balanced binary cross-entropy" + (f" + {essential_weight:g} x essential-matrix loss (Yi et al.)"
                                                       if essential_weight > 0 else ""),
            "optimizer": "AdamW, cosine decay",
            **({"init": str(init)} if init else {}),
        },
        "metrics": {"validation": history[-1] if history else None},
        "reproduce": reproduce,
        **(extra_meta or {}),
    }
    directory = Path(checkpoints) / ("baselines" if method != "ours" and not method.startswith("ours") else "")
    path = save_checkpoint(model, meta, directory, name)
    logger.info("saved %s", path)
    if history:
        plot_training_curves({method: history}, out / "curves.png")
    return path

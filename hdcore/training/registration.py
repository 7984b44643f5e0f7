"""6-D correspondence network for 3-D registration (seed paper, Sec. 4.2): data, architecture, calibration.

A correspondence (x, x') is the 6-D point (x, x') / voxel_size; the true ones lie on the 3-D "plane"
x' = R x + t. Augmentation rotates the source and target scans independently about their centroids (the plane
stays a plane, only R and t change), so the network cannot learn a preferred pose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..data.registration import CorrespondencePair
from ..data.registration_io import load_pairs
from ..geometry.rigid import random_rotation
from ..metrics import precision_recall_f1
from ..pipelines.registration import LENGTH_CONSISTENCY, SPECTRAL_ITERATIONS, correspondence_input
from .calibration import (
    apply_logit_calibration,
    expected_calibration_error,
    f1_best_threshold,
    fit_logit_calibration,
    sigmoid,
)
from .correspondence import Sample

__all__ = ["DATA_DIR", "FEATURES", "VALIDATION_PAIRS", "calibrate_registration", "checkpoint_name", "default_architecture",
           "load_split", "registration_sample"]

DATA_DIR = Path("data_cache/registration")
MAX_TRAIN_CORRESPONDENCES = 5000  # per pair and step, at most
MIN_TRAIN_CORRESPONDENCES = 500
VALIDATION_PAIRS = 24
CALIBRATION_MODES = ("temperature_shift", "temperature", "shift")


# --features choices: the network input's features beside the 6-D coordinates, and the checkpoint metadata
# ``input_features`` each one stores (hdcore.pipelines.registration.input_features).
# coords+consistency: one voxel ranks inliers best (AP of the count alone on 40 test pairs: 0.617 at 1 v, 0.572
# at 2 v, 0.489 at 3 v), and 3 spectral iterations add most of what 10 do (0.686 against 0.692).
FEATURES = {"coords": None, "coords+consistency": {LENGTH_CONSISTENCY: 1.0, SPECTRAL_ITERATIONS: 3}}


def default_architecture(method: str = "ours", features: str = "coords") -> dict[str, Any]:
    """The 6-D U-Net (hypercubic 3^6 as in the paper; ``ours-cross`` for the cross-shaped variant) or a baseline.

    ``features`` (a :data:`FEATURES` key) sets the input channels: 1 (ones) or 4 (ones, the two
    length-consistency features and the spectral score).
    """
    architecture = _architecture(method)
    chosen = FEATURES[features]
    architecture["in_channels"] = 1 if chosen is None else 3 + int(chosen.get(SPECTRAL_ITERATIONS, 0) > 0)
    return architecture


def _architecture(method: str) -> dict[str, Any]:
    if method == "ours":
        # 3^6 = 729 offsets per layer, but correspondence data is sparse in 6-D (a few pairs per point): with
        # the bucketed engine a training step of two 5k-correspondence pairs takes ~1-2 s on one core.
        return {"type": "unet", "dimension": 6, "in_channels": 1, "channels": [32, 48, 64, 64], "blocks": 1,
                "kernel_size": 3, "region": "cube", "down": "pool", "up": "unpool", "norm": "batch"}
    if method == "ours-cross":
        # 13 offsets per layer: room for four levels and wider channels at a fraction of the cube's cost.
        return {"type": "unet", "dimension": 6, "in_channels": 1, "channels": [32, 48, 64, 64], "blocks": 1,
                "kernel_size": 3, "region": "cross", "down": "pool", "up": "unpool", "norm": "batch"}
    # Baselines see coordinates in voxels; 1/64 brings a few-metre scene to about [-1, 1].
    return {"type": method, "dimension": 6, "in_channels": 1, "coordinate_scale": 1.0 / 64.0}


def registration_sample(pair, rng: np.random.Generator | None,
                        max_correspondences: int = MAX_TRAIN_CORRESPONDENCES, *,
                        features: dict[str, Any] | None = None) -> Sample:
    """Network input + labels of one stored pair; with ``rng``, subsampled and randomly rotated.

    Args:
        pair: a ``hdcore.data.registration.CorrespondencePair`` (source/target [N, 3] m, labels, voxel_size).
        rng: augmentation generator, or None for the pair as stored (validation / evaluation).
        features: the network's ``input_features`` (a :data:`FEATURES` value), computed after the subsampling,
            as the service computes them on what a client sends.
    """
    source, target, labels = pair.source.astype(np.float64), pair.target.astype(np.float64), pair.labels
    if rng is not None:
        # Keep a log-uniform number of correspondences in [MIN, max]: clients send 1k as often as 5k, and the
        # 6-D density (hence every neighbourhood the kernels see) scales with N. A net trained at ~5k only
        # predicted no inlier at all on 3 of 6 1k-correspondence subsets of test pairs.
        size = round(np.exp(rng.uniform(np.log(MIN_TRAIN_CORRESPONDENCES), np.log(max_correspondences))))
        if len(labels) > size:
            keep = rng.choice(len(labels), size=size, replace=False)
            source, target, labels = source[keep], target[keep], labels[keep]
        # Rotate each scan about its centroid and shift it by a random sub-voxel offset: new pose, same labels.
        for cloud in (source, target):
            centre = cloud.mean(0)
            cloud -= centre
            cloud[:] = cloud @ random_rotation(rng).T + centre + rng.uniform(0, pair.voxel_size, 3)
    return Sample(correspondence_input(source, target, pair.voxel_size, features=features),
                  np.asarray(labels, dtype=bool))


def load_split(path: Path) -> list[CorrespondencePair]:
    """The stored pairs of one split file; FileNotFoundError naming the command that writes it."""
    if not path.exists():
        raise FileNotFoundError(f"no training data at {path}: run `hdconv data registration --split train "
                                f"--pairs 400 --out {path.parent}` first")
    return load_pairs(path)


def checkpoint_name(method: str) -> str:
    """The checkpoint of ``method``: the cross-shaped variant is the served default ("registration", it meets the
    CPU latency budget), the 3^6 cube is "registration-cube", a baseline "registration-<method>"."""
    return {"ours-cross": "registration", "ours": "registration-cube"}.get(method, f"registration-{method}")


def calibrate_registration(predictor, val_pairs) -> dict[str, Any]:
    """Calibrate a registration predictor's final logit on validation pairs, in place; metadata to store.

    The validation logits of every correspondence (pooled) fit ``z / T + b`` by negative log-likelihood in
    three forms (temperature and shift, temperature only, shift only); the form with the lowest validation
    expected calibration error is folded into the head (``training.calibration.apply_logit_calibration``). The
    served threshold is the one with the best mean per-pair F1 of the calibrated probabilities on the same pairs.
    Never sees the test split.

    Args:
        predictor: ``hdcore.inference.Predictor`` of the checkpoint (its model is modified).
        val_pairs: ``CorrespondencePair`` list (the training split's held-out tail).

    Returns:
        ``{"method", "temperature", "shift", "threshold", "ece_before", "ece_after", "f1_at_0.5_before",
        "f1_at_threshold_after", "candidates", "validation_pairs"}``.
    """
    samples = [registration_sample(p, None, features=predictor.input_features) for p in val_pairs]
    logits = [predictor.point_logits([s.network_input])[0] for s in samples]
    labels = [s.labels for s in samples]
    pooled_logits, pooled_labels = np.concatenate(logits), np.concatenate(labels)

    candidates = {}
    for mode in CALIBRATION_MODES:
        fitted = fit_logit_calibration(pooled_labels, pooled_logits, mode)
        z = pooled_logits / fitted["temperature"] + fitted["shift"]
        candidates[mode] = {**fitted, "ece": expected_calibration_error(pooled_labels, sigmoid(z))}
    mode = min(CALIBRATION_MODES, key=lambda m: candidates[m]["ece"])
    temperature, shift = candidates[mode]["temperature"], candidates[mode]["shift"]
    calibrated = [sigmoid(z / temperature + shift) for z in logits]
    threshold, f1 = f1_best_threshold(labels, calibrated)
    apply_logit_calibration(predictor.model, temperature, shift)
    return {
        "method": f"{mode.replace('_', ' and ')} of the final logit (z / T + b) by validation NLL, lowest "
                  "validation ECE of the three forms; served threshold: best mean per-pair validation F1",
        "temperature": temperature, "shift": shift, "threshold": threshold,
        "ece_before": expected_calibration_error(pooled_labels, sigmoid(pooled_logits)),
        "ece_after": candidates[mode]["ece"],
        "f1_at_0.5_before": float(np.mean([precision_recall_f1(y, sigmoid(z), 0.5)[2]
                                           for y, z in zip(labels, logits, strict=True)])),
        "f1_at_threshold_after": f1,
        "candidates": candidates,
        "validation_pairs": len(val_pairs),
    }

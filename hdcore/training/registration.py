"""6-D correspondence network for 3-D registration (seed paper, Sec. 4.2): data, architecture, train / eval CLI.

A correspondence (x, x') is the 6-D point (x, x') / voxel_size; the true ones lie on the 3-D "plane"
x' = R x + t. Augmentation rotates the source and target scans independently about their centroids (the plane
stays a plane, only R and t change), so the network cannot learn a preferred pose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.rigid import random_rotation
from ..pipelines.registration import correspondence_input
from .correspondence import Sample, fit

__all__ = ["default_architecture", "registration_sample", "train_cli", "eval_cli", "DATA_DIR"]

DATA_DIR = Path("data_cache/registration")
MAX_TRAIN_CORRESPONDENCES = 5000  # per pair and step, at most
MIN_TRAIN_CORRESPONDENCES = 500
VALIDATION_PAIRS = 24


def default_architecture(method: str = "ours") -> dict[str, Any]:
    """The 6-D U-Net (hypercubic 3^6 as in the paper; ``ours-cross`` for the cross-shaped variant) or a baseline."""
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
                        max_correspondences: int = MAX_TRAIN_CORRESPONDENCES) -> Sample:
    """Network input + labels of one stored pair; with ``rng``, subsampled and randomly rotated.

    Args:
        pair: a ``hdcore.data.registration.CorrespondencePair`` (source/target [N, 3] m, labels, voxel_size).
        rng: augmentation generator, or None for the pair as stored (validation / evaluation).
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
    return Sample(correspondence_input(source, target, pair.voxel_size), np.asarray(labels, dtype=bool))


def _load(path: Path):
    from ..data.registration import load_pairs

    if not path.exists():
        raise SystemExit(f"no training data at {path}: run `python -m hdcore.data.registration --split train "
                         f"--pairs 400 --out {path.parent}` first")
    return load_pairs(path)


def train_cli(args) -> None:
    """``hdconv train registration [--method ours|ours-cross|yi] [--data DIR]``."""
    data = Path(args.data) if args.data else DATA_DIR
    pairs = _load(data / "train.npz")
    train_pairs, val_pairs = pairs[:-VALIDATION_PAIRS], pairs[-VALIDATION_PAIRS:]
    val = [registration_sample(p, None) for p in val_pairs]
    # The cross-shaped variant is the served default ("registration"): it meets the CPU latency budget.
    name = {"ours-cross": "registration", "ours": "registration-cube"}.get(args.method,
                                                                        f"registration-{args.method}")
    ratios = [p.inlier_ratio for p in train_pairs]
    fit(task="registration", name=name, dimension=6, architecture=default_architecture(args.method),
        train_pairs=train_pairs, val_samples=val, make_sample=registration_sample, args=args,
        data_description=(f"{data / 'train.npz'}: {len(train_pairs)} synthetic scan pairs "
                          f"(hdcore.data.registration), FPFH correspondences, median inlier ratio "
                          f"{np.median(ratios):.3f}; last {VALIDATION_PAIRS} pairs held out for validation"))


def eval_cli(args) -> None:
    """``hdconv eval registration``: Table 3 on the synthetic test split and the real dev pairs."""
    from ..checkpoints import load_checkpoint
    from ..eval import registration as evaluation

    checkpoints = Path(args.checkpoints)
    ours = load_checkpoint(checkpoints / "registration.json").predictor
    baseline_path = checkpoints / "baselines" / "registration-yi.json"
    baseline = load_checkpoint(baseline_path).predictor if baseline_path.exists() else None
    data = Path(args.data) if args.data else DATA_DIR
    evaluation.main_with_predictors(ours, baseline, test_path=data / "test.npz", out_dir=args.out)

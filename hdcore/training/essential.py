"""4-D correspondence network for image matches (seed paper, Sec. 4.3): data, architectures, train / eval CLI.

A match u <-> u' of normalized coordinates is the 4-D point (u, u') quantized at 0.01, with the four normalized
coordinates as features; the true matches lie on the hyper-conic u'^T E u = 0. Augmentation swaps the two images
(labels are symmetric: so is the epipolar distance; E becomes E^T) and subsamples the matches. Training data is
``train.npz`` followed by its chunks ``train_NNNNN.npz`` (``python -m hdcore.data.essential --start N``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.epipolar import essential_from_pose
from ..pipelines.essential import correspondence_input
from .correspondence import Sample, fit

__all__ = [
    "CHECKPOINT_NAMES",
    "DATA_DIR",
    "default_architecture",
    "essential_sample",
    "eval_cli",
    "load_training_pairs",
    "split_validation",
    "train_cli",
]

DATA_DIR = Path("data_cache/essential")
MAX_TRAIN_MATCHES = 2000
VALIDATION_PAIRS = 40  # default held-out count (the bundled checkpoints' split)
CHECKPOINT_NAMES = {"ours": "essential", "ours-sc": "essential-sc"}


def default_architecture(method: str = "ours") -> dict[str, Any]:
    """The 4-D U-Net (3^4 cube kernels; ``ours-sc`` adds context-normalization blocks) or a baseline."""
    if method in ("ours", "ours-sc"):
        return {"type": "unet", "dimension": 4, "in_channels": 4, "channels": [32, 48, 64, 96], "blocks": 1,
                "kernel_size": 3, "region": "cube", "down": "pool", "up": "unpool", "norm": "batch",
                "context_blocks": 1 if method == "ours-sc" else 0}
    # Baselines see grid coordinates (normalized / 0.01); 1/100 gives back the normalized coordinates.
    return {"type": method, "dimension": 4, "in_channels": 4, "coordinate_scale": 0.01}


def essential_sample(pair, rng: np.random.Generator | None, max_matches: int = MAX_TRAIN_MATCHES) -> Sample:
    """Network input + labels of one stored pair; with ``rng``, subsampled and randomly image-swapped.

    Args:
        pair: a ``hdcore.data.essential.EssentialPair`` (normalized x1, x2 [N, 2], labels bool [N], R, t).
        rng: augmentation generator, or None for the pair as stored.
    Returns:
        the Sample, with ``epipolar = (x1, x2, E)`` as the network sees them (E transposed when swapped).
    """
    x1, x2, labels = pair.x1, pair.x2, pair.labels
    E = essential_from_pose(pair.R, pair.t)
    if rng is not None:
        if len(labels) > max_matches:
            keep = rng.choice(len(labels), size=max_matches, replace=False)
            x1, x2, labels = x1[keep], x2[keep], labels[keep]
        if rng.random() < 0.5:
            x1, x2, E = x2, x1, E.T
    return Sample(correspondence_input(x1, x2), np.asarray(labels, dtype=bool), (x1, x2, E))


def _load(path: Path):
    from ..data.essential import load_pairs

    if not path.exists():
        raise SystemExit(f"no data at {path}: run `python -m hdcore.data.essential --split "
                         f"{path.stem} --pairs N --out {path.parent}` first")
    return load_pairs(path)


def load_training_pairs(data: Path = DATA_DIR) -> list:
    """``data/train.npz`` then every chunk ``data/train_NNNNN.npz`` in index order, as one list."""
    chunks = sorted(data.glob("train_[0-9][0-9][0-9][0-9][0-9].npz"))
    pairs = _load(data / "train.npz")
    for chunk in chunks:
        pairs.extend(_load(chunk))
    return pairs


def split_validation(pairs: list, held_out: int = VALIDATION_PAIRS) -> tuple[list, list]:
    """(training pairs, validation pairs): the last ``min(held_out, max(1, len // 8))`` are held out."""
    if int(held_out) < 1:
        raise ValueError(f"held_out must be >= 1, got {held_out}")
    held_out = min(int(held_out), max(1, len(pairs) // 8))
    return pairs[:-held_out], pairs[-held_out:]


def train_cli(args) -> None:
    """``hdconv train essential [--method ours|ours-sc|yi] [--data DIR]``."""
    data = Path(args.data) if args.data else DATA_DIR
    pairs = load_training_pairs(data)
    train_pairs, val_pairs = split_validation(pairs, args.val_pairs)
    held_out = len(val_pairs)
    val = [essential_sample(p, None) for p in val_pairs]
    name = CHECKPOINT_NAMES.get(args.method, f"essential-{args.method}")
    ratios = [p.inlier_ratio for p in train_pairs]
    fit(task="essential", name=name, dimension=4, architecture=default_architecture(args.method),
        train_pairs=train_pairs, val_samples=val, make_sample=essential_sample, args=args,
        data_description=(f"{data / 'train*.npz'}: {len(train_pairs)} rendered calibrated image pairs "
                          f"(hdcore.data.essential), SIFT + ratio-test matches, median inlier ratio "
                          f"{np.median(ratios):.3f}; last {held_out} pairs held out for validation"))


def eval_cli(args) -> None:
    """``hdconv eval essential``: Table 4 on the synthetic test split and the real dev pairs."""
    from ..checkpoints import load_checkpoint
    from ..data.essential import load_real_pairs
    from ..eval.essential import evaluate

    checkpoints = Path(args.checkpoints)
    labels = {"essential": "Ours", "essential-sc": "Ours+SC", "baselines/essential-yi": "Yi et al."}
    predictors = {label: load_checkpoint(checkpoints / f"{name}.json").predictor
                  for name, label in labels.items() if (checkpoints / f"{name}.json").exists()}
    data = Path(args.data) if args.data else DATA_DIR
    datasets = {"synthetic test": _load(data / "test.npz"), "real pairs2d": load_real_pairs()}
    results = evaluate(datasets, predictors, args.out)
    print(Path(results["files"][0]).read_text())

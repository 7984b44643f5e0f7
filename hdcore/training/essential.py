"""4-D correspondence network for image matches (seed paper, Sec. 4.3): data, architectures, training data.

A match u <-> u' of normalized coordinates is the 4-D point (u, u') quantized at 0.01, with the four normalized
coordinates as features; the true matches lie on the hyper-conic u'^T E u = 0. Augmentation swaps the two images
(labels are symmetric: so is the epipolar distance; E becomes E^T) and subsamples the matches. Training data is
``train.npz`` followed by its chunks ``train_NNNNN.npz`` (``hdconv data essential --start N``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..data.essential import EssentialPair
from ..data.essential_io import load_pairs
from ..geometry.epipolar import essential_from_pose
from ..pipelines.essential import INPUT_CHANNELS, KeypointChanges, correspondence_input
from .correspondence import Sample

__all__ = [
    "CHECKPOINT_NAMES",
    "OURS",
    "DATA_DIR",
    "default_architecture",
    "FEATURES",
    "HYBRID_LEVEL_REGIONS",
    "LEVEL_REGIONS",
    "MAX_TRAIN_MATCHES",
    "NN_DATA_DIR",
    "essential_sample",
    "stored_keypoint_changes",
    "load_training_pairs",
    "split_validation",
]

DATA_DIR = Path("data_cache/essential")
NN_DATA_DIR = Path("data_cache/essential_nn")  # 8,000 SIFT keypoints, every nearest neighbour (the eval's data)
MAX_TRAIN_MATCHES = 2000
VALIDATION_PAIRS = 40  # default held-out count (the bundled checkpoints' split)
CHECKPOINT_NAMES = {"ours": "essential", "ours-sc": "essential-sc", "ours-cross": "essential-cross",
                    "ours-sc-cross": "essential-sc-cross", "ours-sc-hybrid": "essential-sc-hybrid",
                    "ours-sc-hybrid1": "essential-sc-hybrid1"}
# Kernel region per level of the -hybrid method (finest first): cube kernels at strides 1-2 (about 1-2 neighbours
# per match there, so the 3^4 cube is cheap) and cross at strides 4-8, where a cube has ~4-11 neighbours per point
# and its GEMMs are most of a cube net's forward (8,000 test matches; docs/results/essential_nn.md).
HYBRID_LEVEL_REGIONS = ("cube", "cube", "cross", "cross")
# The -hybrid1 method keeps the cube at the finest level only (the stride-2 cube map alone is ~14k pairs and a
# sixth of the hybrid's probes).
LEVEL_REGIONS = {"ours-sc-hybrid": HYBRID_LEVEL_REGIONS, "ours-sc-hybrid1": ("cube", "cross", "cross", "cross")}
OURS = tuple(CHECKPOINT_NAMES)  # the U-Net methods (the rest are baselines)


# Network input features: the 4 coordinates; the SIFT ratio beside; and the keypoints' orientation and scale change
# after it (hdcore.pipelines.essential.KeypointChanges; data written before they were stored lacks them).
FEATURES = tuple(INPUT_CHANNELS)


def default_architecture(method: str = "ours", features: str = "coords") -> dict[str, Any]:
    """The 4-D U-Net (3^4 cube kernels; ``ours-sc`` adds context-normalization blocks) or a baseline.

    ``ours-cross`` / ``ours-sc-cross`` are the same nets with cross-shaped kernels (9 offsets per layer instead of
    81: the kernel maps and gathers of a forward shrink with them); ``ours-sc-hybrid`` keeps the cube at the two
    finest levels and uses the cross at the two coarsest (:data:`HYBRID_LEVEL_REGIONS`), ``ours-sc-hybrid1`` the
    cube at the finest level only (:data:`LEVEL_REGIONS`). ``features="coords+ratio"``
    gives the networks a fifth input channel, the SIFT ratio of each match, and
    ``"coords+ratio+orientation+scale"`` three more, the keypoints' orientation and scale change (8 channels).
    """
    if features not in FEATURES:
        raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
    if method in OURS:
        return {"type": "unet", "dimension": 4, "in_channels": INPUT_CHANNELS[features],
                "channels": [32, 48, 64, 96], "blocks": 1, "kernel_size": 3,
                "region": "cross" if method.endswith("-cross") else "cube", "down": "pool", "up": "unpool",
                "norm": "batch", "context_blocks": 1 if method.startswith("ours-sc") else 0,
                **({"level_regions": list(LEVEL_REGIONS[method])} if method in LEVEL_REGIONS else {})}
    # Baselines see grid coordinates (normalized / 0.01); 1/100 gives back the normalized coordinates.
    return {"type": method, "dimension": 4, "in_channels": INPUT_CHANNELS[features], "coordinate_scale": 0.01}


def stored_keypoint_changes(pair) -> KeypointChanges:
    """The stored pair's SIFT orientation and scale changes in normalized units (``KeypointChanges.from_pixels``).

    Raises:
        ValueError: the pair was written before they were stored (regenerate it with ``hdconv data essential``).
    """
    if pair.rotations is None or pair.log_scales is None:
        raise ValueError(f"pair {pair.name}: no keypoint orientations / scales stored (data written before they "
                         f"were; regenerate it with `hdconv data essential`)")
    return KeypointChanges.from_pixels(pair.rotations, pair.log_scales, pair.K1, pair.K2)


def essential_sample(pair, rng: np.random.Generator | None, max_matches: int = MAX_TRAIN_MATCHES,
                     with_ratios: bool = False, with_changes: bool = False) -> Sample:
    """Network input + labels of one stored pair; with ``rng``, subsampled and randomly image-swapped.

    Args:
        pair: a ``hdcore.data.essential.EssentialPair`` (normalized x1, x2 [N, 2], labels bool [N], R, t).
        rng: augmentation generator, or None for the pair as stored.
        max_matches: matches kept (a random subset) when augmenting.
        with_ratios: the pair's SIFT ratios as a fifth feature (``correspondence_input``). A swap keeps them:
            the ratio is measured from image 1, as the service measures it, so the swap is only approximate.
        with_changes: also the keypoints' orientation and scale changes (:func:`stored_keypoint_changes`; needs
            ``with_ratios``), negated by a swap (exact).
    Returns:
        the Sample, with ``epipolar = (x1, x2, E)`` as the network sees them (E transposed when swapped).
    """
    x1, x2, labels = pair.x1, pair.x2, pair.labels
    ratios = np.clip(np.asarray(pair.ratios, np.float64), 0, 1) if with_ratios else None
    changes = stored_keypoint_changes(pair) if with_changes else None
    E = essential_from_pose(pair.R, pair.t)
    if rng is not None:
        if len(labels) > max_matches:
            keep = rng.choice(len(labels), size=max_matches, replace=False)
            x1, x2, labels = x1[keep], x2[keep], labels[keep]
            ratios = None if ratios is None else ratios[keep]
            changes = None if changes is None else KeypointChanges(changes.rotations[keep], changes.log_scales[keep])
        if rng.random() < 0.5:
            x1, x2, E = x2, x1, E.T
            changes = None if changes is None else changes.swapped()
    return Sample(correspondence_input(x1, x2, ratios, changes), np.asarray(labels, dtype=bool), (x1, x2, E))


def _load(path: Path) -> list[EssentialPair]:
    if not path.exists():
        raise FileNotFoundError(f"no data at {path}: run `hdconv data essential --split "
                         f"{path.stem} --pairs N --out {path.parent}` first")
    return load_pairs(path)


def load_training_pairs(data: Path = DATA_DIR) -> list[EssentialPair]:
    """``data/train.npz`` then every chunk ``data/train_NNNNN.npz`` in index order, as one list.

    Raises:
        FileNotFoundError: ``data/train.npz`` is missing (the message names the command that writes it).
    """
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

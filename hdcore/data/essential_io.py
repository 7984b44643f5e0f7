"""npz files of essential match pairs (``hdcore.data.essential.EssentialPair``), no pickle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hdcore.data.essential import EssentialPair

__all__ = ["FORMAT_VERSION", "load_pairs", "save_pairs"]


FORMAT_VERSION = 1


_PER_MATCH = ("points1", "points2", "x1", "x2", "labels", "epipolar_distance", "ratios", "reprojection_error")
_OPTIONAL_PER_MATCH = ("distances", "mutual", "rotations", "log_scales")  # stored when every pair has them


def save_pairs(pairs: list[EssentialPair], path, *, config: dict | None = None) -> Path:
    """Writes pairs to one ``.npz``: per-match arrays concatenated, with ``offsets`` [P + 1] delimiting pairs.

    Keys: ``x1``, ``x2`` float64 [M, 2] (normalized), ``points1``, ``points2`` float64 [M, 2] (pixels), ``labels``
    bool [M], ``epipolar_distance`` float64 [M], ``ratios`` float32 [M], ``reprojection_error`` float32 [M] (inf:
    no true point), ``distances`` float32 [M], ``mutual`` bool [M], ``rotations`` and ``log_scales`` float32 [M] when every pair
    has them, ``offsets`` int64 [P + 1], ``K1``, ``K2``, ``R`` float64 [P, 3, 3], ``t`` float64 [P, 3] (unit),
    ``image_size1``, ``image_size2`` int64 [P, 2] (width, height), ``pair_ids``, ``kinds`` (str [P]), ``seeds``
    int64 [P], ``format_version``, ``config`` (JSON). Images are not stored (``render_pair(seed)`` remakes them).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = np.array([len(p) for p in pairs], dtype=np.int64)
    arrays = {"offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)}
    for key in _PER_MATCH:
        values = [getattr(p, key) if getattr(p, key) is not None else np.full(len(p), np.nan) for p in pairs]
        arrays[key] = np.concatenate(values) if values else np.zeros(0)
    for key in _OPTIONAL_PER_MATCH:
        if pairs and all(getattr(p, key) is not None for p in pairs):
            arrays[key] = np.concatenate([getattr(p, key) for p in pairs])
    for key in ("K1", "K2", "R", "t"):
        arrays[key] = np.array([getattr(p, key) for p in pairs], dtype=np.float64)
    arrays["image_size1"] = np.array([p.image_size1 for p in pairs], dtype=np.int64).reshape(-1, 2)
    arrays["image_size2"] = np.array([p.image_size2 for p in pairs], dtype=np.int64).reshape(-1, 2)
    arrays["pair_ids"] = np.array([p.name for p in pairs], dtype=str)
    arrays["kinds"] = np.array([p.kind for p in pairs], dtype=str)
    arrays["seeds"] = np.array([-1 if p.seed is None else p.seed for p in pairs], dtype=np.int64)
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["config"] = np.array(json.dumps(config or {}))
    np.savez_compressed(path, **arrays)
    return path


def load_pairs(path) -> list[EssentialPair]:
    """Reads a file written by ``save_pairs`` (no pickle) back into EssentialPair objects."""
    with np.load(Path(path), allow_pickle=False) as data:
        if int(data["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"path: format version {int(data['format_version'])}, expected {FORMAT_VERSION}")
        arrays = {key: data[key] for key in data.files}
    offsets = arrays["offsets"]
    pairs = []
    for i, name in enumerate(arrays["pair_ids"]):
        rows = slice(offsets[i], offsets[i + 1])
        per_match = {key: arrays[key][rows] for key in _PER_MATCH}
        per_match.update({key: arrays[key][rows] for key in _OPTIONAL_PER_MATCH if key in arrays})
        pairs.append(EssentialPair(
            name=str(name), kind=str(arrays["kinds"][i]), **per_match, K1=arrays["K1"][i], K2=arrays["K2"][i],
            R=arrays["R"][i], t=arrays["t"][i], image_size1=tuple(int(v) for v in arrays["image_size1"][i]),
            image_size2=tuple(int(v) for v in arrays["image_size2"][i]),
            seed=None if arrays["seeds"][i] < 0 else int(arrays["seeds"][i])))
    return pairs

"""npz files of registration correspondence pairs (``hdcore.data.registration.CorrespondencePair``), no pickle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hdcore.data.registration import CorrespondencePair

__all__ = ["FORMAT_VERSION", "load_pairs", "save_pairs"]


FORMAT_VERSION = 1


def save_pairs(pairs: list[CorrespondencePair], path, *, metadata: dict | None = None) -> Path:
    """Write pairs to one npz: concatenated correspondences plus per-pair arrays.

    Keys: ``source``, ``target`` float32 [C, 3]; ``labels`` bool [C]; ``offsets`` int64 [P + 1] (pair p
    owns rows ``offsets[p]:offsets[p + 1]``); ``T_target_source`` float64 [P, 4, 4]; ``voxel_size``,
    ``rre_max``, ``rte_max``, ``overlap``, ``feature_seconds`` float64 [P]; ``name``, ``kind`` str [P];
    ``metadata`` (a JSON string: format version, generator config, command).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    offsets = np.concatenate([[0], np.cumsum([len(p.labels) for p in pairs])]).astype(np.int64)
    def stack(key, dtype):
        return np.array([getattr(p, key) for p in pairs], dtype=dtype)
    np.savez(
        path,
        source=np.concatenate([p.source for p in pairs]).astype(np.float32)
        if pairs
        else np.zeros((0, 3), np.float32),
        target=np.concatenate([p.target for p in pairs]).astype(np.float32)
        if pairs
        else np.zeros((0, 3), np.float32),
        labels=np.concatenate([p.labels for p in pairs]).astype(bool) if pairs else np.zeros(0, bool),
        offsets=offsets,
        T_target_source=stack("T_target_source", np.float64).reshape(-1, 4, 4),
        voxel_size=stack("voxel_size", np.float64),
        rre_max=stack("rre_max", np.float64),
        rte_max=stack("rte_max", np.float64),
        overlap=stack("overlap", np.float64),
        feature_seconds=stack("feature_seconds", np.float64),
        name=np.array([p.name for p in pairs], dtype=str),
        kind=np.array([p.kind for p in pairs], dtype=str),
        metadata=np.array(json.dumps({"format_version": FORMAT_VERSION, **(metadata or {})})),
    )
    return path


def load_pairs(path) -> list[CorrespondencePair]:
    """Read an npz written by ``save_pairs`` (no pickle) back into ``CorrespondencePair`` objects."""
    with np.load(Path(path), allow_pickle=False) as data:
        offsets = data["offsets"]
        source, target, labels = data["source"], data["target"], data["labels"]
        return [
            CorrespondencePair(
                name=str(data["name"][p]),
                source=source[offsets[p] : offsets[p + 1]],
                target=target[offsets[p] : offsets[p + 1]],
                labels=labels[offsets[p] : offsets[p + 1]],
                T_target_source=data["T_target_source"][p],
                voxel_size=float(data["voxel_size"][p]),
                rre_max=float(data["rre_max"][p]),
                rte_max=float(data["rte_max"][p]),
                kind=str(data["kind"][p]),
                overlap=float(data["overlap"][p]),
                feature_seconds=float(data["feature_seconds"][p]),
            )
            for p in range(len(offsets) - 1)
        ]

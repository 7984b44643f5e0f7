"""Registration training data: labelled FPFH correspondences of seeded synthetic scan pairs, and their splits.

``make_correspondence_pair`` turns a scan pair (``hdcore.data.scan_pairs.generate_scan_pair``) into the network's
training data with the service's own matching code (``hdcore.geometry.features.match_pointclouds``): FPFH nearest
neighbours, labelled inlier when ``||T x - x'|| < 2 v`` (``hdcore.data.labels``). ``generate_split`` makes a
split; ``hdconv data registration --split train --pairs 400 --out data_cache/registration`` writes one as an npz
(``hdcore.data.registration_io``). Train and test seeds are disjoint integer ranges, so their scenes are disjoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from hdcore.data.labels import correspondence_labels
from hdcore.data.scan_pairs import ROOM_RTE_MAX, generate_scan_pair
from hdcore.data.scans import DEFAULT_SCAN_CONFIG, ScanConfig
from hdcore.geometry.features import match_pointclouds
from hdcore.tasks import RRE_MAX_DEG

__all__ = ["SPLIT_SEED_BASE", "CorrespondencePair", "generate_split", "make_correspondence_pair"]


SPLIT_SEED_BASE = {"train": 0, "test": 10_000_000}  # pair i of a split uses seed base + i


@dataclass(frozen=True)
class CorrespondencePair:
    """FPFH correspondences of one pair with ground-truth labels (training / evaluation unit).

    Attributes:
        name: pair id (``"train-00012"``, or the real pair's name).
        source: float32 [N, 3], metres, source frame; row i is correspondence i's x.
        target: float32 [N, 3], metres, target frame; row i is correspondence i's x'.
        labels: bool [N], ``||T x - x'|| < 2 voxel_size``.
        T_target_source: float64 [4, 4].
        voxel_size: metres.
        rre_max: degrees; rte_max: metres (success bounds of this pair).
        kind: ``"room"``, ``"object"``, ``"tabletop"`` or the real pair's group.
        overlap: as in ``ScanPair`` (NaN when unknown).
        feature_seconds: wall time of downsampling + FPFH + matching for the pair.
    """

    name: str
    source: np.ndarray
    target: np.ndarray
    labels: np.ndarray
    T_target_source: np.ndarray
    voxel_size: float
    rre_max: float
    rte_max: float
    kind: str
    overlap: float = float("nan")
    feature_seconds: float = float("nan")

    @property
    def inlier_ratio(self) -> float:
        """Fraction of correspondences labelled inlier (0 for none)."""
        return float(self.labels.mean()) if len(self.labels) else 0.0


def make_correspondence_pair(
    source_cloud,
    target_cloud,
    T_target_source,
    voxel_size: float,
    *,
    name: str = "",
    mutual: bool = False,
    rre_max: float = RRE_MAX_DEG,
    rte_max: float = ROOM_RTE_MAX,
    kind: str = "",
    overlap: float = float("nan"),
) -> CorrespondencePair:
    """FPFH correspondences of two clouds, labelled by the ground truth.

    Uses ``hdcore.geometry.features.match_pointclouds`` (the service's code path): downsample at v,
    FPFH, nearest neighbour in feature space; correspondence (x, x') is an inlier when
    ``||T x - x'|| < 2 v``.

    Args:
        source_cloud: float [Ns, 3], metres, source frame.
        target_cloud: float [Nt, 3], metres, target frame.
        T_target_source: float [4, 4] ground truth.
        voxel_size: v in metres, > 0.
        name, kind, overlap: stored as given.
        mutual: mutual nearest neighbours only.
        rre_max, rte_max: success bounds stored with the pair (degrees, metres).

    Returns:
        ``CorrespondencePair`` with float32 points and the matching wall time.

    Raises:
        ValueError: on malformed clouds, transform or voxel size.
    """
    T = np.asarray(T_target_source, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_target_source must be a finite [4, 4] matrix, got shape {T.shape}")
    start = time.perf_counter()
    matches = match_pointclouds(source_cloud, target_cloud, voxel_size, mutual=mutual)
    seconds = time.perf_counter() - start
    return CorrespondencePair(
        name=name,
        source=matches.source_points.astype(np.float32),
        target=matches.target_points.astype(np.float32),
        labels=correspondence_labels(T, matches.source_points, matches.target_points, voxel_size),
        T_target_source=T,
        voxel_size=float(voxel_size),
        rre_max=float(rre_max),
        rte_max=float(rte_max),
        kind=kind,
        overlap=float(overlap),
        feature_seconds=seconds,
    )


def generate_split(
    split: str, num_pairs: int, *, config: ScanConfig = DEFAULT_SCAN_CONFIG, start: int = 0, progress: bool = False
) -> list[CorrespondencePair]:
    """Correspondence pairs ``start .. start + num_pairs - 1`` of a split (seed = ``SPLIT_SEED_BASE[split] + i``).

    Args:
        split: ``"train"`` or ``"test"`` (disjoint seed ranges, hence disjoint scenes).
        num_pairs: >= 0.
        config: generator parameters.
        start: index of the first pair.
        progress: show a tqdm bar.

    Returns:
        list of ``CorrespondencePair`` named ``f"{split}-{i:05d}"``.
    """
    if split not in SPLIT_SEED_BASE:
        raise ValueError(f"split must be one of {tuple(SPLIT_SEED_BASE)}, got {split!r}")
    if int(num_pairs) < 0:
        raise ValueError(f"num_pairs must be >= 0, got {num_pairs}")
    pairs = []
    for i in tqdm(range(start, start + int(num_pairs)), desc=f"registration {split}", disable=not progress):
        scan = generate_scan_pair(SPLIT_SEED_BASE[split] + i, config=config)
        pairs.append(
            make_correspondence_pair(
                scan.source,
                scan.target,
                scan.T_target_source,
                scan.voxel_size,
                name=f"{split}-{i:05d}",
                rre_max=scan.rre_max,
                rte_max=scan.rte_max,
                kind=scan.kind,
                overlap=scan.overlap,
            )
        )
    return pairs

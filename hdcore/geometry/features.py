"""Voxel downsampling, FPFH descriptors and feature-space matching (Open3D, faiss, SciPy).

The parameters follow the 3DMatch / Deep Global Registration FPFH baseline at voxel size v:
normals from a hybrid search of radius 2v (at most 30 neighbours), FPFH from radius 5v (at most
100 neighbours).

Normal signs: Open3D's PCA normals carry a sign that depends on the coordinate frame, and FPFH depends on
it, so a cloud and its rigidly moved copy get different descriptors (on a random rigid motion of one
cloud only about a quarter of the signs agree). By default the normals are therefore oriented towards
the cloud's centroid, which moves with the cloud; the sensor position, the usual reference, is unknown
for a bare cloud. On our synthetic scans this doubles the FPFH inlier ratio of rooms (5 % -> 10 % mean
over 6 pairs) and raises it on objects (5 % -> 9 %), the real LiDAR pair (7 % -> 28 %) and the bunny
(31 % -> 38 %). ``orient="none"`` keeps Open3D's raw signs (the baselines' behaviour).

Matching searches the 33-D descriptors exhaustively with a faiss flat L2 index (``IndexFlatL2``): in 33
dimensions a k-d tree visits most of the leaves anyway, and the all-zero descriptors of isolated points (many
exact ties) make it far slower still (8k x 8k with 3k zero rows: cKDTree 2.8 s, faiss 0.29 s). On CUDA
(``device="cuda"``; faiss-gpu is not a dependency) a chunked torch matmul on the GPU does the same search.
The measurement behind the choice is in docs/architecture.md.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import faiss
import numpy as np
import open3d as o3d
import torch
from scipy.spatial import cKDTree

from . import checks
from .checks import points3 as _points
from .checks import positive
from .estimators.open3d_registration import point_cloud as _cloud

__all__ = [
    "FPFH_MAX_NN",
    "FPFH_RADIUS",
    "NORMAL_MAX_NN",
    "NORMAL_RADIUS",
    "Matches",
    "compute_fpfh",
    "match_pointclouds",
    "match_checked",
    "match_features",
    "nearest_neighbours",
    "voxel_downsample",
]

NORMAL_RADIUS = 2.0  # voxel sizes: search radius of the normal estimation
NORMAL_MAX_NN = 30  # neighbours at most for a normal
FPFH_RADIUS = 5.0  # voxel sizes: search radius of the FPFH histogram
FPFH_MAX_NN = 100  # neighbours at most for an FPFH histogram
MAX_VOXELS_PER_AXIS = 2**31 - 1  # Open3D's voxel grid indexes cells with int


def _voxel_size(value) -> float:
    return positive(value, "voxel_size")


def voxel_downsample(points, voxel_size: float, *, return_index: bool = False):
    """Average the points of every occupied voxel (Open3D ``voxel_down_sample``).

    The grid is Open3D's, ``floor((p - min(points) + voxel_size / 2) / voxel_size)``; each occupied cell
    gives the centroid of its points. The output order is Open3D's, deterministic for a given input.

    Args:
        points: float [N, 3], metres, N >= 0.
        voxel_size: edge of a voxel in metres, > 0.
        return_index: also return, for every output point, the index of the input point nearest to it
            (a representative input point of the voxel, for reporting matches in the caller's indexing).

    Returns:
        float64 [M, 3] voxel centroids, M <= N; with ``return_index``, also int64 [M] indices into
        ``points``.

    Raises:
        ValueError: if ``points`` is not [N, 3] or not finite, or ``voxel_size`` is not positive or so small
            that the cloud's extent spans more than 2^31 - 1 voxels (Open3D's grid limit).
    """
    return _voxel_downsample(_points(points, "points"), _voxel_size(voxel_size), return_index)


def _voxel_downsample(points: np.ndarray, voxel: float, return_index: bool):
    """:func:`voxel_downsample` of checked points (float64 [N, 3], finite) and a checked voxel size."""
    if len(points) == 0:
        empty = np.zeros((0, 3))
        return (empty, np.zeros(0, dtype=np.int64)) if return_index else empty
    extent = float(np.max(points.max(axis=0) - points.min(axis=0)))
    if voxel * MAX_VOXELS_PER_AXIS < extent:  # Open3D would raise a RuntimeError ("voxel_size is too small")
        raise ValueError(
            f"voxel_size {voxel:g} m is too small for a cloud {extent:g} m across (at most {MAX_VOXELS_PER_AXIS} "
            "voxels per axis)"
        )
    down = np.asarray(_cloud(points).voxel_down_sample(voxel).points, dtype=np.float64)
    if not return_index:
        return down
    _, index = cKDTree(points).query(down, k=1)
    return down, np.asarray(index, dtype=np.int64)


def compute_fpfh(points, voxel_size: float, *, orient: str = "centroid", return_normals: bool = False):
    """FPFH descriptors (Rusu et al. 2009) of an already downsampled cloud.

    Normals: PCA over the neighbours within ``2 * voxel_size`` (at most 30), oriented as ``orient``
    says; FPFH: 33-bin histogram over the neighbours within ``5 * voxel_size`` (at most 100).

    Args:
        points: float [N, 3], metres, typically ``voxel_downsample(cloud, voxel_size)``.
        voxel_size: the voxel size v in metres the cloud was downsampled at, > 0.
        orient: ``"centroid"`` (normals point towards the cloud's centroid: the descriptors do not depend
            on the cloud's frame) or ``"none"`` (Open3D's frame-dependent signs).
        return_normals: also return the unit normals the descriptors were computed with (for point-to-plane
            ICP at the same resolution, ``pipelines.registration.refine_icp``).

    Returns:
        float32 [N, 33] descriptors, row i for ``points[i]`` (an isolated point gets all zeros); with
        ``return_normals`` also float64 [N, 3] normals.

    Raises:
        ValueError: if ``points`` is not [N, 3] or not finite, ``voxel_size`` is not positive or
            ``orient`` is unknown.
    """
    points = _points(points, "points")
    voxel = _voxel_size(voxel_size)
    if orient not in ("centroid", "none"):
        raise ValueError(f"orient must be 'centroid' or 'none', got {orient!r}")
    return _fpfh(points, voxel, orient, return_normals)


def _fpfh(points: np.ndarray, voxel: float, orient: str, return_normals: bool):
    """:func:`compute_fpfh` of checked points (float64 [N, 3], finite) and checked options."""
    if len(points) == 0:
        empty = np.zeros((0, 33), dtype=np.float32)
        return (empty, np.zeros((0, 3))) if return_normals else empty
    cloud = _cloud(points)
    cloud.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS * voxel, max_nn=NORMAL_MAX_NN)
    )
    if orient == "centroid":
        cloud.orient_normals_towards_camera_location(points.mean(axis=0))
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=FPFH_RADIUS * voxel, max_nn=FPFH_MAX_NN)
    )
    descriptors = np.ascontiguousarray(np.asarray(feature.data).T, dtype=np.float32)
    if return_normals:
        return descriptors, np.asarray(cloud.normals, dtype=np.float64)
    return descriptors


GPU_CHUNK_ELEMENTS = 1 << 26  # distance-matrix entries per CUDA chunk (256 MB of float32)


def _device(device: str | None) -> str:
    device = os.environ.get("HDCONV_DEVICE", "cpu") if device is None else device
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device is 'cuda' but torch reports no CUDA device")
    return device


def nearest_neighbours(queries: np.ndarray, database: np.ndarray, *, device: str = "cpu") -> np.ndarray:
    """Index of the nearest ``database`` row (squared Euclidean) for every ``queries`` row.

    CPU: faiss ``IndexFlatL2`` (exhaustive, float32; it uses torch's intra-op thread count). Ties, such as the
    all-zero descriptors of isolated points, go to the lowest database index. float32 ranks two candidates
    whose distances differ by less than its rounding (about 1e-7 of the squared descriptor norm) arbitrarily;
    a float64 brute force can pick the other one of such a near-tie. CUDA: the same search as a chunked torch
    matmul on the GPU (``||q||^2 - 2 q.d + ||d||^2``, argmin per row; faiss-gpu is not installed).

    Args:
        queries: float32 [N, C], C-contiguous. database: float32 [M, C], M >= 1.
        device: ``"cpu"`` or ``"cuda"``.

    Returns:
        int64 [N].
    """
    if device == "cuda":
        d = torch.from_numpy(database).to("cuda")
        d_norm = (d * d).sum(1)
        chunk = max(1, GPU_CHUNK_ELEMENTS // max(len(database), 1))
        out = []
        for i in range(0, len(queries), chunk):
            q = torch.from_numpy(queries[i : i + chunk]).to("cuda")
            out.append(torch.addmm(d_norm[None, :], q, d.T, alpha=-2.0).argmin(1).cpu())
        return torch.cat(out).numpy().astype(np.int64) if out else np.zeros(0, dtype=np.int64)
    faiss.omp_set_num_threads(max(1, torch.get_num_threads()))
    index = faiss.IndexFlatL2(database.shape[1])
    index.add(database)
    _, nearest = index.search(queries, 1)
    return nearest[:, 0].astype(np.int64)


def match_features(source_features, target_features, mutual: bool = False, *, device: str | None = None) -> np.ndarray:
    """Nearest neighbour of every source descriptor among the target descriptors (Euclidean).

    Exhaustive search (:func:`nearest_neighbours`: faiss flat index on CPU, torch matmul on CUDA).

    Args:
        source_features: float [N, C].
        target_features: float [M, C], M >= 1 when N >= 1.
        mutual: keep only pairs (i, j) where i is also the nearest source descriptor of j.
        device: ``"cpu"`` or ``"cuda"``; None reads ``HDCONV_DEVICE`` (default cpu).

    Returns:
        int64 [K, 2] rows ``(source_index, target_index)``, sorted by source index; K = N without
        ``mutual``, K <= min(N, M) with it. Exact ties go to the lowest index.

    Raises:
        ValueError: if the arrays are not 2-D with the same C, are not finite, or ``target_features``
            is empty while ``source_features`` is not, or ``device`` is unknown.
    """
    source = np.ascontiguousarray(source_features, dtype=np.float32)
    target = np.ascontiguousarray(target_features, dtype=np.float32)
    device = _device(device)
    if source.ndim != 2:
        raise ValueError(f"source_features must have shape [N, C], got {source.shape}")
    if target.ndim != 2 or target.shape[1] != source.shape[1]:
        raise ValueError(f"target_features must have shape [M, {source.shape[1]}], got {target.shape}")
    if not np.all(np.isfinite(source)):
        raise ValueError("source_features contains NaN or inf")
    if not np.all(np.isfinite(target)):
        raise ValueError("target_features contains NaN or inf")
    if len(source) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if len(target) == 0:
        raise ValueError("target_features must hold at least one descriptor")
    nearest = nearest_neighbours(source, target, device=device)
    pairs = np.stack([np.arange(len(source)), nearest], axis=1).astype(np.int64)
    if mutual:
        back = nearest_neighbours(target, source, device=device)
        pairs = pairs[back[pairs[:, 1]] == pairs[:, 0]]
    return pairs


@dataclass(frozen=True)
class Matches:
    """FPFH correspondences between two raw clouds (``match_pointclouds``).

    Row i is one correspondence. Coordinates are voxel centroids of the downsampled clouds (what the
    network and the estimators see); indices are given both into the downsampled clouds and into the
    caller's original clouds (the input point nearest to the voxel centroid).

    Attributes:
        source_points, target_points: float64 [K, 3], metres, in the source / target frame.
        source_index, target_index: int64 [K] rows of the original ``source_cloud`` / ``target_cloud``.
        source_voxel_index, target_voxel_index: int64 [K] rows of ``source_downsampled`` /
            ``target_downsampled``.
        source_downsampled, target_downsampled: float64 [Ms, 3], [Mt, 3] voxel centroids.
        timing_ms: wall time per stage (``downsample``, ``features``, ``matching``), milliseconds.
        source_normals, target_normals: float64 [Ms, 3], [Mt, 3] unit normals of the downsampled clouds (the
            ones FPFH used; ``refine_icp`` takes them for point-to-plane ICP at the same resolution).
    """

    source_points: np.ndarray
    target_points: np.ndarray
    source_index: np.ndarray
    target_index: np.ndarray
    source_voxel_index: np.ndarray
    target_voxel_index: np.ndarray
    source_downsampled: np.ndarray
    target_downsampled: np.ndarray
    timing_ms: dict[str, float] = field(default_factory=dict)
    source_normals: np.ndarray | None = None
    target_normals: np.ndarray | None = None

    @property
    def num_correspondences(self) -> int:
        return len(self.source_points)


def match_pointclouds(
    source_cloud, target_cloud, voxel_size: float, mutual: bool = False, *, device: str | None = None
) -> Matches:
    """Downsample both clouds at ``voxel_size``, compute FPFH and match in feature space.

    Every downsampled source point is matched to its nearest target descriptor (source -> target, the
    3DMatch / DGR protocol; exhaustive search, :func:`match_features`); ``mutual`` keeps only
    mutual nearest neighbours.

    Args:
        source_cloud: float [Ns, 3], metres, Ns >= 1.
        target_cloud: float [Nt, 3], metres, Nt >= 1.
        voxel_size: v in metres, > 0 (normals at 2v, FPFH at 5v).
        mutual: keep only mutual nearest neighbours.
        device: where the descriptor search runs (``"cpu"``, ``"cuda"``; None reads ``HDCONV_DEVICE``).

    Returns:
        ``Matches``; see its attributes for the two index conventions.

    The two clouds are described one after the other: Open3D's legacy ``compute_fpfh_feature`` holds the GIL
    (a sleeping Python thread ran 6 of ~7,500 ticks during three calls), so two threads would only take turns;
    Open3D parallelises each cloud's normals and FPFH with OpenMP over the available cores instead.

    Raises:
        ValueError: if a cloud is not [N, 3], is empty or not finite, or ``voxel_size`` is not positive or too
            small for the clouds' extent.
    """
    source_cloud = checks.array(source_cloud, "source_cloud", columns=3, min_rows=1)
    target_cloud = checks.array(target_cloud, "target_cloud", columns=3, min_rows=1)
    return match_checked(source_cloud, target_cloud, voxel_size, mutual, device=device)


def match_checked(source_cloud: np.ndarray, target_cloud: np.ndarray, voxel_size: float, mutual: bool = False, *,
                  device: str | None = None) -> Matches:
    """:func:`match_pointclouds` of clouds already checked (float64 [N, 3], finite, N >= 1: e.g. by the service's
    route): the trusted internal path, the clouds are not checked again (``voxel_size`` is)."""
    voxel = positive(voxel_size, "voxel_size")
    start = time.perf_counter()
    source_down, source_rep = _voxel_downsample(source_cloud, voxel, True)
    target_down, target_rep = _voxel_downsample(target_cloud, voxel, True)
    downsampled = time.perf_counter()
    source_features, source_normals = _fpfh(source_down, voxel, "centroid", True)
    target_features, target_normals = _fpfh(target_down, voxel, "centroid", True)
    described = time.perf_counter()
    pairs = match_features(source_features, target_features, mutual=mutual, device=device)
    matched = time.perf_counter()
    return Matches(
        source_points=source_down[pairs[:, 0]],
        target_points=target_down[pairs[:, 1]],
        source_index=source_rep[pairs[:, 0]],
        target_index=target_rep[pairs[:, 1]],
        source_voxel_index=pairs[:, 0].copy(),
        target_voxel_index=pairs[:, 1].copy(),
        source_downsampled=source_down,
        target_downsampled=target_down,
        timing_ms={
            "downsample": 1e3 * (downsampled - start),
            "features": 1e3 * (described - downsampled),
            "matching": 1e3 * (matched - described),
        },
        source_normals=source_normals,
        target_normals=target_normals,
    )

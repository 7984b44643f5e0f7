"""Ground-truth labels of putative correspondences: rigid (scan pairs) and epipolar (image pairs).

- registration: correspondence (x, x') is an inlier when ``||T x - x'|| < 2 v`` (v the voxel size, metres); the
  overlap of two scans is the fraction of source points with a target point within the same radius;
- essential: a match is an inlier when its squared symmetric epipolar distance under ``E = [t]_x R`` is below
  ``GT_INLIER_THRESHOLD`` = 1e-4 in normalized coordinates (seed paper, Eq. 3); synthetic pairs also get the pixel
  reprojection error through the rendered depth.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from hdcore.data.cameras import Camera
from hdcore.geometry.epipolar import (
    GT_INLIER_THRESHOLD,
    essential_from_pose,
    normalize_points,
    symmetric_epipolar_distance,
)
from hdcore.geometry.rigid import apply_transform

__all__ = ["INLIER_VOXELS", "correspondence_labels", "epipolar_labels", "overlap_fraction", "reprojection_error"]

INLIER_VOXELS = 2.0  # a correspondence is an inlier when ||T x - x'|| < 2 v (issue 5)


def correspondence_labels(
    T_target_source: np.ndarray, source: np.ndarray, target: np.ndarray, voxel_size: float
) -> np.ndarray:
    """bool [N]: ``||T x_i - x'_i|| < 2 v`` for source rows x_i, target rows x'_i (float [N, 3], metres)."""
    residual = np.linalg.norm(apply_transform(T_target_source, source) - target, axis=1)
    return residual < INLIER_VOXELS * float(voxel_size)


def overlap_fraction(source: np.ndarray, target: np.ndarray, T: np.ndarray, voxel: float) -> float:
    """Fraction of source points [Ns, 3] with a target point [Nt, 3] within 2 voxels under ``T`` (0 if empty)."""
    if len(source) == 0 or len(target) == 0:
        return 0.0
    distance, _ = cKDTree(target).query(
        apply_transform(T, source), k=1, distance_upper_bound=INLIER_VOXELS * voxel
    )
    return float(np.mean(np.isfinite(distance)))


def epipolar_labels(
    points1: np.ndarray,
    points2: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    dist1: np.ndarray | None = None,
    dist2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Normalized coordinates, epipolar distances and labels of pixel matches.

    Args:
        points1, points2: float [N, 2] pixel coordinates (raw, possibly distorted images).
        K1, K2: float [3, 3] intrinsics; dist1, dist2: OpenCV distortion coefficients or None.
        R, t: relative pose, ``x_cam2 = R @ x_cam1 + t``.

    Returns:
        ``(x1, x2, distance, labels)``: float64 [N, 2] twice (undistorted, ``K^-1`` applied), the squared symmetric
        epipolar distance float64 [N] under ``E = [t]_x R``, and ``distance < GT_INLIER_THRESHOLD`` bool [N].
    """
    x1 = normalize_points(points1, K1, dist1, name="points1", k_name="K1")
    x2 = normalize_points(points2, K2, dist2, name="points2", k_name="K2")
    distance = symmetric_epipolar_distance(x1, x2, essential_from_pose(R, t))
    return x1, x2, distance, distance < GT_INLIER_THRESHOLD


def reprojection_error(
    camera1: Camera,
    camera2: Camera,
    depth1: np.ndarray,
    depth2: np.ndarray,
    points1: np.ndarray,
    points2: np.ndarray,
) -> np.ndarray:
    """Pixel distance float32 [N] of ``points2`` from the true image of ``points1`` through the rendered depth.

    ``depth1``, ``depth2``: float [H, W] z-depth of the two views (inf on the sky); the error is inf where point 1 is
    on the sky, leaves image 2 or is occluded in view 2.
    """
    col = np.clip(np.round(points1[:, 0]).astype(int), 0, camera1.width - 1)
    row = np.clip(np.round(points1[:, 1]).astype(int), 0, camera1.height - 1)
    depth = depth1[row, col]
    rays = np.concatenate([points1, np.ones((len(points1), 1))], 1) @ np.linalg.inv(camera1.K).T
    world = camera1.center + (np.where(np.isfinite(depth), depth, 0)[:, None] * rays) @ camera1.R_cw
    cam = world @ camera2.R_cw.T + camera2.t_cw
    with np.errstate(divide="ignore", invalid="ignore"):
        projected = cam @ camera2.K.T
        uv = projected[:, :2] / projected[:, 2:3]
    error = np.linalg.norm(uv - points2, axis=1)
    inside = (cam[:, 2] > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < camera2.width - 0.5) & (uv[:, 1] > -0.5) & (
        uv[:, 1] < camera2.height - 0.5)
    c2 = np.clip(np.round(np.nan_to_num(uv[:, 0])).astype(int), 0, camera2.width - 1)
    r2 = np.clip(np.round(np.nan_to_num(uv[:, 1])).astype(int), 0, camera2.height - 1)
    visible = inside & np.isfinite(depth) & (depth2[r2, c2] > cam[:, 2] * 0.97 - 0.05)
    return np.where(visible, error, np.inf).astype(np.float32)

"""Two-view epipolar geometry on normalized image coordinates.

Conventions (``../shared/DESIGN.md``): the relative pose maps camera-1 coordinates to camera-2 coordinates,
``x_cam2 = R @ x_cam1 + t``; the essential matrix is ``E = [t]_x R`` so that ``u2^T E u1 = 0`` for normalized
homogeneous coordinates ``u = K^-1 [x, y, 1]^T`` (pixels: ``x`` right, ``y`` down, origin at the centre of the
top-left pixel, which is also OpenCV's keypoint convention). Returned translations have unit norm.

All functions take and return numpy arrays (float64 unless stated) and raise ``ValueError`` naming the argument
for unusable input.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from hdcore.geometry import checks
from hdcore.geometry.errors import rotation_error_deg, translation_angle_deg

__all__ = [
    "GT_INLIER_THRESHOLD",
    "essential_from_pose",
    "normalize_checked",
    "normalize_points",
    "pose_auc",
    "pose_errors",
    "pose_map",
    "recover_pose",
    "sampson_distance",
    "sampson_distances",
    "symmetric_epipolar_distance",
    "validate_intrinsics",
    "weighted_eight_point",
]

# The intrinsics check lives in hdcore.geometry.checks; this name is the public one users and the service know.
validate_intrinsics = checks.intrinsics

GT_INLIER_THRESHOLD = 1e-4  # squared symmetric epipolar distance (normalized units^2) of a ground-truth inlier

# Undistortion iterates to convergence: OpenCV's default of 5 fixed iterations leaves pixel-level errors near the
# corners for strong radial distortion such as the TUM fr1 camera (k3 = 1.16).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


def _as_point_pair(x1, x2) -> tuple[np.ndarray, np.ndarray]:
    x1, x2 = checks.array(x1, "x1", columns=2), checks.array(x2, "x2", columns=2)
    checks.pair(x1, x2, "x1", "x2")
    return x1, x2


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, np.ones((len(points), 1))], axis=1)


def _skew(vector: np.ndarray) -> np.ndarray:
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def essential_from_pose(R, t) -> np.ndarray:
    """Essential matrix of a relative pose, ``E = [t]_x R``.

    Args:
        R: rotation [3, 3], camera 1 to camera 2 (``x_cam2 = R @ x_cam1 + t``).
        t: translation [3] (any scale; E scales with it).

    Returns:
        float64 [3, 3] with ``u2^T E u1 = 0`` for normalized homogeneous coordinates of one 3D point.
    """
    rotation = checks.rotation(R, "R")
    translation = checks.matrix(t, "t", (3,))
    return _skew(translation) @ rotation


def symmetric_epipolar_distance(x1, x2, E) -> np.ndarray:
    """Squared symmetric epipolar distance (seed paper, Eq. 3).

    ``d = (u2^T E u1)^2 * (1 / ((E u1)_1^2 + (E u1)_2^2) + 1 / ((E^T u2)_1^2 + (E^T u2)_2^2))``, the formula of
    ``../shared/data/real/README.md``: the sum of the squared distances of each point to the other's epipolar
    line. Ground-truth inliers have ``d < GT_INLIER_THRESHOLD`` (1e-4).

    Args:
        x1: normalized coordinates [N, 2] in image 1 (``K1^-1`` applied, undistorted).
        x2: normalized coordinates [N, 2] in image 2.
        E: essential matrix [3, 3].

    Returns:
        float64 [N], in normalized units squared; ``inf`` where an epipolar line is degenerate (a point at the
        epipole) and the residual is nonzero, 0 where both vanish.
    """
    x1, x2 = _as_point_pair(x1, x2)
    essential = checks.matrix(E, "E", (3, 3))
    u1, u2 = _homogeneous(x1), _homogeneous(x2)
    lines2 = u1 @ essential.T  # E u1: epipolar lines in image 2
    lines1 = u2 @ essential  # E^T u2: epipolar lines in image 1
    residual = np.sum(u2 * lines2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = residual**2 * (
            1.0 / (lines2[:, 0] ** 2 + lines2[:, 1] ** 2) + 1.0 / (lines1[:, 0] ** 2 + lines1[:, 1] ** 2)
        )
    return np.where(residual == 0, 0.0, distance)


def sampson_distance(x1, x2, E) -> np.ndarray:
    """Squared Sampson distance, the first-order geometric error of each match under ``E``.

    ``d = (u2^T E u1)^2 / ((E u1)_1^2 + (E u1)_2^2 + (E^T u2)_1^2 + (E^T u2)_2^2)`` (Hartley & Zisserman, Eq.
    11.9; OpenCV's ``cv2.sampsonDistance``): what RANSAC / MAGSAC / PoseLib thresholds in this package compare
    with ``threshold^2``. Invariant to the scale and sign of ``E``.

    Args:
        x1: normalized coordinates [N, 2] in image 1.
        x2: normalized coordinates [N, 2] in image 2.
        E: essential matrix [3, 3].

    Returns:
        float64 [N], in normalized units squared; 0 where the residual vanishes.
    """
    x1, x2 = _as_point_pair(x1, x2)
    return sampson_distances(x1, x2, checks.matrix(E, "E", (3, 3))[None])[0]


def sampson_distances(x1: np.ndarray, x2: np.ndarray, essentials: np.ndarray) -> np.ndarray:
    """``sampson_distance`` of N matches under M essential matrices at once, unchecked (inner loops).

    Args:
        x1, x2: float64 [N, 2] normalized coordinates (finite, not validated).
        essentials: float64 [M, 3, 3].

    Returns:
        float64 [M, N].
    """
    if len(essentials) == 1:
        # The estimators' inner loops score one E at a time: plain 2-D products on the coordinates, with E's last
        # column (row) added, take half the time of the homogeneous einsums below.
        E = essentials[0]
        lines2 = x1 @ E[:, :2].T + E[:, 2]  # E u1 [N, 3]
        lines1 = x2 @ E[:2, :2] + E[2, :2]  # (E^T u2)[:2] [N, 2]
        residual = (x2[:, 0] * lines2[:, 0] + x2[:, 1] * lines2[:, 1] + lines2[:, 2])[None]  # u2^T E u1
        norm = (lines2[:, 0] ** 2 + lines2[:, 1] ** 2 + lines1[:, 0] ** 2 + lines1[:, 1] ** 2)[None]
        return np.where(residual == 0, 0.0, residual**2 / np.maximum(norm, 1e-300))
    u1, u2 = _homogeneous(x1), _homogeneous(x2)
    lines2 = np.einsum("mij,nj->mni", essentials, u1)  # E u1: epipolar lines in image 2
    lines1 = np.einsum("mji,nj->mni", essentials, u2)  # E^T u2: epipolar lines in image 1
    residual = np.einsum("ni,mni->mn", u2, lines2)
    norm = lines2[..., 0] ** 2 + lines2[..., 1] ** 2 + lines1[..., 0] ** 2 + lines1[..., 1] ** 2
    return np.where(residual == 0, 0.0, residual**2 / np.maximum(norm, 1e-300))


def normalize_points(points_px, K, dist=None, *, name: str = "points_px", k_name: str = "K") -> np.ndarray:
    """Pixel coordinates to normalized image coordinates, ``K^-1 [x, y, 1]^T`` after undistortion.

    Args:
        points_px: float [N, 2] pixel coordinates (x right, y down, origin at the top-left pixel's centre).
        K: 3x3 intrinsics in pixels.
        dist: optional OpenCV distortion coefficients ``[k1, k2, p1, p2[, k3[, ...]]]`` (4, 5, 8, 12 or 14
            values) of the raw image; when given, the points are undistorted with ``cv2.undistortPoints``
            (iterated to convergence).
        name, k_name: argument names used in error messages.

    Returns:
        float64 [N, 2] normalized coordinates (dimensionless, ``z = 1`` plane of the camera).
    """
    points = checks.array(points_px, name, columns=2)
    matrix = checks.intrinsics(K, k_name)
    coefficients = None if dist is None else checks.distortion(dist, "dist" if k_name == "K" else f"dist{k_name[1:]}")
    return normalize_checked(points, matrix, coefficients)


def normalize_checked(points: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """:func:`normalize_points` of arrays already checked (``checks.array``, ``checks.intrinsics``,
    ``checks.distortion``): the trusted internal path, nothing is checked again.

    Args:
        points: float64 [N, 2] pixels.
        K: float64 [3, 3] non-singular intrinsics.
        dist: float64 [4 | 5 | 8 | 12 | 14] OpenCV distortion coefficients, or None.

    Returns:
        float64 [N, 2] normalized coordinates.
    """
    if dist is not None:
        if len(points) == 0:
            return np.zeros((0, 2))
        undistorted = cv2.undistortPoints(points.reshape(-1, 1, 2), K, dist, criteria=_UNDISTORT_CRITERIA)
        return undistorted.reshape(-1, 2).astype(np.float64)
    rays = _homogeneous(points) @ np.linalg.inv(K).T
    return rays[:, :2] / rays[:, 2:3]


def _hartley_transform(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Similarity moving the weighted centroid to 0 and the weighted mean distance to sqrt(2)."""
    total = weights.sum()
    centroid = (weights[:, None] * points).sum(axis=0) / total
    mean_distance = (weights * np.linalg.norm(points - centroid, axis=1)).sum() / total
    scale = np.sqrt(2.0) / max(mean_distance, 1e-12)
    return np.array([[scale, 0.0, -scale * centroid[0]], [0.0, scale, -scale * centroid[1]], [0.0, 0.0, 1.0]])


def weighted_eight_point(x1, x2, weights) -> np.ndarray:
    """Weighted eight-point algorithm (Hartley normalization, Yi et al. 2018's weighted DLT).

    Minimizes ``sum_i w_i (u2_i^T E u1_i)^2`` over ``||E||_F = 1`` in Hartley-normalized coordinates (the
    eigenvector of ``A^T diag(w) A`` with the smallest eigenvalue), undoes the normalization, then projects onto
    the essential manifold (singular values ``(1, 1, 0)``).

    Args:
        x1: normalized coordinates [N, 2] in image 1.
        x2: normalized coordinates [N, 2] in image 2.
        weights: non-negative float [N], e.g. inlier probabilities; zero-weight rows have no influence at all.

    Returns:
        float64 [3, 3] essential matrix with singular values (1, 1, 0), up to sign.

    Raises:
        ValueError: on bad shapes, negative or non-finite weights, or fewer than 8 positive weights.
    """
    x1, x2 = _as_point_pair(x1, x2)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(x1),):
        raise ValueError(f"weights must have shape [{len(x1)}], got {list(w.shape)}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and non-negative")
    keep = w > 0
    if keep.sum() < 8:
        raise ValueError(f"weights: need at least 8 positive weights, got {int(keep.sum())}")
    x1, x2, w = x1[keep], x2[keep], w[keep]
    T1, T2 = _hartley_transform(x1, w), _hartley_transform(x2, w)
    u1 = _homogeneous(x1) @ T1.T
    u2 = _homogeneous(x2) @ T2.T
    # Row i of A is kron(u2_i, u1_i), so that A @ vec(E) (row-major) = u2_i^T E u1_i.
    design = (u2[:, :, None] * u1[:, None, :]).reshape(-1, 9)
    _, eigenvectors = np.linalg.eigh(design.T @ (w[:, None] * design))
    essential = T2.T @ eigenvectors[:, 0].reshape(3, 3) @ T1
    U, _, Vt = np.linalg.svd(essential)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def recover_pose(E, x1, x2, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose from an essential matrix by the cheirality test (``cv2.recoverPose``, identity K).

    Of the four ``(R, t)`` decompositions of ``E``, returns the one that puts most points in front of both
    cameras.

    Args:
        E: essential matrix [3, 3] (``u2^T E u1 = 0``).
        x1: normalized coordinates [N, 2] in image 1.
        x2: normalized coordinates [N, 2] in image 2.
        mask: optional bool [N]; only these points vote (e.g. the estimator's inliers).

    Returns:
        ``(R, t)``: float64 rotation [3, 3] and unit translation [3], ``x_cam2 = R @ x_cam1 + t`` (up to scale).
    """
    essential = checks.matrix(E, "E", (3, 3))
    x1, x2 = _as_point_pair(x1, x2)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (len(x1),):
            raise ValueError(f"mask must have shape [{len(x1)}], got {list(mask.shape)}")
        x1, x2 = x1[mask], x2[mask]
    if len(x1) == 0:
        raise ValueError("x1: need at least one point to choose among the pose decompositions")
    _, R, t, _ = cv2.recoverPose(essential, x1, x2, np.eye(3))
    t = t.ravel()
    return R.astype(np.float64), (t / np.linalg.norm(t)).astype(np.float64)


def pose_errors(R, t, R_gt, t_gt) -> tuple[float, float]:
    """Rotation error and translation-direction error of a two-view pose, in degrees.

    Args:
        R, t: estimated rotation [3, 3] and translation [3] (any scale).
        R_gt, t_gt: ground truth, same convention (``x_cam2 = R @ x_cam1 + t``).

    Returns:
        ``(rotation_error_deg, translation_error_deg)``: ``acos((trace(R_gt^T R) - 1) / 2)`` and the sign-agnostic
        angle between ``t`` and ``t_gt`` (``hdcore.geometry.errors``).
    """
    R = checks.matrix(R, "R", (3, 3))
    R_gt = checks.matrix(R_gt, "R_gt", (3, 3))
    t = checks.matrix(t, "t", (3,))
    t_gt = checks.matrix(t_gt, "t_gt", (3,))
    return float(rotation_error_deg(R, R_gt)), float(translation_angle_deg(t, t_gt))


def pose_auc(max_errors_deg: Sequence[float] | np.ndarray, thresholds: Sequence[float] = (5, 10, 20)) -> dict:
    """Pose AUC (SuperGlue, LightGlue; their ``pose_auc``): area under the recall-vs-error curve up to T, over T.

    With the per-pair errors ``e = max(rotation error, translation-direction error)`` sorted, the curve joins
    ``(0, 0)``, ``(e_1, 1/P)``, ``(e_2, 2/P)``, ... linearly (trapezoids) and stays flat from the last error below
    ``T`` to ``T``; ``AUC@T`` is its area over ``[0, T]`` divided by ``T``. A pair without an estimate (inf or
    NaN) never counts as recalled.

    Args:
        max_errors_deg: float [P] per-pair errors in degrees.
        thresholds: thresholds in degrees, > 0.

    Returns:
        ``{threshold: AUC}`` with values in [0, 1] (keys as given, ints where integral).
    """
    errors = np.asarray(max_errors_deg, dtype=np.float64).ravel()
    if errors.size == 0:
        raise ValueError("max_errors_deg must contain at least one pair")
    errors = np.sort(np.where(np.isnan(errors), np.inf, errors))
    recall = np.arange(1, len(errors) + 1) / len(errors)
    errors, recall = np.concatenate([[0.0], errors]), np.concatenate([[0.0], recall])
    result = {}
    for threshold in thresholds:
        if not threshold > 0:
            raise ValueError(f"thresholds must be > 0, got {threshold}")
        last = int(np.searchsorted(errors, threshold))  # errors[:last] < threshold
        curve_recall = np.concatenate([recall[:last], [recall[last - 1]]])
        curve_error = np.concatenate([errors[:last], [threshold]])
        area = float(np.sum(np.diff(curve_error) * (curve_recall[1:] + curve_recall[:-1]) / 2))
        key = int(threshold) if float(threshold).is_integer() else float(threshold)
        result[key] = area / threshold
    return result


def pose_map(
    max_errors_deg: Sequence[float] | np.ndarray,
    thresholds: Sequence[int] = (5, 10, 20),
    bin_width_deg: int = 5,
) -> dict[int, float]:
    """YFCC-style pose mAP (Yi et al. 2018, OANet): mean of cumulative accuracies over 5-degree bins.

    ``mAP@T = mean_{b in (w, 2w, ..., T)} fraction(e < b)`` with ``e = max(rotation error, translation-direction
    error)`` per pair, so mAP@5 = frac(e < 5), mAP@10 = mean(frac(e < 5), frac(e < 10)), mAP@20 averages the
    fractions under 5, 10, 15 and 20 degrees.

    Args:
        max_errors_deg: float [P] per-pair errors in degrees; NaN or inf (no estimate) counts as a failure.
        thresholds: integer thresholds in degrees, each a multiple of ``bin_width_deg``.
        bin_width_deg: bin width in degrees.

    Returns:
        ``{threshold: mAP}`` with values in [0, 1].
    """
    errors = np.asarray(max_errors_deg, dtype=np.float64).ravel()
    if errors.size == 0:
        raise ValueError("max_errors_deg must contain at least one pair")
    if bin_width_deg <= 0:
        raise ValueError(f"bin_width_deg must be > 0, got {bin_width_deg}")
    errors = np.where(np.isnan(errors), np.inf, errors)
    result = {}
    for threshold in thresholds:
        if threshold <= 0 or threshold % bin_width_deg != 0:
            raise ValueError(f"thresholds must be positive multiples of {bin_width_deg}, got {threshold}")
        edges = np.arange(bin_width_deg, threshold + bin_width_deg, bin_width_deg)
        result[int(threshold)] = float(np.mean([(errors < edge).mean() for edge in edges]))
    return result

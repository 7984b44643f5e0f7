"""Pose errors and the registration success criterion (DESIGN.md, "Conventions").

All functions take numpy arrays (or anything ``np.asarray`` accepts) in float64 arithmetic and accept
a leading batch of poses: a single pose gives a Python float / bool, a batch ``[B, ...]`` gives an array.
"""

from __future__ import annotations

import numpy as np

from hdcore.tasks import RRE_MAX_DEG, RTE_MAX

__all__ = [
    "RRE_MAX_DEG",
    "RTE_MAX",
    "registration_success",
    "rotation_error_deg",
    "translation_angle_deg",
    "translation_error",
]



def _as_array(value, name: str, tail: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim < len(tail) or array.shape[array.ndim - len(tail) :] != tail:
        raise ValueError(f"{name} must have shape [..., {', '.join(map(str, tail))}], got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf")
    return array


def _scalar_or_array(values: np.ndarray):
    return float(values) if values.ndim == 0 else values


def rotation_error_deg(R, R_gt):
    """Geodesic rotation error ``acos(clip((trace(R_gt^T R) - 1) / 2, -1, 1))`` in degrees.

    Args:
        R: estimated rotation, float [3, 3] or [B, 3, 3].
        R_gt: ground-truth rotation, same shape as ``R`` (or broadcastable to it).

    Returns:
        The angle in [0, 180] degrees of the rotation ``R_gt^T R``: a float for one pose, float64 [B]
        for a batch.

    Raises:
        ValueError: if an argument is not [..., 3, 3] or holds NaN / inf.
    """
    R = _as_array(R, "R", (3, 3))
    R_gt = _as_array(R_gt, "R_gt", (3, 3))
    # trace(A^T B) = sum_ij A_ij B_ij, without forming the product.
    trace = np.einsum("...ij,...ij->...", R_gt, R)
    return _scalar_or_array(np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))))


def translation_error(t, t_gt):
    """Euclidean translation error ``||t - t_gt||`` (registration, metres).

    Args:
        t: estimated translation, float [3] or [B, 3], metres.
        t_gt: ground-truth translation, same shape (or broadcastable), metres.

    Returns:
        The distance in metres: a float for one pose, float64 [B] for a batch.

    Raises:
        ValueError: if an argument is not [..., 3] or holds NaN / inf.
    """
    t = _as_array(t, "t", (3,))
    t_gt = _as_array(t_gt, "t_gt", (3,))
    return _scalar_or_array(np.linalg.norm(t - t_gt, axis=-1))


def translation_angle_deg(t, t_gt):
    """Sign-agnostic angle between two translation directions (two-view), in degrees.

    Two-view translations are known up to scale and sign, so the error is
    ``acos(|t . t_gt| / (||t|| ||t_gt||))``, in [0, 90] degrees.

    Args:
        t: estimated translation, float [3] or [B, 3], any non-zero norm.
        t_gt: ground-truth translation, same shape (or broadcastable), any non-zero norm.

    Returns:
        The angle in degrees: a float for one pose, float64 [B] for a batch.

    Raises:
        ValueError: if an argument is not [..., 3], holds NaN / inf or has zero norm.
    """
    t = _as_array(t, "t", (3,))
    t_gt = _as_array(t_gt, "t_gt", (3,))
    norm, norm_gt = np.linalg.norm(t, axis=-1), np.linalg.norm(t_gt, axis=-1)
    if np.any(norm == 0.0):
        raise ValueError("t must have a non-zero norm")
    if np.any(norm_gt == 0.0):
        raise ValueError("t_gt must have a non-zero norm")
    cosine = np.abs(np.sum(t * t_gt, axis=-1)) / (norm * norm_gt)
    return _scalar_or_array(np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0))))


def registration_success(T, T_gt, rre_max: float = RRE_MAX_DEG, rte_max: float = RTE_MAX) -> bool:
    """3DMatch success: rotation error < ``rre_max`` degrees and translation error < ``rte_max``.

    Args:
        T: estimated ``T_target_source``, float [4, 4] (``x_target = R x_source + t``, metres), or
            None when no transform was estimated (counted as a failure).
        T_gt: ground-truth ``T_target_source``, float [4, 4].
        rre_max: rotation-error bound in degrees (15 for 3DMatch), > 0.
        rte_max: translation-error bound in metres (0.30 for rooms; callers pass their own for other
            scales), > 0.

    Returns:
        True when both errors are strictly below their bounds.

    Raises:
        ValueError: if ``T`` / ``T_gt`` are not 4x4 or not finite, or a bound is not positive.
    """
    if not (np.isfinite(rre_max) and rre_max > 0):
        raise ValueError(f"rre_max must be a positive number of degrees, got {rre_max}")
    if not (np.isfinite(rte_max) and rte_max > 0):
        raise ValueError(f"rte_max must be a positive distance, got {rte_max}")
    T_gt = _as_array(T_gt, "T_gt", (4, 4))
    if T_gt.ndim != 2:
        raise ValueError(f"T_gt must be a single [4, 4] transform, got {T_gt.shape}")
    if T is None:
        return False
    T = _as_array(T, "T", (4, 4))
    if T.ndim != 2:
        raise ValueError(f"T must be a single [4, 4] transform, got {T.shape}")
    rre = rotation_error_deg(T[:3, :3], T_gt[:3, :3])
    rte = translation_error(T[:3, 3], T_gt[:3, 3])
    return bool(rre < rre_max and rte < rte_max)

"""Rigid transforms: closed-form weighted Procrustes, its robust (GNC-TLS) refinement, a vectorised 3-point RANSAC
and small helpers.

Convention (DESIGN.md): a 4x4 row-major ``T_target_source`` maps ``x_target = R @ x_source + t``, metres.
All functions are plain numpy, float64, and never modify their inputs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .checks import points3 as _points
from .checks import transform4 as _transform

__all__ = [
    "DEGENERATE_RATIO",
    "apply_transform",
    "degenerate_support",
    "invert_transform",
    "make_transform",
    "random_rotation",
    "random_transform",
    "robust_procrustes",
    "robust_procrustes_batch",
    "weighted_procrustes",
    "weighted_procrustes_batch",
]

DEGENERATE_RATIO = 1e-3  # second / first singular value of the support below this: collinear support


def degenerate_support(points: np.ndarray, weights: np.ndarray) -> bool:
    """True when the weighted points do not span a plane (a rotation fitted to them is then not determined).

    Args:
        points: float64 [N, 3], N >= 1, already validated.
        weights: non-negative float [N] with a positive sum.

    Returns:
        Whether the second singular value of the weighted, centred points is below :data:`DEGENERATE_RATIO` times
        the first (or the first is zero).
    """
    w = weights / weights.sum()
    centred = (points - w @ points) * np.sqrt(w)[:, None]
    singular = np.linalg.svd(centred, compute_uv=False)
    return bool(singular[0] == 0.0 or singular[1] / singular[0] < DEGENERATE_RATIO)


def weighted_procrustes(source, target, weights=None) -> np.ndarray:
    """Closed-form weighted least-squares rigid transform (Kabsch / Umeyama without scale).

    Minimizes ``sum_i w_i ||R x_i + t - y_i||^2`` over rotations R in SO(3) and translations t:
    with weighted centroids ``mu_x, mu_y`` and ``H = sum_i w_i (x_i - mu_x)(y_i - mu_y)^T = U S V^T``,
    ``R = V diag(1, 1, det(V U^T)) U^T`` (the diagonal fixes reflections) and ``t = mu_y - R mu_x``.
    Computed in float64 with an SVD. The rotation is unique when the weighted points span at least
    a plane; for collinear input one valid minimizer is returned.

    Args:
        source: points x_i in the source frame, float [N, 3], metres, N >= 1.
        target: corresponding points y_i in the target frame, float [N, 3], metres.
        weights: non-negative float [N] (e.g. inlier probabilities); None means all ones. Only the
            relative weights matter; zero-weight rows do not influence the result.

    Returns:
        ``T_target_source``, float64 [4, 4], with ``x_target = R x_source + t``.

    Raises:
        ValueError: on shape mismatch, NaN / inf, negative weights or a zero weight sum.
    """
    source = _points(source, "source")
    target = _points(target, "target")
    if source.shape != target.shape:
        raise ValueError(f"source and target must have the same shape, got {source.shape} and {target.shape}")
    if len(source) == 0:
        raise ValueError("source must hold at least one point")
    if weights is None:
        weights = np.ones(len(source))
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (len(source),):
        raise ValueError(f"weights must have shape [{len(source)}], got {weights.shape}")
    if not np.all(np.isfinite(weights)):
        raise ValueError("weights contains NaN or inf")
    if np.any(weights < 0):
        raise ValueError("weights must be non-negative")
    if not weights.sum() > 0:
        raise ValueError("weights must have a positive sum")
    return _procrustes(source, target, weights)


def _procrustes(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """:func:`weighted_procrustes` on validated float64 input with a positive weight sum."""
    w = weights / weights.sum()
    mu_source = w @ source
    mu_target = w @ target
    H = (source - mu_source).T @ ((target - mu_target) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    # det(V U^T) = -1 means the best orthogonal matrix is a reflection: flip the axis of the smallest
    # singular value instead (Umeyama 1991, Eq. 39).
    d = -1.0 if np.linalg.det(Vt.T @ U.T) < 0 else 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return make_transform(R, mu_target - R @ mu_source)


def robust_procrustes(source, target, weights, inlier_distance: float, *, mu_factor: float = 2.0,
                      max_iterations: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Procrustes refined by graduated non-convexity with a truncated least-squares loss (GNC-TLS).

    Minimizes ``sum_i w_i min(||R x_i + t - y_i||^2, c^2)`` (Yang, Antonante, Tzoumas, Carlone, "Graduated
    Non-Convexity for Robust Spatial Perception", RA-L 2020): start from the weighted least-squares solution,
    where the surrogate loss is convex, and tighten it by ``mu *= mu_factor`` per iteration; each iteration is
    one closed-form :func:`weighted_procrustes` with weights ``w_i * u_i``, where u_i in [0, 1] is the TLS weight
    of correspondence i at the current residual. Needs no initial guess and no sampling, so it is
    deterministic and costs ~20 SVDs of 3x3 matrices; it tolerates far more outliers than plain weighted
    Procrustes, whose least-squares fit every outlier pulls on (on our synthetic scans with the network's
    weights: 68 % successful registrations against 22 %). One item of :func:`robust_procrustes_batch`.

    Args:
        source: float [N, 3], metres, source frame.
        target: float [N, 3], metres, target frame; row i pairs with ``source[i]``.
        weights: non-negative float [N] with a positive sum: prior weights (the network's probabilities).
        inlier_distance: c in metres, > 0: residuals beyond it cost a constant (the inlier bound, 2 voxels).
        mu_factor: > 1, how fast the surrogate approaches TLS (Yang et al. use 1.4; 2 halves the iterations at
            the same success rate on our test scans).
        max_iterations: >= 1.

    Returns:
        ``(T_target_source float64 [4, 4], inlier bool [N])``: the transform and the correspondences within
        ``inlier_distance`` of it.

    Raises:
        ValueError: on shape mismatch, NaN / inf, negative weights, a zero weight sum or bad parameters.
    """
    return robust_procrustes_batch([source], [target], [weights], [inlier_distance], mu_factor=mu_factor,
                                   max_iterations=max_iterations)[0]


def weighted_procrustes_batch(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted Procrustes of B items at once, unchecked (the trusted path of :func:`robust_procrustes_batch` and
    ``geometry.ransac``): float64 source / target [B, N, 3], weights [B, N] with positive sums -> ``T_target_source``
    float64 [B, 4, 4], each the closed form of :func:`weighted_procrustes` (with Umeyama's reflection fix)."""
    w = (weights / weights.sum(axis=1, keepdims=True))[:, None, :]  # [B, 1, N]
    mu_source = np.matmul(w, source)  # [B, 1, 3]
    mu_target = np.matmul(w, target)
    # H = sum_i w_i (x_i - mu_x)(y_i - mu_y)^T = X^T diag(w) Y - mu_x mu_y^T (batched BLAS, no [B, N, 3] temporaries)
    H = np.matmul(np.swapaxes(source, 1, 2) * w, target) - np.swapaxes(mu_source, 1, 2) * mu_target
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    # Reflection fix per item (Umeyama 1991, Eq. 39), as in _procrustes.
    V = V.copy()
    V[:, :, 2] *= np.where(np.linalg.det(V @ Ut) < 0, -1.0, 1.0)[:, None]
    R = V @ Ut
    T = np.zeros((len(w), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = mu_target[:, 0] - np.matmul(mu_source, np.swapaxes(R, 1, 2))[:, 0]
    T[:, 3, 3] = 1.0
    return T


def robust_procrustes_batch(sources, targets, weights, inlier_distances, *, mu_factor: float = 2.0,
                            max_iterations: int = 100) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`robust_procrustes` of B independent items at once, vectorised over the batch.

    The items are padded to the longest one (padding rows get zero weight and never enter a fit or a stopping
    test); every item keeps its own GNC schedule (mu, convergence), so item b's result equals
    ``robust_procrustes(sources[b], targets[b], weights[b], inlier_distances[b])`` up to rounding. One batched
    SVD of B 3x3 matrices per GNC step replaces B separate Python loops (the service's estimator stage runs
    the items of one network batch through it).

    Args:
        sources, targets: sequences of B float [N_b, 3] arrays, metres (row i of both pair up).
        weights: B non-negative float [N_b] arrays, each with a positive sum.
        inlier_distances: B distances c_b > 0, metres.
        mu_factor: > 1. max_iterations: >= 1 (per item).

    Returns:
        B tuples ``(T_target_source float64 [4, 4], inlier bool [N_b])``.

    Raises:
        ValueError: on a malformed item (naming its index), or bad parameters.
    """
    if not (len(sources) == len(targets) == len(weights) == len(inlier_distances)):
        raise ValueError("sources, targets, weights and inlier_distances must have the same length")
    if not mu_factor > 1:
        raise ValueError(f"mu_factor must be > 1, got {mu_factor}")
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    batch = len(sources)
    if batch == 0:
        return []
    for b in range(batch):
        weighted_procrustes(sources[b], targets[b], weights[b])  # validates item b's arrays
        c = inlier_distances[b]
        if not (np.isfinite(c) and c > 0):
            raise ValueError(f"inlier_distance must be a positive distance in metres, got {c}")
    sizes = np.array([len(x) for x in sources])
    size = int(sizes.max())
    valid = np.arange(size)[None, :] < sizes[:, None]
    source = np.zeros((batch, size, 3))
    target = np.zeros((batch, size, 3))
    prior = np.zeros((batch, size))
    for b in range(batch):
        source[b, : sizes[b]] = np.asarray(sources[b], dtype=np.float64)
        target[b, : sizes[b]] = np.asarray(targets[b], dtype=np.float64)
        prior[b, : sizes[b]] = np.asarray(weights[b], dtype=np.float64)
    c2 = np.asarray(inlier_distances, dtype=np.float64)[:, None] ** 2

    def squared_residuals(T, rows):
        difference = np.matmul(source[rows], np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3] - target[rows]
        return np.einsum("bni,bni->bn", difference, difference)

    T = weighted_procrustes_batch(source, target, prior)
    r2 = squared_residuals(T, slice(None))
    largest = np.where(prior > 0, r2, -np.inf).max(axis=1, keepdims=True)
    # Items whose weighted correspondences all lie within c of the least-squares fit are done already.
    active = largest[:, 0] > c2[:, 0]
    mu = c2 / np.maximum(2.0 * largest - c2, 1e-300)  # surrogate convex on all residuals (Yang et al., Remark 5)
    for _ in range(int(max_iterations)):
        if not active.any():
            break
        inside, outside = mu / (mu + 1) * c2, (mu + 1) / mu * c2
        with np.errstate(over="ignore"):  # a zero residual gives inf, clipped to weight 1
            u = np.clip(np.sqrt(c2 * mu * (mu + 1) / np.maximum(r2, 1e-300)) - mu, 0.0, 1.0)
        u[r2 <= inside] = 1.0
        u[r2 >= outside] = 0.0
        w = u * prior
        rejected = ~(w.sum(axis=1) > 0)
        active &= ~rejected  # every correspondence rejected: keep the last transform
        if not active.any():
            break
        rows = np.flatnonzero(active)
        T[rows] = weighted_procrustes_batch(source[rows], target[rows], w[rows])
        r2[rows] = squared_residuals(T[rows], rows)
        binary = np.all((u == 0.0) | (u == 1.0) | ~valid, axis=1)
        active &= ~((mu[:, 0] > 1.0) & binary)  # weights binary: TLS reached
        mu = np.where(active[:, None], mu * mu_factor, mu)
    return [(T[b].copy(), r2[b, : sizes[b]] < c2[b, 0]) for b in range(batch)]


def make_transform(R, t) -> np.ndarray:
    """Stack a rotation float [3, 3] and a translation float [3] (metres) into a float64 [4, 4] transform."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R must have shape [3, 3], got {R.shape}")
    if t.shape != (3,):
        raise ValueError(f"t must have shape [3], got {t.shape}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid transform float [4, 4]: ``[R^T, -R^T t]`` (exact for rotations, no matrix inverse)."""
    T = _transform(T, "T")
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply_transform(T, points) -> np.ndarray:
    """Map points by a rigid transform: ``points @ R^T + t``.

    Args:
        T: ``T_target_source``, float [4, 4].
        points: float [N, 3] in the source frame, metres.

    Returns:
        float64 [N, 3] in the target frame.
    """
    T = _transform(T, "T")
    points = _points(points, "points")
    return points @ T[:3, :3].T + T[:3, 3]


def random_rotation(seed: int | np.random.Generator | None = None) -> np.ndarray:
    """A rotation drawn uniformly (Haar measure) from SO(3), float64 [3, 3].

    Args:
        seed: an int seed, a numpy Generator (advanced in place) or None (fresh entropy).
    """
    rng = np.random.default_rng(seed)
    return Rotation.random(random_state=rng).as_matrix()


def random_transform(
    seed: int | np.random.Generator | None = None, translation_range: float = 1.0
) -> np.ndarray:
    """A random rigid transform: uniform rotation and translation uniform in ``[-r, r]^3`` metres.

    Args:
        seed: an int seed, a numpy Generator (advanced in place) or None.
        translation_range: r >= 0, metres.

    Returns:
        float64 [4, 4].
    """
    if not (np.isfinite(translation_range) and translation_range >= 0):
        raise ValueError(f"translation_range must be a non-negative distance, got {translation_range}")
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    return make_transform(R, rng.uniform(-translation_range, translation_range, 3))

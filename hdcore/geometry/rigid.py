"""Rigid transforms: closed-form weighted Procrustes, its robust (GNC-TLS) refinement, a vectorised 3-point RANSAC
and small helpers.

Convention (DESIGN.md): a 4x4 row-major ``T_target_source`` maps ``x_target = R @ x_source + t``, metres.
All functions are plain numpy, float64, and never modify their inputs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .checks import points3 as _points
from .checks import transform4 as _transform

__all__ = [
    "DEGENERATE_RATIO",
    "EDGE_SIMILARITY",
    "MIN_POINTS_RANSAC",
    "RANSAC_CHUNK",
    "RANSAC_FINALISTS",
    "RANSAC_PROBES",
    "RANSAC_SAMPLE",
    "REFIT_ROUNDS",
    "apply_transform",
    "degenerate_support",
    "invert_transform",
    "make_transform",
    "random_rotation",
    "random_transform",
    "ransac_rigid",
    "refine_hypothesis",
    "refit_on_inliers",
    "robust_procrustes",
    "robust_procrustes_batch",
    "weighted_procrustes",
]

DEGENERATE_RATIO = 1e-3  # second / first singular value of the support below this: collinear support
RANSAC_SAMPLE = 3  # correspondences per hypothesis (the minimal sample of a rigid transform)
EDGE_SIMILARITY = 0.9  # edge-length checker (Open3D's): |d_src - d_tgt| < (1 - 0.9) max(d) for sampled pairs
MIN_POINTS_RANSAC = 3  # a rigid transform needs three non-collinear correspondences
REFIT_ROUNDS = 3  # least-squares refits of the RANSAC winner on its inliers
# Hypotheses drawn and checked in the first vectorised step of ransac_rigid; each further step draws 4x more (the
# early exit is tested between steps, so a high inlier ratio stops after a few hundred hypotheses and a low one
# costs a handful of numpy passes). _SCORE_BLOCK: the most hypothesis x correspondence residuals scored at once
# (bounds the temporaries to ~50 MB).
RANSAC_CHUNK = 512
_RANSAC_GROWTH = 4
# ransac_rigid scores a hypothesis as Open3D does, by the fraction of source points with a target point (any, not
# only its own correspondent) within the inlier distance, first on RANSAC_PROBES random source points, then the
# RANSAC_FINALISTS best on all of them.
RANSAC_PROBES = 256
RANSAC_FINALISTS = 8
_SCORE_BLOCK = 2_000_000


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


def _procrustes_batch(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Batched :func:`_procrustes`: float64 [B, N, 3] x2 and weights [B, N] (positive sums) -> [B, 4, 4]."""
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

    T = _procrustes_batch(source, target, prior)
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
        T[rows] = _procrustes_batch(source[rows], target[rows], w[rows])
        r2[rows] = squared_residuals(T[rows], rows)
        binary = np.all((u == 0.0) | (u == 1.0) | ~valid, axis=1)
        active &= ~((mu[:, 0] > 1.0) & binary)  # weights binary: TLS reached
        mu = np.where(active[:, None], mu * mu_factor, mu)
    return [(T[b].copy(), r2[b, : sizes[b]] < c2[b, 0]) for b in range(batch)]


def refit_on_inliers(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> np.ndarray:
    """Least-squares refit of a RANSAC hypothesis on its inliers (the LO-RANSAC / SAC-IA final step).

    Open3D returns the best 3-point hypothesis as is; refitting on every correspondence it explains
    removes most of the sampling noise. A refit that explains fewer correspondences is discarded.

    Args:
        source, target: float64 [N, 3], metres, paired by row.
        T: the hypothesis ``T_target_source`` float64 [4, 4].
        distance: inlier distance in metres.

    Returns:
        float64 [4, 4], ``T`` itself when no refit explains at least as many correspondences.
    """

    def inliers(transform):
        residual = np.linalg.norm(source @ transform[:3, :3].T + transform[:3, 3] - target, axis=1)
        return residual < distance

    best, support = T, inliers(T)
    for _ in range(REFIT_ROUNDS):
        if support.sum() < MIN_POINTS_RANSAC or degenerate_support(source[support], np.ones(int(support.sum()))):
            break
        candidate = weighted_procrustes(source[support], target[support])
        candidate_support = inliers(candidate)
        if candidate_support.sum() < support.sum():
            break
        best, support = candidate, candidate_support
    return best


def refine_hypothesis(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> np.ndarray | None:
    """A RANSAC winner refitted on its inliers (:func:`refit_on_inliers`), or None when the refitted transform
    explains fewer than :data:`MIN_POINTS_RANSAC` correspondences within ``distance`` (a winner drawn with
    replacement may rest on one or two distinct correspondences).

    Args:
        source, target: float64 [N, 3], metres, paired by row.
        T: the winner ``T_target_source`` float64 [4, 4].
        distance: inlier distance in metres, > 0.
    """
    T = refit_on_inliers(source, target, T, distance)
    residual = np.linalg.norm(source @ T[:3, :3].T + T[:3, 3] - target, axis=1)
    return T if np.count_nonzero(residual < distance) >= MIN_POINTS_RANSAC else None


def _ransac_needed(inliers: int, n: int, confidence: float) -> float:
    """Hypotheses needed to draw one all-inlier 3-sample with probability ``confidence`` at inlier ratio
    ``inliers / n`` (Fischler & Bolles; the bound Open3D's RANSACConvergenceCriteria stops at)."""
    fraction = inliers / n
    if fraction >= 1.0:
        return 0.0
    return float(np.log(1.0 - confidence) / np.log1p(-fraction**RANSAC_SAMPLE))


def ransac_rigid(source: np.ndarray, target: np.ndarray, distance: float, iterations: int, confidence: float, *,
                 edge_similarity: float = EDGE_SIMILARITY,
                 seed: int | np.random.Generator | None = None) -> np.ndarray | None:
    """3-point RANSAC of a rigid transform on N given pairs, vectorised in numpy, its winner refitted.

    The estimator of Open3D's ``registration_ransac_based_on_correspondence`` with the edge-length and distance
    checkers (``geometry.estimators.open3d_registration.ransac``), on blocks of hypotheses at once
    (:data:`RANSAC_CHUNK` first, each next one 4x larger):

    - draw 3 distinct correspondences per hypothesis; keep it when every pair of its points passes the
      edge-length checker (``d_src >= s d_tgt`` and ``d_tgt >= s d_src``);
    - fit it in closed form (one batched 3x3 SVD per block); keep it when its 3 correspondences lie within
      ``distance`` of the fit;
    - score it as Open3D does, by its fitness: the fraction of source points with *a* target point within
      ``distance`` (a KD-tree of the targets; ties: the lower RMS of those distances). Open3D scores every
      source point; here :data:`RANSAC_PROBES` random source points score every hypothesis and the
      :data:`RANSAC_FINALISTS` best are rescored on all of them;
    - stop once ``iterations`` hypotheses were drawn, or at Open3D's exit bound
      ``log(1 - confidence) / log(1 - w^3)``, w the correspondence inlier ratio of the best hypothesis so far
      (tested between blocks);
    - refit the winner by least squares on its correspondence inliers (:func:`refine_hypothesis`).

    Its random generator is its own (``np.random.default_rng(seed)``): no process-wide state, so concurrent
    calls never interfere and a seeded call is reproducible on any thread.

    Args:
        source, target: float64 [N, 3], metres, finite; row i pairs with row i.
        distance: inlier distance in metres, > 0.
        iterations: hypotheses at most, >= 1.
        confidence: early-exit confidence in (0, 1] (1 never exits early; ``iterations`` hypotheses are drawn).
        edge_similarity: s in (0, 1), the edge-length checker's ratio.
        seed: an int seed, a numpy Generator (advanced in place) or None (fresh entropy).

    Returns:
        ``T_target_source`` float64 [4, 4], or None when fewer than 3 pairs are given, no hypothesis passed the
        checkers, or the refitted winner explains fewer than :data:`MIN_POINTS_RANSAC` correspondences.
    """
    n = len(source)
    if n < RANSAC_SAMPLE:
        return None
    rng = np.random.default_rng(seed)
    d2, s2 = float(distance) ** 2, float(edge_similarity) ** 2
    tree = cKDTree(target)
    probes = np.sort(rng.choice(n, min(n, RANSAC_PROBES), replace=False))
    candidates: list[tuple] = []  # (-probe fitness, probe sse, order, R, t) of every hypothesis that passed
    best_probe: tuple[int, float] = (0, -np.inf)
    drawn, budget, step = 0, int(iterations), RANSAC_CHUNK
    while drawn < budget:
        block = min(step, budget - drawn)
        drawn, step = drawn + block, step * _RANSAC_GROWTH
        sample = rng.integers(0, n, (block, RANSAC_SAMPLE))
        # Edge-length checker, one edge at a time on the survivors (squared lengths: s^2 d_tgt^2 <= d_src^2 and
        # s^2 d_src^2 <= d_tgt^2); a zero-length edge (a correspondence drawn twice) is rejected.
        for a, b in ((0, 1), (0, 2), (1, 2)):
            dx = source[sample[:, a]] - source[sample[:, b]]
            dy = target[sample[:, a]] - target[sample[:, b]]
            lx, ly = np.einsum("ij,ij->i", dx, dx), np.einsum("ij,ij->i", dy, dy)
            sample = sample[(lx >= s2 * ly) & (ly >= s2 * lx) & (lx > 0)]
        if not len(sample):
            continue
        x, y = source[sample], target[sample]  # [H, 3, 3]
        T = _procrustes_batch(x, y, np.ones(x.shape[:2]))
        R, t = T[:, :3, :3], T[:, None, :3, 3]
        residual = np.matmul(x, np.swapaxes(R, 1, 2)) + t - y
        keep = np.einsum("hki,hki->hk", residual, residual).max(axis=1) <= d2  # distance checker on the sample
        if not keep.any():
            continue
        R, t = R[keep], t[keep]
        rows = max(1, _SCORE_BLOCK // n)
        for start in range(0, len(R), rows):
            Rb, tb = R[start:start + rows], t[start:start + rows]
            residual = np.matmul(source, np.swapaxes(Rb, 1, 2)) + tb - target
            inliers = np.count_nonzero(np.einsum("hni,hni->hn", residual, residual) < d2, axis=1)
            fit, sse = _cloud_fit(tree, np.matmul(source[probes], np.swapaxes(Rb, 1, 2)) + tb, distance)
            for i in range(len(Rb)):
                candidates.append((-int(fit[i]), float(sse[i]), len(candidates), Rb[i], tb[i, 0]))
            i = int(np.lexsort((sse, -fit))[0])  # the best of the block by probe fitness, then inlier RMS
            if (fit[i], -sse[i]) > best_probe:
                best_probe = (int(fit[i]), -float(sse[i]))
                # Open3D's exit bound: the correspondence inlier ratio of the best hypothesis so far
                if confidence < 1.0 and inliers[i]:
                    budget = min(int(iterations), int(np.ceil(_ransac_needed(int(inliers[i]), n, confidence))))
    if not candidates:
        return None
    # The finalists by probe fitness, rescored on every source point; the winner: the highest fitness, then RMS.
    finalists = sorted(candidates, key=lambda c: c[:3])[:RANSAC_FINALISTS]
    R = np.stack([c[3] for c in finalists])
    t = np.stack([c[4] for c in finalists])[:, None, :]
    fit, sse = _cloud_fit(tree, np.matmul(source, np.swapaxes(R, 1, 2)) + t, distance)
    i = int(np.lexsort((sse, -fit))[0])
    return refine_hypothesis(source, target, make_transform(R[i], t[i, 0]), distance)


def _cloud_fit(tree: cKDTree, moved: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Per hypothesis h: how many of its moved points float [H, M, 3] have a target point within ``distance``
    (Open3D's registration fitness times M), and the sum of those squared nearest distances."""
    nearest, _ = tree.query(moved.reshape(-1, 3), distance_upper_bound=distance)
    nearest = nearest.reshape(moved.shape[:2])
    inside = nearest < distance
    return inside.sum(axis=1), np.square(np.where(inside, nearest, 0.0)).sum(axis=1)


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

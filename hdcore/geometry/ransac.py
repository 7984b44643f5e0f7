"""RANSAC for rigid transforms from 3D-3D correspondences, vectorised in numpy (the registration safeguard).

``ransac_rigid`` is Open3D's ``registration_ransac_based_on_correspondence`` rewritten over blocks of hypotheses:
the same 3-point samples, the same edge-length and distance checkers, the same scoring (the fraction of source
points with any target point within the inlier distance) and the same early-exit bound, with its own seeded numpy
generator instead of Open3D's process-wide one. ``refit_on_inliers`` / ``refine_hypothesis`` refit a winner by least
squares on the correspondences it explains (the Open3D adapter uses them too).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .rigid import degenerate_support, make_transform, weighted_procrustes, weighted_procrustes_batch

__all__ = [
    "EDGE_SIMILARITY",
    "MIN_POINTS_RANSAC",
    "RANSAC_CHUNK",
    "RANSAC_FINALISTS",
    "RANSAC_PROBES",
    "RANSAC_SAMPLE",
    "REFIT_ROUNDS",
    "ransac_rigid",
    "refine_hypothesis",
    "refit_on_inliers",
]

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
    return _refit(source, target, T, distance)[0]


def _refit(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> tuple[np.ndarray, int]:
    """:func:`refit_on_inliers` and the number of correspondences its result explains within ``distance``."""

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
    return best, int(np.count_nonzero(support))


def refine_hypothesis(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> np.ndarray | None:
    """A RANSAC winner refitted on its inliers (:func:`refit_on_inliers`), or None when the refitted transform
    explains fewer than :data:`MIN_POINTS_RANSAC` correspondences within ``distance`` (a winner drawn with
    replacement may rest on one or two distinct correspondences).

    Args:
        source, target: float64 [N, 3], metres, paired by row.
        T: the winner ``T_target_source`` float64 [4, 4].
        distance: inlier distance in metres, > 0.
    """
    T, explained = _refit(source, target, T, distance)  # the refit's own inlier count, not a second pass
    return T if explained >= MIN_POINTS_RANSAC else None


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
        T = weighted_procrustes_batch(x, y, np.ones(x.shape[:2]))
        R, t = T[:, :3, :3], T[:, None, :3, 3]
        residual = np.matmul(x, np.swapaxes(R, 1, 2)) + t - y
        keep = np.einsum("hki,hki->hk", residual, residual).max(axis=1) <= d2  # distance checker on the sample
        if not keep.any():
            continue
        R, t = R[keep], t[keep]
        rows = max(1, _SCORE_BLOCK // n)
        for start in range(0, len(R), rows):
            Rb, tb = R[start:start + rows], t[start:start + rows]
            fit, sse = _cloud_fit(tree, np.matmul(source[probes], np.swapaxes(Rb, 1, 2)) + tb, distance)
            for i in range(len(Rb)):
                candidates.append((-int(fit[i]), float(sse[i]), len(candidates), Rb[i], tb[i, 0]))
            i = int(np.lexsort((sse, -fit))[0])  # the best of the block by probe fitness, then inlier RMS
            if (fit[i], -sse[i]) > best_probe:
                best_probe = (int(fit[i]), -float(sse[i]))
                # Open3D's exit bound: the correspondence inlier ratio of the best hypothesis so far (counted for
                # that one hypothesis only: the others' counts are never read)
                residual = source @ Rb[i].T + tb[i] - target
                inliers = int(np.count_nonzero(np.einsum("ni,ni->n", residual, residual) < d2))
                if confidence < 1.0 and inliers:
                    budget = min(int(iterations), int(np.ceil(_ransac_needed(inliers, n, confidence))))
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

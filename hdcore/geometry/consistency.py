"""Pairwise length consistency of 3D-3D correspondences: the rigid-motion invariant that true matches share.

A rigid motion keeps distances, so two true correspondences i, j satisfy ``|x_i - x_j| = |x'_i - x'_j|`` up to
noise, while a false one agrees with another only by chance. The number of correspondences a correspondence
agrees with is the spatial-compatibility score of spectral matching (Leordeanu & Hebert 2005) and of PointDSC /
SC^2-PCR; the registration network takes it as an input feature beside the 6-D coordinates
(``hdcore.pipelines.registration.network_input``).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["MAX_REFERENCES", "length_consistency"]

# Above this many correspondences the counts are taken against an evenly spaced subset of this size and scaled
# to N - 1, so that the cost is O(N * MAX_REFERENCES) rather than O(N^2) (5k correspondences: ~5M pairs). On 20
# synthetic test pairs the counts rank inliers with the same AP against 1,024 references as against all (0.458
# and 0.457; 0.442 at 512).
MAX_REFERENCES = 1024
_BLOCK = 1024  # rows per block: a [1024, 1024] float32 distance block is 4 MB
_KEEP_ENTRIES = 1 << 25  # compatibility entries kept between power iterations (128 MB of float32)


def length_consistency(source: np.ndarray, target: np.ndarray, tau: float, *, min_distance: float | None = None,
                       max_references: int = MAX_REFERENCES, spectral_iterations: int = 0
                       ) -> tuple[np.ndarray, np.ndarray | None]:
    """For each correspondence, how many others keep their distance to it within ``tau``, and its spectral score.

    The count is ``c_i = #{j != i : C_ij}``, ``C_ij = | |x_i - x_j| - |x'_i - x'_j| | < tau and |x_i - x_j| >=
    min_distance``. Pairs closer than ``min_distance`` in the source are left out: neighbouring points of one
    wrongly matched patch agree with each other trivially. The spectral score is ``spectral_iterations`` power
    iterations ``s <- C s / max(s)`` from ``s = c``: the leading eigenvector of the compatibility matrix that
    spectral matching thresholds. A false match that agrees with a few others by chance scores low unless those
    others agree with many, so it ranks inliers better than the count (on 40 synthetic test pairs at tau = v: AP
    0.617 for the count, 0.670 / 0.686 / 0.692 after 1 / 3 / 10 iterations).

    Args:
        source: x, float [N, 3], metres, source frame.
        target: x', float [N, 3], metres, target frame (row i pairs with ``source[i]``); trusted (finite, same N).
        tau: distance tolerance in metres, > 0 (the registration network uses one voxel).
        min_distance: metres; default ``tau``.
        max_references: with N above it, j runs over ``max_references`` evenly spaced rows and the count is
            scaled by ``(N - 1) / max_references`` (an unbiased estimate of the full count; deterministic).
        spectral_iterations: power iterations of the spectral score, >= 0 (0: no score, None returned).

    Returns:
        ``(counts, spectral)``: float32 [N] counts (>= 0, N - 1 at most) and float32 [N] scores in [0, 1] (the
        largest is 1; all 0 when no pair agrees), or None without iterations.

    Raises:
        ValueError: ``tau`` not positive and finite, ``min_distance`` negative, ``max_references`` < 1,
            ``spectral_iterations`` < 0.
    """
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number of metres, got {tau!r}")
    min_distance = tau if min_distance is None else float(min_distance)
    if not (np.isfinite(min_distance) and min_distance >= 0):
        raise ValueError(f"min_distance must be a non-negative number of metres, got {min_distance!r}")
    if max_references < 1:
        raise ValueError(f"max_references must be >= 1, got {max_references!r}")
    if spectral_iterations < 0:
        raise ValueError(f"spectral_iterations must be >= 0, got {spectral_iterations!r}")
    n = len(source)
    if n < 2:
        return np.zeros(n, dtype=np.float32), (np.zeros(n, dtype=np.float32) if spectral_iterations else None)
    # Centred float32: the matmul form of the distances loses less to cancellation near the origin.
    x = torch.from_numpy(np.ascontiguousarray(source - source.mean(0), dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(target - target.mean(0), dtype=np.float32))
    if n > max_references:
        references = torch.from_numpy(np.linspace(0, n - 1, max_references).round().astype(np.int64))
        scale = (n - 1) / max_references
    else:
        references, scale = torch.arange(n), 1.0
    xr, yr = x[references], y[references]
    # The compatibility blocks (float 0 / 1, ready for the matrix-vector products) are kept for the power
    # iterations while they fit in _KEEP_ENTRIES, else recomputed per iteration.
    keep = spectral_iterations > 0 and n * len(references) <= _KEEP_ENTRIES
    kept: list[torch.Tensor] = []

    def blocks():
        if kept:
            yield from enumerate(kept)
            return
        for index, start in enumerate(range(0, n, _BLOCK)):
            dx = torch.cdist(x[start:start + _BLOCK], xr)
            dy = torch.cdist(y[start:start + _BLOCK], yr)
            far = dx >= min_distance
            if min_distance == 0:  # the row itself (dx = 0) agrees with itself: take it out
                rows = torch.arange(start, min(start + _BLOCK, n))
                far &= rows[:, None] != references[None, :]
            # In place, one pass each: |dx - dy| < tau as 0 / 1 floats, times the distance mask.
            yield index, dx.sub_(dy).abs_().lt_(tau).mul_(far)

    counts = torch.empty(n)
    with torch.no_grad():
        for index, agree in blocks():
            counts[index * _BLOCK:(index + 1) * _BLOCK] = agree.sum(1)
            if keep:
                kept.append(agree)
        spectral = None
        if spectral_iterations:
            spectral = counts.clone()
            for _ in range(spectral_iterations):
                weights = spectral[references]
                weights = weights / max(float(weights.max()), 1e-12)
                for index, agree in blocks():
                    spectral[index * _BLOCK:(index + 1) * _BLOCK] = agree @ weights
            spectral = (spectral / max(float(spectral.max()), 1e-12)).numpy()
    return (counts * scale).numpy(), spectral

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

__all__ = ["MAX_REFERENCES", "length_consistency_counts"]

# Above this many correspondences the counts are taken against an evenly spaced subset of this size and scaled
# to N - 1, so that the cost is O(N * MAX_REFERENCES) rather than O(N^2) (5k correspondences: ~5M pairs). On 20
# synthetic test pairs the counts rank inliers with the same AP against 1,024 references as against all (0.458
# and 0.457; 0.442 at 512).
MAX_REFERENCES = 1024
_BLOCK = 1024  # rows per block: a [1024, 1024] float32 distance block is 4 MB


def length_consistency_counts(source: np.ndarray, target: np.ndarray, tau: float, *,
                              min_distance: float | None = None,
                              max_references: int = MAX_REFERENCES) -> np.ndarray:
    """For each correspondence, how many others keep their distance to it within ``tau``.

    ``c_i = #{j != i : | |x_i - x_j| - |x'_i - x'_j| | < tau and |x_i - x_j| >= min_distance}``. Pairs closer than
    ``min_distance`` in the source are left out: neighbouring points of one wrongly matched patch agree with each
    other trivially.

    Args:
        source: x, float [N, 3], metres, source frame.
        target: x', float [N, 3], metres, target frame (row i pairs with ``source[i]``); trusted (finite, same N).
        tau: distance tolerance in metres, > 0 (the registration network uses 2 voxels).
        min_distance: metres; default ``tau``.
        max_references: with N above it, j runs over ``max_references`` evenly spaced rows and the count is
            scaled by ``(N - 1) / max_references`` (an unbiased estimate of the full count; deterministic).

    Returns:
        float32 [N], >= 0 (N - 1 at most).

    Raises:
        ValueError: ``tau`` or ``min_distance`` not positive and finite, ``max_references`` < 1.
    """
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number of metres, got {tau!r}")
    min_distance = tau if min_distance is None else float(min_distance)
    if not (np.isfinite(min_distance) and min_distance >= 0):
        raise ValueError(f"min_distance must be a non-negative number of metres, got {min_distance!r}")
    if max_references < 1:
        raise ValueError(f"max_references must be >= 1, got {max_references!r}")
    n = len(source)
    if n < 2:
        return np.zeros(n, dtype=np.float32)
    # Centred float32: the matmul form of the distances loses less to cancellation near the origin.
    x = torch.from_numpy(np.ascontiguousarray(source - source.mean(0), dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(target - target.mean(0), dtype=np.float32))
    if n > max_references:
        references = torch.from_numpy(np.linspace(0, n - 1, max_references).round().astype(np.int64))
        scale = (n - 1) / max_references
    else:
        references, scale = torch.arange(n), 1.0
    xr, yr = x[references], y[references]
    counts = torch.empty(n)
    with torch.no_grad():
        for start in range(0, n, _BLOCK):
            dx = torch.cdist(x[start:start + _BLOCK], xr)
            dy = torch.cdist(y[start:start + _BLOCK], yr)
            # The row itself has dx = 0 < min_distance when min_distance > 0; with 0 it is taken out below.
            agree = ((dx - dy).abs() < tau) & (dx >= min_distance)
            counts[start:start + _BLOCK] = agree.sum(1, dtype=torch.float32)
    if min_distance == 0:
        own = torch.isin(torch.arange(n), references)
        counts -= own.float()
    return (counts * scale).numpy()

"""Affine subspaces in R^D: least-squares (PCA) fitting and point-to-subspace distances.

A k-dimensional affine subspace is ``{origin + s @ basis : s in R^k}`` with ``origin`` float [D] and
``basis`` float [k, D] with orthonormal rows (k = 1 line, k = 2 plane). Plain numpy in, numpy out.
"""

from __future__ import annotations

import numpy as np

from hdcore.geometry import checks

__all__ = ["distance_to_subspace", "fit_subspace_pca"]

_ORTHONORMAL_TOLERANCE = 1e-4  # |B B^T - I| allowed in a caller's basis (float32 round trips pass)


def fit_subspace_pca(
    points: np.ndarray, k: int, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares fit of a k-dimensional affine subspace (PCA).

    Minimizes ``sum_i w_i * dist(x_i, S)^2`` over affine k-subspaces S: the origin is the weighted mean and
    the basis the top-k right singular vectors of the weighted, centred points (Eckart-Young).

    Args:
        points: float [M, D], M >= k + 1 (k + 1 points in general position determine the subspace).
        k: subspace dimension, 1 <= k <= D.
        weights: optional non-negative float [M] (e.g. inlier probabilities), at least k + 1 of them
            positive. None weighs every point 1.

    Returns:
        ``(origin, basis)``: float64 [D] (the weighted centroid) and float64 [k, D] with orthonormal rows,
        ordered by decreasing variance; each row's sign is fixed so that its largest-magnitude entry is
        positive (a deterministic representative of the same subspace).

    Raises:
        ValueError: bad shapes, non-finite values, k out of range, too few (positively weighted) points.
    """
    points = checks.points(points, "points")
    count, dimension = points.shape
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= dimension:
        raise ValueError(f"k must be an integer in [1, D={dimension}], got {k!r}")
    if weights is None:
        weights = np.ones(count)
    else:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (count,):
            raise ValueError(f"weights must have shape [M] = ({count},), got {weights.shape}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("weights must be finite and non-negative")
    if np.count_nonzero(weights) < k + 1:
        raise ValueError(
            f"points must hold at least k + 1 = {k + 1} (positively weighted) rows to fit a subspace, "
            f"got {np.count_nonzero(weights)}"
        )
    origin = weights @ points / weights.sum()
    centred = (points - origin) * np.sqrt(weights)[:, None]
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    basis = vt[:k]
    largest = np.argmax(np.abs(basis), axis=1)
    basis = basis * np.sign(basis[np.arange(k), largest])[:, None]
    return origin, np.ascontiguousarray(basis)


def distance_to_subspace(points: np.ndarray, origin: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Euclidean distance of each point to the affine subspace ``origin + span(basis rows)``.

    ``d(x) = || r - (r B^T) B ||`` with ``r = x - origin``, valid because B's rows are orthonormal.

    Args:
        points: float [M, D].
        origin: float [D].
        basis: float [k, D], orthonormal rows (checked to 1e-4).

    Returns:
        float64 [M], in the units of the points.

    Raises:
        ValueError: mismatched shapes, non-finite values, or a basis whose rows are not orthonormal.
    """
    points = checks.points(points, "points")
    dimension = points.shape[1]
    origin = np.asarray(origin, dtype=np.float64)
    basis = np.asarray(basis, dtype=np.float64)
    if origin.shape != (dimension,):
        raise ValueError(f"origin must have shape [D] = ({dimension},), got {origin.shape}")
    if basis.ndim != 2 or basis.shape[1] != dimension or not 1 <= basis.shape[0] <= dimension:
        raise ValueError(f"basis must have shape [k, D] with D = {dimension}, got {basis.shape}")
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(basis))):
        raise ValueError("origin and basis must be finite")
    gram = basis @ basis.T
    if np.max(np.abs(gram - np.eye(basis.shape[0]))) > _ORTHONORMAL_TOLERANCE:
        raise ValueError("basis rows must be orthonormal")
    residual = points - origin
    residual = residual - (residual @ basis.T) @ basis
    return np.linalg.norm(residual, axis=1)

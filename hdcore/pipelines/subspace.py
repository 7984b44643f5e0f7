"""Line and plane detection pipeline: raw points -> network input; probabilities -> fitted subspace.

The service's ``/v1/subspace/detect`` and ``hdconv eval line|plane`` call these around
``Predictor.predict`` (docs/architecture.md, "hdcore.pipelines.*"):

1. :func:`subspace_input` quantizes the points with voxel size 1/32 (64 cells per axis of the cube
   ``[-1, 1]^D``, DESIGN.md) by handing the predictor ``grid_points = points * 32``; the predictor floors
   them, merges duplicate voxels and maps the voxel predictions back to every point.
   The features per point are occupancy, or with it a radial feature, or (checkpoint ``input_features``)
   counts of neighbours within a few radii, which :func:`neighbour_counts` computes by brute force.
2. :func:`fit_subspace` fits the subspace by least squares (PCA) to the points predicted inliers.

The service refuses points outside the cube (:func:`check_domain`); the Python functions here accept them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hdcore.geometry import checks
from hdcore.geometry.subspace import fit_subspace_pca
from hdcore.inference import NetworkInput
from hdcore.tasks import SUBSPACE_RANK

__all__ = ["DOMAIN_TOLERANCE", "GRID_SCALE", "VOXEL_SIZE", "Detection", "Subspace", "SubspacePoints", "check_domain",
           "detect", "fit_points", "fit_subspace", "network_input", "neighbour_counts", "subspace_input"]

VOXEL_SIZE = 1.0 / 32.0  # quantization size in domain units (DESIGN.md)
GRID_SCALE = 32.0  # 1 / VOXEL_SIZE: grid_points = points * GRID_SCALE
# How far outside the cube [-1, 1]^D a coordinate may lie and still count as in the domain: the spec's inliers carry
# N(0, 0.01^2) noise and lie up to a few hundredths outside (5 standard deviations).
DOMAIN_TOLERANCE = 0.05


def check_domain(points: np.ndarray) -> None:
    """Refuse points outside the nets' domain, the cube ``[-1, 1]^D`` (up to :data:`DOMAIN_TOLERANCE`).

    The nets quantize at 1/32 of the cube and were trained on its densities (checkpoint metadata ``domain``); a
    point cloud at another scale would silently meet a detector trained for other voxel occupancies and
    neighbour distances, so the service refuses it rather than rescaling it behind the caller's back.

    Raises:
        ValueError: naming ``points``, with the largest |coordinate| and how to rescale.
    """
    largest = float(np.max(np.abs(points))) if np.size(points) else 0.0
    if largest > 1.0 + DOMAIN_TOLERANCE:
        raise ValueError(
            f"points must lie in the cube [-1, 1]^D the detectors were trained on (tolerance {DOMAIN_TOLERANCE}), "
            f"got a coordinate of magnitude {largest:.4g}; rescale them, e.g. by 1 / {largest:.4g}, and mind that "
            "distances scale with them")


@dataclass(frozen=True, eq=False)
class Subspace:
    """An affine subspace ``{origin + s @ basis}``.

    Attributes:
        origin: float64 [D], a point of the subspace (the centroid of the fitted inliers).
        basis: float64 [k, D], orthonormal rows (k = 1 line, 2 plane).
    """

    origin: np.ndarray
    basis: np.ndarray

    @property
    def rank(self) -> int:
        """The subspace dimension k."""
        return int(self.basis.shape[0])


@dataclass(frozen=True, eq=False)
class SubspacePoints:
    """N checked D-dimensional points (build with :meth:`checked`; the trusted functions take it unchecked).

    Attributes:
        values: float64 [N, D], finite, N >= 1, D >= 2, domain units.
    """

    values: np.ndarray

    @classmethod
    def checked(cls, points, *, name: str = "points", min_rows: int = 1, max_rows: int | None = None,
                max_columns: int | None = None) -> SubspacePoints:
        """Check ``points`` once: [N, D] real and finite, ``N >= max(1, min_rows)``, ``D >= 2``, and at most
        ``max_rows`` / ``max_columns`` (``checks.TooMany`` beyond them); messages name ``name``."""
        return cls(checks.array(points, name, min_rows=max(1, min_rows), min_columns=2, max_rows=max_rows,
                                max_columns=max_columns))


def neighbour_counts(points: np.ndarray, radii, *, block: int = 2048) -> np.ndarray:
    """For every point, how many other points lie within each radius (Euclidean, domain units).

    Brute force in blocks of ``block`` rows (O(N^2 D) flops, O(block N) memory): in 24-32 D no space partition
    prunes at these radii, and at the spec's 10,000 line points it costs about a second on one core. Squared
    distances come from ``|x|^2 + |y|^2 - 2 x.y`` in float32 for the candidate test, then exactly (float32
    differences) for the pairs within the largest radius, so a count is exact up to float32 rounding at the
    boundary.

    Args:
        points: float [N, D].
        radii: increasing positive radii, R of them.

    Returns:
        float32 [N, R]: column j counts the points other than the point itself within ``radii[j]`` (< r).
    """
    radii = np.asarray(radii, dtype=np.float64)
    if radii.ndim != 1 or radii.size < 1 or not np.all(radii > 0) or np.any(np.diff(radii) <= 0):
        raise ValueError(f"radii must be increasing positive numbers, got {radii.tolist()}")
    x = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
    squared = (x * x).sum(1)
    limit = float(radii[-1]) ** 2 * (1 + 1e-4) + 1e-6  # loose: the exact test below decides
    rows, cols = [], []
    for start in range(0, len(x), block):
        # |y|^2 - 2 x.y < r^2 - |x|^2, one fused matmul and one comparison per block
        partial = torch.addmm(squared[None], x[start:start + block], x.T, alpha=-2.0)
        near = (partial < (limit - squared[start:start + block, None])).nonzero()
        rows.append(near[:, 0] + start)
        cols.append(near[:, 1])
    rows, cols = torch.cat(rows), torch.cat(cols)
    other = rows != cols
    rows, cols = rows[other], cols[other]
    distance2 = ((x[rows] - x[cols]) ** 2).sum(1)
    counts = torch.zeros(len(x), len(radii))
    for j, radius in enumerate(radii):
        counts[:, j].index_add_(0, rows, (distance2 < radius * radius).float())
    return counts.numpy()


def subspace_input(points: np.ndarray, in_channels: int = 1, *, features: dict | None = None) -> NetworkInput:
    """The network input for D-dimensional points in the cube ``[-1, 1]^D``.

    Args:
        points: float [N, D], domain units (the cube [-1, 1]^D; points outside are still valid input).
        in_channels: the network's input channels (``Predictor.in_channels``), which fix the features:

            - 1: ones (occupancy; the position is only in the voxel coordinates);
            - 2: ones and the radial feature ``3 |x|^2 / D`` (1 on average for points uniform in the cube);
            - 1 + D: ones and the point's coordinates.

            A voxel averages the features of its points. Position features let a network use where a point
            lies in the domain, which convolutions over isolated voxels cannot see: in high D the spec's inliers
            lie nearer the centre than its outliers (|x|^2 about D / 12 + s^2 against D / 3; for 32-D lines the
            radial feature alone ranks them with AP 0.85). That is the generator's statistic, not a line's: with
            the subspace elsewhere in the cube it misleads (docs/results/line.md, placement-shifted column).
        features: the checkpoint's ``input_features`` (``Predictor.input_features``); None for the features
            above. ``{"neighbour_radii": [r_1, ..., r_R]}``: ones and ``log(1 + n_j)``, n_j the number of other
            points within r_j (domain units, :func:`neighbour_counts`), with ``in_channels = 1 + R``. The counts
            depend only on the points' relative positions, not on where the subspace lies; in 24-32 D an
            outlier has almost never a point within 2 (10,000 uniform points) while a line's inliers have each
            other (alone they rank 32-D line inliers with AP 1.0 on 9 spec and shifted samples at r = 1.5).

    Returns:
        NetworkInput with ``grid_points`` float64 [N, D] = ``points * 32`` (voxel 1/32) and ``features``
        float32 [N, in_channels].

    Raises:
        ValueError: points not [N, D] (N >= 1, D >= 2) or not finite; in_channels not 1, 2 or 1 + D (or not
        1 + R with neighbour radii); unknown ``features``.
    """
    return network_input(SubspacePoints.checked(points), in_channels, features=features)


def network_input(points: SubspacePoints, in_channels: int = 1, *, features: dict | None = None) -> NetworkInput:
    """:func:`subspace_input` of checked points (the array is not checked again; the options are)."""
    values = points.values
    n, d = values.shape
    ones = np.ones((n, 1), dtype=np.float32)
    if features is not None:
        if set(features) != {"neighbour_radii"}:
            raise ValueError(f"features must be None or {{'neighbour_radii': [...]}}, got {features!r}")
        radii = list(features["neighbour_radii"])
        if in_channels != 1 + len(radii):
            raise ValueError(f"in_channels must be 1 + {len(radii)} for {len(radii)} neighbour radii, got {in_channels}")
        counts = neighbour_counts(values, radii)
        return NetworkInput.trusted(values * GRID_SCALE,
                                    np.concatenate([ones, np.log1p(counts)], axis=1).astype(np.float32))
    if in_channels == 1:
        features = ones
    elif in_channels == 2:
        radial = 3.0 * np.einsum("nd,nd->n", values, values) / d
        features = np.concatenate([ones, radial[:, None].astype(np.float32)], axis=1)
    elif in_channels == 1 + d:
        features = np.concatenate([ones, values.astype(np.float32)], axis=1)
    else:
        raise ValueError(f"in_channels must be 1 (ones), 2 (ones, radial) or 1 + D = {1 + d} (ones, coordinates), "
                         f"got {in_channels!r}")
    return NetworkInput.trusted(values * GRID_SCALE, features)


def fit_subspace(
    points: np.ndarray, probability: np.ndarray, *, k: int, threshold: float = 0.5
) -> Subspace | None:
    """Least-squares subspace through the points whose inlier probability is >= threshold.

    Args:
        points: float [N, D], domain units.
        probability: float [N] inlier probabilities in [0, 1], in the order of points.
        k: subspace dimension, 1 (line) or 2 (plane); ``k < D``.
        threshold: decision threshold in [0, 1].

    Returns:
        The fitted :class:`Subspace` (origin [D], orthonormal basis [k, D]), or None when fewer than
        k + 1 points reach the threshold (DESIGN.md: ``subspace: null``).

    Raises:
        ValueError: naming ``points``, ``probability``, ``k`` or ``threshold`` when one is malformed
        (wrong shape, NaN or inf, out of range).
    """
    checked = SubspacePoints.checked(points)
    return fit_points(checked, checks.probabilities(probability, "probability", len(checked.values)), k=k,
                      threshold=threshold)


def fit_points(points: SubspacePoints, probability: np.ndarray, *, k: int, threshold: float = 0.5) -> Subspace | None:
    """:func:`fit_subspace` of checked points and a probability float [N] in [0, 1] by contract (a Predictor's
    output for them): the arrays are not checked again, ``k`` and ``threshold`` are."""
    values = points.values
    ranks = sorted(set(SUBSPACE_RANK.values()))
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k not in ranks:
        raise ValueError(f"k must be one of {ranks} (line, plane), got {k!r}")
    if k >= values.shape[1]:
        raise ValueError(f"k must be smaller than the dimension D = {values.shape[1]}, got {k}")
    if (
        isinstance(threshold, bool)
        or not isinstance(threshold, int | float | np.number)
        or not 0.0 <= threshold <= 1.0
    ):
        raise ValueError(f"threshold must be a number in [0, 1], got {threshold!r}")
    inliers = probability >= threshold
    if np.count_nonzero(inliers) < k + 1:
        return None
    origin, basis = fit_subspace_pca(values[inliers], int(k))
    return Subspace(origin=origin, basis=basis)


@dataclass(frozen=True, eq=False)
class Detection:
    """Result of :func:`detect`: per-point inlier probability float32 [N] and the fitted subspace (or None)."""

    probability: np.ndarray
    subspace: Subspace | None


def detect(points: np.ndarray, kind: str, predictor, *, threshold: float = 0.5) -> Detection:
    """Line or plane detection on raw points: the Python API behind ``/v1/subspace/detect``.

    Args:
        points: float [N, D] in the cube [-1, 1]^D (DESIGN.md's domain).
        kind: "line" or "plane".
        predictor: a trained ``hdcore.inference.Predictor`` for this kind and D
            (e.g. ``load_checkpoint("checkpoints/line16d.json").predictor``).
        threshold: probability at which a point counts as an inlier.
    """
    if kind not in SUBSPACE_RANK:
        raise ValueError(f"kind must be one of {sorted(SUBSPACE_RANK)}, got {kind!r}")
    checked = SubspacePoints.checked(points)
    item = network_input(checked, predictor.in_channels, features=getattr(predictor, "input_features", None))
    probability = predictor.predict([item])[0]
    return Detection(probability, fit_points(checked, probability, k=SUBSPACE_RANK[kind], threshold=threshold))

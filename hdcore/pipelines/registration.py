"""3D registration pipeline around the 6D correspondence network (seed paper, Sec. 4.2).

Raw clouds -> voxel downsample + FPFH + nearest-neighbour matches (``match_pointclouds``) -> 6D network
input (``correspondence_input``) -> ``Predictor.predict`` (hdcore.inference) -> rigid transform from the
inlier probabilities (``estimate_transform``) -> optional ICP (``refine_icp``).

Transforms are ``T_target_source`` (``x_target = R x_source + t``, metres). Every function validates its
arguments (``ValueError`` naming the argument, a 400 in the service) and never raises for valid input that
merely cannot be registered: the estimate then carries ``transform=None`` and a ``reason``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdcore.geometry import checks, consistency
from hdcore.geometry.checks import points3 as _points
from hdcore.geometry.checks import positive as _positive
from hdcore.geometry.checks import transform4 as _transform
from hdcore.geometry.estimators.open3d_registration import (
    fgr,
    icp_point_to_plane,
    ransac,
    valid_rotation,
)
from hdcore.geometry.features import (
    NORMAL_MAX_NN,
    NORMAL_RADIUS,
    Matches,
    match_checked,
    match_pointclouds,
    voxel_downsample,
)
from hdcore.geometry.ransac import MIN_POINTS_RANSAC, RANSAC_SAMPLE, ransac_rigid
from hdcore.geometry.rigid import degenerate_support, robust_procrustes
from hdcore.inference import NetworkInput
from hdcore.tasks import REGISTRATION_ESTIMATORS as ESTIMATORS

__all__ = [
    "ESTIMATORS",
    "Correspondences",
    "IcpRefinement",
    "Matches",
    "NetworkInput",
    "PointcloudRegistration",
    "RANSAC_SAMPLE",
    "RegistrationEstimate",
    "Safeguard",
    "LENGTH_CONSISTENCY",
    "MAX_REFERENCES",
    "SPECTRAL_ITERATIONS",
    "correspondence_input",
    "default_threshold",
    "estimate_correspondences",
    "estimate_transform",
    "input_features",
    "match_checked",
    "match_pointclouds",
    "network_input",
    "refine_icp",
    "register_pointclouds",
]

DISTANCE_VOXELS = 2.0  # voxel sizes: inlier distance of RANSAC / FGR / ICP (= the GT inlier threshold)
RANSAC_ITERATIONS = 100_000  # hypotheses at most (Open3D stops earlier once `confidence` is reached)
RANSAC_CONFIDENCE = 0.999  # Open3D's early-exit confidence
# input_features key: tolerance in voxels of the pairwise length-consistency counts (network_input).
LENGTH_CONSISTENCY = "length_consistency_voxels"
SPECTRAL_ITERATIONS = "spectral_iterations"  # input_features key: power iterations of the spectral score
MAX_REFERENCES = "max_references"  # input_features key: correspondences the counts are taken against, at most
ICP_ITERATIONS = 30  # point-to-plane ICP iterations at most
ICP_TUKEY_VOXELS = 1.0  # voxel sizes: scale of ICP's Tukey kernel (residuals beyond it get no weight)
# The safeguard's RANSAC samples the 1000 most probable correspondences, at most 20k hypotheses. On the 200
# synthetic test pairs at the calibrated threshold (safeguard on 34 % of them): all N and 100k (DGR's rule) 75.5 %
# successful, estimator 272 ms per pair mean; top 1000 and 100k 75.5 %, 194 ms; top 1000 and 20k 75.5 %, 103 ms;
# top 500 and 20k 74.0 %, 39 ms; all N and 20k 74.5 %, 188 ms (runs/est_exp.py, shared loaded machine).
# Issue 16: the same RANSAC in numpy (geometry.ransac.ransac_rigid) instead of Open3D's, top 1000 and 20k: on the
# 32 of the first 100 synthetic test pairs where the safeguard fires, 3 seeds each, 41.7 % successful against
# Open3D's 38.5 % (all 100 pairs: 77.3 % against 76.3 %), 29 ms per call against 100 ms (loaded machine).
SAFEGUARD_TOP_K = 1000
SAFEGUARD_ITERATIONS = 20_000


@dataclass(frozen=True)
class Safeguard:
    """When weighted Procrustes falls back to RANSAC (Deep Global Registration, Choy et al. 2020).

    DGR falls back when the sum of the network's weights is below ``max(200, 0.05 N)``; FPFH matches
    have about ten times lower inlier ratios than FCGF's, hence the smaller defaults here. Those bounds are
    checked before the fit; ``min_support`` checks its result.

    Attributes:
        min_inliers: fewer correspondences with probability >= threshold than this triggers RANSAC.
        min_weight_sum: absolute lower bound on the summed probabilities of those inliers.
        min_weight_fraction: relative lower bound: the sum must also reach this fraction of N.
        min_support: fewer of those inliers within the inlier distance of the robust Procrustes solution than
            ``min(min_support, min_support_fraction * inliers)`` triggers RANSAC. Chosen on 120 training pairs:
            successful registrations had a median support of 422 (10th percentile 146), failed ones 46; below 100
            caught 20 of the 24 failures.
        min_support_fraction: the relative part of that bound, so that a small, clean input (a few dozen
            correspondences that all agree) is not sent to RANSAC.
        ransac_iterations: iterations of the fallback RANSAC at most.
        top_k: the fallback RANSAC runs on the ``top_k`` correspondences of highest probability (all of them
            when there are fewer); None uses all, as DGR does. See ``SAFEGUARD_TOP_K`` for the measurement.
    """

    min_inliers: int = 10
    min_weight_sum: float = 5.0
    min_weight_fraction: float = 0.005
    min_support: int = 100
    min_support_fraction: float = 0.5
    ransac_iterations: int = SAFEGUARD_ITERATIONS
    top_k: int | None = SAFEGUARD_TOP_K


@dataclass(frozen=True)
class RegistrationEstimate:
    """Result of ``estimate_transform``.

    Attributes:
        transform: ``T_target_source`` float64 [4, 4], or None when nothing could be estimated.
        reason: why ``transform`` is None (None when a transform was estimated).
        inliers: int64 [K] indices of the correspondences with probability >= threshold, ascending.
        num_inliers: K.
        estimator: the estimator actually used: the requested one, or ``"ransac"`` when the Procrustes
            safeguard fell back to it.
        safeguard_triggered: True when ``"procrustes"`` was requested and RANSAC ran instead.
        num_correspondences: N, the number of input correspondences.
        safeguard_reason: why the safeguard fired (None when it did not).
    """

    transform: np.ndarray | None
    reason: str | None
    inliers: np.ndarray
    num_inliers: int
    estimator: str
    safeguard_triggered: bool = False
    num_correspondences: int = 0
    safeguard_reason: str | None = None


@dataclass(frozen=True)
class IcpRefinement:
    """Result of ``refine_icp``.

    Attributes:
        transform: refined ``T_target_source`` float64 [4, 4].
        fitness: fraction of (downsampled) source points with a target point within the ICP distance.
        inlier_rmse: RMS distance of those pairs, metres (0 when there are none).
    """

    transform: np.ndarray
    fitness: float
    inlier_rmse: float


# ----------------------------------------------------------------------------------------- validation


# --------------------------------------------------------------------------------------- network input


def default_threshold(meta: Mapping[str, Any] | None) -> float:
    """The inlier threshold a registration checkpoint is served at: the F1-best value on validation recorded by
    its calibration (metadata ``calibration.threshold``, ``hdconv train registration --calibrate-only``), else 0.5.
    """
    calibration = (meta or {}).get("calibration") or {}
    return float(calibration.get("threshold", 0.5))



@dataclass(frozen=True, eq=False)
class Correspondences:
    """N checked 3D-3D correspondences: ``source[i]`` (metres, source frame) pairs with ``target[i]`` (target frame).

    Build it with :meth:`checked`, the one validation of the arrays; the pipeline's trusted functions
    (:func:`network_input`, :func:`estimate_correspondences`) take it without checking them again.

    Attributes:
        source: float64 [N, 3], finite, C-contiguous.
        target: float64 [N, 3], finite, C-contiguous.
    """

    source: np.ndarray
    target: np.ndarray

    def __len__(self) -> int:
        return len(self.source)

    @classmethod
    def checked(cls, source, target, *, names: tuple[str, str] = ("source", "target"), min_rows: int = 0,
                max_rows: int | None = None) -> Correspondences:
        """Check ``source`` and ``target`` (each [N, 3], finite, the same N) and wrap them.

        Args:
            source, target: float [N, 3], metres.
            names: the names the messages use (the service passes its request fields, ``"items.0.source"``).
            min_rows: fewest correspondences accepted.
            max_rows: most correspondences accepted (``checks.TooMany`` beyond it), or None.

        Raises:
            checks.CheckError: (a ValueError) naming the array that fails, in the order source, target, lengths.
        """
        source = checks.array(source, names[0], columns=3, min_rows=min_rows, max_rows=max_rows)
        target = checks.array(target, names[1], columns=3, min_rows=min_rows, max_rows=max_rows)
        checks.pair(source, target, names[0], names[1])
        return cls(source, target)


def network_input(pairs: Correspondences, voxel_size: float, *, features: Mapping[str, Any] | None = None
                  ) -> NetworkInput:
    """:func:`correspondence_input` of checked correspondences (the arrays are not checked again; the options are)."""
    voxel = _positive(voxel_size, "voxel_size")
    grid = np.concatenate([pairs.source, pairs.target], axis=1) / voxel
    return NetworkInput.trusted(grid, input_features(pairs, voxel, features))


def input_features(pairs: Correspondences, voxel_size: float, features: Mapping[str, Any] | None) -> np.ndarray:
    """The per-correspondence features a registration checkpoint takes (its metadata ``input_features``).

    Args:
        pairs: N checked correspondences.
        voxel_size: metres, > 0 (checked by the caller).
        features: None for ones (occupancy, ``in_channels`` 1), or ``{"length_consistency_voxels": k,
            "spectral_iterations": m, "max_references": r}``: ones, ``log(1 + c)`` and ``c / max(c)``, c the number
            of other correspondences whose distance to it agrees within ``k * voxel_size``, then (with m > 0) the
            spectral score after m power iterations (:func:`hdcore.geometry.consistency.length_consistency`, counted
            against at most r references, default its ``MAX_REFERENCES``); ``in_channels`` 3, or 4 with the score.
            True matches agree with each other; false ones only by chance.

    Returns:
        float32 [N, 1], [N, 3] or [N, 4].

    Raises:
        ValueError: unknown keys, a non-positive tolerance or a negative iteration count in ``features``.
    """
    ones = np.ones((len(pairs), 1), dtype=np.float32)
    if not features:
        return ones
    unknown = set(features) - {LENGTH_CONSISTENCY, SPECTRAL_ITERATIONS, MAX_REFERENCES}
    if unknown or LENGTH_CONSISTENCY not in features:
        raise ValueError(f"input_features: registration features are {LENGTH_CONSISTENCY!r} (required), "
                         f"{SPECTRAL_ITERATIONS!r} and {MAX_REFERENCES!r}, got {sorted(features)}")
    tolerance = float(features[LENGTH_CONSISTENCY])
    iterations = features.get(SPECTRAL_ITERATIONS, 0)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"input_features: {LENGTH_CONSISTENCY} must be a positive number of voxels, got {tolerance!r}")
    if not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"input_features: {SPECTRAL_ITERATIONS} must be an int >= 0, got {iterations!r}")
    references = features.get(MAX_REFERENCES, consistency.MAX_REFERENCES)
    if not isinstance(references, int) or references < 1:
        raise ValueError(f"input_features: {MAX_REFERENCES} must be an int >= 1, got {references!r}")
    counts, spectral = consistency.length_consistency(pairs.source, pairs.target, tolerance * voxel_size,
                                                      spectral_iterations=iterations, max_references=references)
    peak = max(float(counts.max(initial=0.0)), 1.0)
    columns = [ones, np.log1p(counts)[:, None], (counts / peak)[:, None]]
    if spectral is not None:
        columns.append(spectral[:, None])
    return np.concatenate(columns, axis=1).astype(np.float32)


def correspondence_input(source, target, voxel_size: float, *, features: Mapping[str, Any] | None = None
                         ) -> NetworkInput:
    """6D network input of N correspondences: grid ``(x, x') / voxel_size`` and the checkpoint's features.

    The Predictor quantizes with ``floor`` and merges correspondences falling into the same 6D voxel
    (their probability is shared; a voxel averages its rows' features); the caller keeps the row order.

    Args:
        source: x, float [N, 3], metres, source frame.
        target: x', float [N, 3], metres, target frame (row i pairs with ``source[i]``).
        voxel_size: quantization size v in metres, > 0 (the FPFH voxel size).
        features: the checkpoint's ``input_features`` (``Predictor.input_features``), see :func:`input_features`;
            None for ones.

    Returns:
        ``NetworkInput(grid_points=float64 [N, 6], features=float32 [N, C])``, C = 1 (ones), 3 or 4.

    Raises:
        ValueError: on shape mismatch, NaN / inf, a non-positive ``voxel_size`` or unknown ``features``.
    """
    return network_input(Correspondences.checked(source, target), voxel_size, features=features)


# ------------------------------------------------------------------------------------------ estimators


def estimate_transform(
    source,
    target,
    probability,
    *,
    voxel_size: float,
    estimator: str = "procrustes",
    threshold: float = 0.5,
    safeguard: Safeguard | None = Safeguard(),
    ransac_iterations: int = RANSAC_ITERATIONS,
    ransac_confidence: float = RANSAC_CONFIDENCE,
    distance_threshold: float | None = None,
    seed: int | None = None,
) -> RegistrationEstimate:
    """Rigid transform from N correspondences and their inlier probabilities.

    Inliers are the correspondences with ``probability >= threshold``. Estimators:

    - ``"procrustes"``: weighted Procrustes on the inliers, weighted by their probability, refined by
      graduated non-convexity to a truncated least-squares fit (``geometry.rigid.robust_procrustes``, inlier
      bound ``distance_threshold``): deterministic, no sampling. Safeguard (Deep Global Registration): when the
      support is too small (fewer than ``safeguard.min_inliers`` inliers, summed probability below
      ``max(min_weight_sum, min_weight_fraction * N)``, collinear inliers, or fewer than
      ``min(safeguard.min_support, safeguard.min_support_fraction * K)`` of the K inliers within the inlier
      distance of the fit), RANSAC runs instead on the ``safeguard.top_k`` most probable correspondences (all N
      with ``top_k=None``, DGR's rule): ``geometry.ransac.ransac_rigid``, Open3D's RANSAC (checkers, scoring,
      exit bound) vectorised in numpy with its own generator, 5-10x faster than Open3D's on 1,000 pairs.
    - ``"ransac"``: Open3D ``registration_ransac_based_on_correspondence`` on the inliers (3-point
      samples, edge-length 0.9 and distance checkers, inlier distance ``distance_threshold``), its
      winner refitted by least squares on the correspondences it explains.
    - ``"fgr"``: Open3D ``registration_fgr_based_on_correspondence`` on the inliers.
    - ``"none"``: no transform (the network's filtering only).

    Args:
        source: float [N, 3], metres, source frame.
        target: float [N, 3], metres, target frame; row i pairs with ``source[i]``.
        probability: float [N] in [0, 1], inlier probability of each correspondence (e.g. the
            Predictor's output; all ones to use every correspondence).
        voxel_size: v in metres, > 0; sets the default inlier distance 2v.
        estimator: one of ``ESTIMATORS``.
        threshold: probability threshold in [0, 1].
        safeguard: fallback rule of ``"procrustes"``; None disables the fallback.
        ransac_iterations: maximum RANSAC hypotheses, >= 1.
        ransac_confidence: Open3D's early-exit confidence in (0, 1].
        distance_threshold: inlier distance of RANSAC / FGR in metres; None means ``2 * voxel_size``.
        seed: seeds the safeguard RANSAC's own numpy generator, and Open3D's process-wide random generator right
            before its RANSAC / FGR call, under a lock that serializes seeded calls
            (``geometry.estimators.open3d_registration``); None (the service's path) never touches the latter.

    Returns:
        ``RegistrationEstimate``; ``transform`` is None with a ``reason`` when nothing could be estimated.

    Raises:
        ValueError: on malformed arguments (shapes, NaN / inf, out-of-range values, unknown estimator).
    """
    pairs = Correspondences.checked(source, target)
    probability = checks.probabilities(probability, "probability", len(pairs))
    return estimate_correspondences(
        pairs, probability, voxel_size=voxel_size, estimator=estimator, threshold=threshold, safeguard=safeguard,
        ransac_iterations=ransac_iterations, ransac_confidence=ransac_confidence,
        distance_threshold=distance_threshold, seed=seed,
    )


def estimate_correspondences(pairs: Correspondences, probability: np.ndarray, *, voxel_size: float,
                             estimator: str = "procrustes", threshold: float = 0.5,
                             safeguard: Safeguard | None = Safeguard(), ransac_iterations: int = RANSAC_ITERATIONS,
                             ransac_confidence: float = RANSAC_CONFIDENCE, distance_threshold: float | None = None,
                             seed: int | None = None) -> RegistrationEstimate:
    """:func:`estimate_transform` on checked correspondences: the trusted internal path.

    The arrays are not checked again: ``pairs`` was checked when it was built (:meth:`Correspondences.checked`)
    and ``probability`` is float [N] in [0, 1] by contract (a ``Predictor``'s output for ``pairs``). The scalar
    options are checked as in :func:`estimate_transform`, which documents them.
    """
    source, target = pairs.source, pairs.target
    voxel = _positive(voxel_size, "voxel_size")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    try:
        threshold = float(threshold)
    except (TypeError, ValueError):
        raise ValueError(f"threshold must be a number in [0, 1], got {threshold!r}") from None
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be a number in [0, 1], got {threshold!r}")
    if int(ransac_iterations) < 1:
        raise ValueError(f"ransac_iterations must be >= 1, got {ransac_iterations}")
    if not 0.0 < float(ransac_confidence) <= 1.0:
        raise ValueError(f"ransac_confidence must lie in (0, 1], got {ransac_confidence}")
    distance = (
        DISTANCE_VOXELS * voxel
        if distance_threshold is None
        else _positive(distance_threshold, "distance_threshold")
    )

    n = len(source)
    inliers = np.flatnonzero(probability >= threshold).astype(np.int64)
    k = len(inliers)

    def result(transform, reason=None, used=estimator, trigger=None):
        if transform is None and reason is None:
            reason = f"{used} found no hypothesis consistent with {MIN_POINTS_RANSAC} correspondences"
        if transform is not None and not valid_rotation(transform):
            transform, reason = None, f"{used} returned an invalid transform"
        return RegistrationEstimate(transform, reason, inliers, k, used, trigger is not None, n, trigger)

    if estimator == "none":
        return result(None, "estimator 'none' requested: no transform")

    if estimator == "procrustes":
        weights = probability[inliers]
        trigger = None
        if safeguard is not None:
            bound = max(safeguard.min_weight_sum, safeguard.min_weight_fraction * n)
            if k < safeguard.min_inliers:
                trigger = f"{k} inliers < {safeguard.min_inliers}"
            elif weights.sum() < bound:
                trigger = f"inlier weight sum {weights.sum():.3g} < {bound:.3g}"
        if trigger is None and (k < MIN_POINTS_RANSAC or weights.sum() <= 0):
            return result(None, f"{k} correspondences with probability >= {threshold} (need >= 3)")
        if trigger is None and (
            degenerate_support(source[inliers], weights) or degenerate_support(target[inliers], weights)
        ):
            if safeguard is None:
                return result(None, "inlier correspondences are collinear: rotation not determined")
            trigger = "collinear inliers"
        if trigger is None:
            T, support = robust_procrustes(source[inliers], target[inliers], weights, distance)
            if safeguard is None:
                return result(T)
            bound = min(safeguard.min_support, safeguard.min_support_fraction * k)
            if support.sum() >= bound:
                return result(T)
            trigger = f"{support.sum()} inliers within {distance:.3g} m of the fit < {bound:.3g}"
        # Safeguard: RANSAC on every correspondence (DGR) or on the top_k most probable ones.
        if n < MIN_POINTS_RANSAC:
            return result(None, f"safeguard ({trigger}) but only {n} correspondences", "ransac", trigger)
        pool = slice(None)
        if safeguard.top_k is not None and n > safeguard.top_k:
            pool = np.sort(np.argsort(-probability, kind="stable")[: max(int(safeguard.top_k), MIN_POINTS_RANSAC)])
        T = ransac_rigid(source[pool], target[pool], distance, safeguard.ransac_iterations, ransac_confidence,
                         seed=seed)
        return result(T, None, "ransac", trigger)

    if k < MIN_POINTS_RANSAC:
        return result(None, f"{k} correspondences with probability >= {threshold} (need >= 3)")
    if estimator == "ransac":
        return result(
            ransac(source[inliers], target[inliers], distance, ransac_iterations, ransac_confidence, seed=seed)
        )
    return result(fgr(source[inliers], target[inliers], distance, seed=seed))


# ------------------------------------------------------------------------------------------ refinement


def refine_icp(
    source,
    target,
    T,
    voxel_size: float,
    *,
    target_normals=None,
    max_correspondence_distance: float | None = None,
    max_iterations: int = ICP_ITERATIONS,
) -> IcpRefinement:
    """Point-to-plane ICP (Open3D ``registration_icp``) with a Tukey kernel, started at ``T``.

    Runs at the working resolution: with ``target_normals`` (e.g. ``Matches.target_normals``) the clouds are
    used as given (``Matches.source_downsampled`` / ``target_downsampled``: nothing is recomputed); without,
    both are first downsampled at ``voxel_size`` and the target's normals estimated as FPFH does (radius
    2v, at most 30 neighbours). The Tukey biweight (scale ``ICP_TUKEY_VOXELS * v``) discounts the pairs
    in the part of the scans that do not overlap, and the iteration count is bounded.

    Args:
        source: float [Ns, 3], metres, source frame, Ns >= 1 (raw, or downsampled with ``target_normals``).
        target: float [Nt, 3], metres, target frame, Nt >= 1.
        T: initial ``T_target_source`` float [4, 4].
        voxel_size: v in metres, > 0.
        target_normals: float [Nt, 3] normals of ``target`` (any sign), or None to downsample and estimate.
        max_correspondence_distance: ICP pairing distance in metres; None means ``2 * voxel_size``
            (DGR's setting).
        max_iterations: ICP iterations at most, >= 1.

    Returns:
        ``IcpRefinement``; with no pair within the distance the transform stays ``T`` (fitness 0).

    Raises:
        ValueError: on malformed arguments (including a ``voxel_size`` too small for the clouds' extent).
    """
    source = checks.array(source, "source", columns=3, min_rows=1)
    target = checks.array(target, "target", columns=3, min_rows=1)
    T = _transform(T, "T")
    voxel = _positive(voxel_size, "voxel_size")
    distance = (
        DISTANCE_VOXELS * voxel
        if max_correspondence_distance is None
        else _positive(max_correspondence_distance, "max_correspondence_distance")
    )
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    normals = None
    if target_normals is None:
        source = voxel_downsample(source, voxel)
        target = voxel_downsample(target, voxel)
    else:
        normals = _points(target_normals, "target_normals")
        if len(normals) != len(target):
            raise ValueError(f"target_normals must have shape [{len(target)}, 3], got {normals.shape}")
    refined, fitness, rmse = icp_point_to_plane(
        source, target, T, distance, tukey_scale=ICP_TUKEY_VOXELS * voxel, max_iterations=int(max_iterations),
        target_normals=normals, normal_radius=NORMAL_RADIUS * voxel, normal_max_nn=NORMAL_MAX_NN,
    )
    if fitness == 0 or not valid_rotation(refined):
        return IcpRefinement(T.copy(), 0.0, 0.0)
    return IcpRefinement(refined, fitness, rmse)


# ------------------------------------------------------------------------------------------ end to end


@dataclass(frozen=True)
class PointcloudRegistration:
    """Result of ``register_pointclouds``.

    Attributes:
        transform: ``T_target_source`` float64 [4, 4] (after ICP when it ran), or None.
        matches: the FPFH correspondences.
        probability: float [K] the network's inlier probability per correspondence.
        estimate: what ``estimate_transform`` returned.
        icp: the ICP result, or None when ICP did not run.
        timing_ms: wall time per stage: ``features`` (downsample + FPFH), ``matching``, ``network``,
            ``estimate``, ``refine``, and ``total``, milliseconds.
    """

    transform: np.ndarray | None
    matches: Matches
    probability: np.ndarray
    estimate: RegistrationEstimate | None
    icp: IcpRefinement | None
    timing_ms: dict[str, float]


def register_pointclouds(
    source_cloud,
    target_cloud,
    voxel_size: float,
    predictor,
    *,
    estimator: str = "procrustes",
    threshold: float = 0.5,
    refine: bool = True,
    mutual: bool = False,
    seed: int | None = None,
) -> PointcloudRegistration:
    """Register two raw clouds in one call, the stages of ``POST /v1/registration/pointclouds`` in order.

    ``match_pointclouds`` (FPFH, exhaustive descriptor search) -> ``predictor``
    (one forward) -> ``estimate_transform`` -> ``refine_icp`` on the downsampled clouds with the FPFH normals.

    Args:
        source_cloud, target_cloud: float [N, 3], metres.
        voxel_size: v in metres, > 0.
        predictor: anything with ``predict(list[NetworkInput]) -> list[float [K]]`` (``hdcore.inference.Predictor``);
            its ``input_features`` (if it has them) say which features :func:`network_input` computes.
        estimator: one of ``ESTIMATORS``.
        threshold: inlier probability threshold (``default_threshold(checkpoint metadata)`` for a served model).
        refine: run ICP on the estimate.
        mutual: mutual nearest neighbours only.
        seed: Open3D's random seed before a RANSAC (safeguard).

    Returns:
        ``PointcloudRegistration``; ``transform`` None with ``estimate.reason`` when nothing was estimated
        (``estimate`` None when fewer than three correspondences were found).

    Raises:
        ValueError: on malformed clouds or arguments.
    """
    start = time.perf_counter()
    matches = match_pointclouds(source_cloud, target_cloud, voxel_size, mutual)
    timing = {"features": matches.timing_ms["downsample"] + matches.timing_ms["features"],
              "matching": matches.timing_ms["matching"]}
    if matches.num_correspondences < MIN_POINTS_RANSAC:
        timing["total"] = 1e3 * (time.perf_counter() - start)
        return PointcloudRegistration(None, matches, np.zeros(matches.num_correspondences), None, None, timing)
    began = time.perf_counter()
    pairs = Correspondences(matches.source_points, matches.target_points)  # checked by match_pointclouds
    item = network_input(pairs, voxel_size, features=getattr(predictor, "input_features", None))
    probability = np.clip(np.asarray(predictor.predict([item])[0], dtype=np.float64), 0.0, 1.0)
    timing["network"] = 1e3 * (time.perf_counter() - began)
    began = time.perf_counter()
    estimate = estimate_correspondences(pairs, probability, voxel_size=voxel_size, estimator=estimator,
                                        threshold=threshold, seed=seed)
    timing["estimate"] = 1e3 * (time.perf_counter() - began)
    transform, icp = estimate.transform, None
    if transform is not None and refine:
        began = time.perf_counter()
        icp = refine_icp(matches.source_downsampled, matches.target_downsampled, transform, voxel_size,
                         target_normals=matches.target_normals)
        transform = icp.transform
        timing["refine"] = 1e3 * (time.perf_counter() - began)
    timing["total"] = 1e3 * (time.perf_counter() - start)
    return PointcloudRegistration(transform, matches, probability, estimate, icp, timing)

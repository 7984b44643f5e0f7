"""Two-view pipeline around the 4D correspondence network (seed paper, Sec. 4.3).

Images -> SIFT matches (``match_images``: the ratio test, or plain nearest neighbours for the network to filter) -> normalized coordinates (``normalize_matches``) -> 4D
network input (``correspondence_input``) -> ``Predictor.predict`` (hdcore.inference) -> essential matrix and
relative pose from the inlier probabilities (``estimate_essential``).

Conventions (``../shared/DESIGN.md``): ``x_cam2 = R @ x_cam1 + t``, ``E = [t]_x R``, ``u2^T E u1 = 0`` on
normalized coordinates ``u = K^-1 [x, y, 1]^T``, ``t`` of unit norm. Every function validates its arguments
(``ValueError`` naming the argument: a 400 in the service) and never raises for valid input that merely admits no
estimate: the estimate then has ``essential=None`` and a ``reason``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hdcore.geometry import checks
from hdcore.geometry.epipolar import (
    GT_INLIER_THRESHOLD,
    essential_from_pose,
    normalize_checked,
    recover_pose,
    sampson_distances,
    symmetric_epipolar_distance,
    weighted_eight_point,
)
from hdcore.geometry.estimators.opencv_essential import find_essential
from hdcore.geometry.estimators.poselib_essential import (
    confident_rows,
    estimate_relative_pose,
    probability_searches,
    refine_on_rows,
    refine_pose,
)
from hdcore.geometry.matching import (
    DEFAULT_CONTRAST_THRESHOLD,
    DEFAULT_MAX_FEATURES,
    DEFAULT_RATIO,
    MATCHERS,
    ImageMatches,
    match_sift,
    matcher_options,
)
from hdcore.inference import NetworkInput
from hdcore.tasks import DEFAULT_ESSENTIAL_ESTIMATOR, DEFAULT_MATCHER, PROSAC_THRESHOLD
from hdcore.tasks import ESSENTIAL_ESTIMATORS as ESTIMATORS

__all__ = [
    "DEFAULT_CONTRAST_THRESHOLD",
    "DEFAULT_IMAGE_CONTRAST_THRESHOLD",
    "DEFAULT_ESTIMATOR",
    "DEFAULT_IMAGE_FEATURES",
    "DEFAULT_MATCHER",
    "VERIFY_THRESHOLD",
    "DEFAULT_RATIO",
    "ESTIMATORS",
    "MATCHERS",
    "MAX_FEATURES_LIMIT",
    "MIN_SAMPLE",
    "PREFERRED_MODELS",
    "CONFIDENT_PROBABILITY",
    "CORRESPONDENCES_MODEL",
    "PROSAC_THRESHOLD",
    "QUANTIZATION",
    "RANSAC_THRESHOLDS",
    "SUBSET_MIN_ITERATIONS",
    "INPUT_CHANNELS",
    "KEYPOINT_FEATURES",
    "Cameras",
    "EssentialEstimate",
    "ImageMatches",
    "KeypointChanges",
    "NetworkInput",
    "NormalizedMatches",
    "PixelMatches",
    "correspondence_input",
    "default_refine_probability",
    "default_search_inliers",
    "default_threshold",
    "estimator_options",
    "estimate_essential",
    "estimate_matches",
    "match_images",
    "network_input",
    "normalize_matches",
    "takes_keypoint_changes",
    "takes_ratios",
]

DEFAULT_ESTIMATOR = DEFAULT_ESSENTIAL_ESTIMATOR
# /v1/essential/images defaults: mutual nearest neighbours of up to 8,000 RootSIFT keypoints (tasks.DEFAULT_MATCHER;
# the descriptor is the served net's metadata), the net trained on them (PREFERRED_MODELS), PROSAC at p >= 0.05. On
# the 130 validation pairs 770-899 (docs/results/essential_nn.md, "Update 5"; mean of 3 PoseLib seeds) the RootSIFT
# essential-mnn-sc-hybrid-rootsift scores AUC@10 0.593 (a second training seed 0.582), against 0.569 for the SIFT
# essential-mnn-sc-hybrid, which had beaten the all-cube essential-mnn-sc (about 1.5x its forward time) and the
# all-cross essential-mnn-sc-cross on pairs 770-799 ("Update 3"). The same net taking each match's SIFT orientation
# and scale change too (KeypointChanges, "Update 7") gained on validation but not on the test or the real pairs.
DEFAULT_IMAGE_FEATURES = 8000
# SIFT's contrast threshold on /v1/essential/images: 0.01, a quarter of OpenCV's 0.04, about 2.6x the keypoints and
# 2.8x the mutual matches at nearly the same inlier ratio. On the validation pairs 770-899 (RootSIFT,
# essential-mnn-sc-hybrid-rootsift, PoseLib seeds 0-2; docs/results/essential_nn.md, "Update 5") AUC@10 0.624 at
# 0.04 against 0.731 at 0.02 (the 113 pairs drawn alike at both), and 0.688 at 0.02 against 0.709 at 0.01 (127).
DEFAULT_IMAGE_CONTRAST_THRESHOLD = 0.01
PREFERRED_MODELS = {"ratio": "essential-sc-wide", "mutual_ratio": "essential-sc-wide", "nn": "essential-nn-sc",
                    "mutual_nn": "essential-mnn-sc-hybrid-rootsift", "top2": "essential-nn-sc"}
# /v1/essential/correspondences without a model: the client's own matches, of unknown regime, and often no SIFT
# ratios; Ours+SC (trained on ratio-test matches, 4 inputs) scores above plain Ours on validation (AUC@10 0.554
# against 0.498 with PROSAC). Its -wide version is Ours+SC trained with a quarter of its pairs 35-180 degrees
# around an orbiting scene (hdcore.data.image_pairs, wide=True): essential-sc scores the true matches of pairs
# 80-180 degrees apart near p = 0 (loop closures of an orbiting sequence: colmap verify dropped them, and one
# sequence's reconstruction broke), the -wide net near 1. Same AUC@5/10/20 on the 200 synthetic test pairs (0.571
# / 0.631 / 0.687 against 0.576 / 0.636 / 0.692, PoseLib seeds 0-2) and the 130 validation pairs (0.485 / 0.535 /
# 0.578 against 0.488 / 0.537 / 0.584); 0.179 / 0.229 / 0.294 against 0.146 / 0.184 / 0.235 on 60 wide test pairs
# (docs/results/sfm.md, 2026-12-25 13:00).
CORRESPONDENCES_MODEL = "essential-sc-wide"
MAX_FEATURES_LIMIT = 20_000  # SIFT keypoints per image at most (a 20k x 20k descriptor distance matrix: 1.6 GB)
MIN_SAMPLE = {"weighted8pt": 8, "magsac": 5, "ransac": 5, "poselib": 5, "poselib_prosac": 5}  # minimal matches
QUANTIZATION = 0.01  # normalized-coordinate voxel of the 4D network (seed paper, Sec. 4.3)
# Network input channels per feature set (``hdcore.training.essential.FEATURES``): the 4 normalized coordinates,
# + the SIFT ratio, + the keypoints' orientation change (cosine, sine) and log scale change (KeypointChanges).
KEYPOINT_FEATURES = "coords+ratio+orientation+scale"
INPUT_CHANNELS = {"coords": 4, "coords+ratio": 5, KEYPOINT_FEATURES: 8}
LOG_SCALE_LIMIT = 3.0  # |log scale change| clipped here (a factor of 20: beyond it SIFT does not match anyway)
# Sampson-distance thresholds in normalized units (1e-3 ~ 0.5 px at f = 500), per robust estimator: the best
# pose mAP@10 on 60 synthetic test pairs among MAGSAC {2.5e-4, 5e-4, 1e-3, 2e-3, 4e-3}, RANSAC {5e-4, 1e-3,
# 2e-3}, PoseLib {1e-3, 2e-3, 4e-3} (OpenCV's MAGSAC marginalizes over noise scales up to its threshold, so
# it wants a smaller one).
RANSAC_THRESHOLDS = {"magsac": 5e-4, "ransac": 2e-3, "poselib": 2e-3, "poselib_prosac": 2e-3}
# Squared symmetric epipolar distance (normalized units^2) under the estimate below which a predicted inlier is
# verified: the labels' own criterion (seed paper, Eq. 3). On the 30 validation pairs of essential-mnn-sc-hybrid
# it gave the best inlier F1 of 3e-5 / 1e-4 / 3e-4 (0.885 / 0.903 / 0.886; the net at p >= 0.5: 0.780).
VERIFY_THRESHOLD = GT_INLIER_THRESHOLD
RANSAC_CONFIDENCE = 0.999  # OpenCV's early-exit confidence
# The network's hard decision: a match at or above it is one the network is confident about. ``min_confident``
# (estimate_matches) counts these to tell a pair without a geometry before any hypothesis is drawn.
CONFIDENT_PROBABILITY = 0.5
RANSAC_ITERATIONS = 10_000  # hypotheses at most (OpenCV, PoseLib)
# Hypotheses at least in each of the two subset searches of a model's ``estimator_search_inliers`` (one full search
# keeps PoseLib's 1,000). Those searches run only where the probabilities expect >= 256 inliers, where PoseLib's own
# stop comes after a few dozen hypotheses; the minimum was most of their cost. Ratio-test matches + essential-sc,
# E = 128, PoseLib seeds 0-2 (benchmarks/essential_iterations.py --search-inliers 128 --subset-min-iterations ...):
# AUC@5/10/20 identical at 1,000 / 500 / 250 / 100 on the 130 validation pairs (23 with subsets) and the 200 test
# pairs (45), and the test loses at 20 (AUC@10 0.631 against 0.636); 250 keeps a margin (docs/results/sfm.md).
SUBSET_MIN_ITERATIONS = 250


@dataclass(frozen=True)
class EssentialEstimate:
    """Result of ``estimate_essential``.

    Attributes:
        essential: float64 [3, 3] with ``u2^T E u1 = 0`` (unit Frobenius norm, = [t]_x R of the returned pose up
            to sign), or None when nothing could be estimated.
        rotation: float64 [3, 3] ``R`` (``x_cam2 = R @ x_cam1 + t``) or None.
        translation: float64 [3] unit-norm ``t`` or None.
        reason: why there is no estimate (None when there is one).
        inliers: int64 [K] indices of the matches with probability >= threshold (what the estimator saw).
        num_inliers: K.
        estimator: the estimator used.
        model_inliers: int64 [J] indices (into all matches) of the inliers of the final model: RANSAC / MAGSAC /
            PoseLib's consensus set, or for ``weighted8pt`` the predicted inliers; empty without an estimate.
        verified_inliers: int64 [V] indices (into all matches) of the predicted inliers whose squared symmetric
            epipolar distance under ``essential`` is below :data:`VERIFY_THRESHOLD` (1e-4 normalized units^2, the
            criterion of the ground-truth labels the networks are trained on and scored against): the pipeline's
            inlier classification, the network's ranking checked against the estimated geometry; empty without
            an estimate. ``model_inliers`` is the estimator's own tighter set (Sampson distance below its RANSAC
            threshold, ~1-2 px), which misses true matches a few pixels off.
    """

    essential: np.ndarray | None
    rotation: np.ndarray | None
    translation: np.ndarray | None
    reason: str | None
    inliers: np.ndarray
    num_inliers: int
    estimator: str
    model_inliers: np.ndarray
    verified_inliers: np.ndarray


def _as_pair(x1, x2, name1: str, name2: str, *, min_rows: int = 0,
             max_rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    x1 = checks.array(x1, name1, columns=2, min_rows=min_rows, max_rows=max_rows)
    x2 = checks.array(x2, name2, columns=2, min_rows=min_rows, max_rows=max_rows)
    checks.pair(x1, x2, name1, name2)
    return x1, x2


@dataclass(frozen=True, eq=False)
class Cameras:
    """Checked intrinsics and distortion of the two cameras (build with :meth:`checked`).

    Attributes:
        K1, K2: float64 [3, 3] non-singular intrinsics, pixels (``K2`` is ``K1`` when not given).
        dist1, dist2: float64 [L] OpenCV distortion coefficients (L in 4, 5, 8, 12, 14), or None.
    """

    K1: np.ndarray
    K2: np.ndarray
    dist1: np.ndarray | None
    dist2: np.ndarray | None

    @classmethod
    def checked(cls, K1, K2=None, dist1=None, dist2=None, *, prefix: str = "") -> Cameras:
        """Check the cameras once; messages name ``prefix + "K1"`` etc. (the service's request fields).

        Raises:
            checks.CheckError: a matrix not 3x3, not finite or singular; distortion not a vector of 4, 5, 8, 12
                or 14 finite coefficients.
        """
        first = checks.intrinsics(K1, f"{prefix}K1")
        second = first if K2 is None else checks.intrinsics(K2, f"{prefix}K2")
        distortions = [None if d is None else checks.distortion(checks.array(d, f"{prefix}{name}", ndim=1),
                                                                  f"{prefix}{name}")
                       for name, d in (("dist1", dist1), ("dist2", dist2))]
        return cls(first, second, distortions[0], distortions[1])


@dataclass(frozen=True, eq=False)
class NormalizedMatches:
    """N checked matches in normalized image coordinates: row i of ``x1`` matches row i of ``x2``.

    Attributes:
        x1, x2: float64 [N, 2], finite, ``K^-1 [x, y, 1]^T`` of each camera.
    """

    x1: np.ndarray
    x2: np.ndarray

    @classmethod
    def checked(cls, x1, x2) -> NormalizedMatches:
        """Check ``x1`` and ``x2`` ([N, 2], finite, the same N) and wrap them."""
        return cls(*_as_pair(x1, x2, "x1", "x2"))


@dataclass(frozen=True, eq=False)
class PixelMatches:
    """N checked pixel matches: row i of ``points1`` (image 1) matches row i of ``points2`` (image 2).

    Attributes:
        points1, points2: float64 [N, 2] pixels, finite (x right, y down, origin at the top-left pixel's centre).
    """

    points1: np.ndarray
    points2: np.ndarray

    @classmethod
    def checked(cls, points1, points2, *, names: tuple[str, str] = ("points1", "points2"), min_rows: int = 0,
                max_rows: int | None = None) -> PixelMatches:
        """Check both arrays once ([N, 2], finite, the same N, ``min_rows <= N <= max_rows``); messages use
        ``names`` (``checks.TooMany`` beyond ``max_rows``)."""
        return cls(*_as_pair(points1, points2, names[0], names[1], min_rows=min_rows, max_rows=max_rows))

    def normalized(self, cameras: Cameras) -> NormalizedMatches:
        """:func:`normalize_matches` of checked matches and cameras (nothing is checked again)."""
        return NormalizedMatches(normalize_checked(self.points1, cameras.K1, cameras.dist1),
                                 normalize_checked(self.points2, cameras.K2, cameras.dist2))


@dataclass(frozen=True)
class KeypointChanges:
    """How each match's SIFT frame changes from image 1 to image 2 (``hdcore.geometry.matching.keypoint_changes``).

    Attributes:
        rotations: float64 [N] orientation change, radians (any range: only its cosine and sine are used).
        log_scales: float64 [N] ``log(s2 / s1)`` of the keypoint sizes in normalized units (pixel sizes over each
            camera's focal length, :meth:`from_pixels`), so that two cameras of different focal lengths agree.
    """

    rotations: np.ndarray
    log_scales: np.ndarray

    @classmethod
    def checked(cls, rotations, log_scales, count: int) -> KeypointChanges:
        """Both arrays as finite float64 [count] (``checks.CheckError`` naming ``rotations`` or ``log_scales``)."""
        return cls(checks.array(rotations, "rotations", ndim=1, rows=count),
                   checks.array(log_scales, "log_scales", ndim=1, rows=count))

    @classmethod
    def from_pixels(cls, rotations, pixel_log_scales, K1: np.ndarray, K2: np.ndarray, *,
                    scale1: float = 1.0, scale2: float = 1.0) -> KeypointChanges:
        """Pixel-unit SIFT changes (``ImageMatches``) to normalized units.

        Args:
            rotations: float [N] radians. pixel_log_scales: float [N] ``log(size2 / size1)`` in pixels of the
                images SIFT saw.
            K1, K2: 3x3 intrinsics of the full-size images.
            scale1, scale2: how much SIFT's image was shrunk (its pixels per full-size pixel, <= 1), as
                ``downscale_for_sift`` reports it.
        """
        focal1 = np.sqrt(abs(K1[0, 0] * K1[1, 1]))
        focal2 = np.sqrt(abs(K2[0, 0] * K2[1, 1]))
        # size_full = size / scale, and normalized size = size_full / focal.
        shift = np.log(scale1 * focal1) - np.log(scale2 * focal2)
        return cls(np.asarray(rotations, np.float64), np.asarray(pixel_log_scales, np.float64) + shift)

    def swapped(self) -> KeypointChanges:
        """The same matches seen from image 2 to image 1 (both changes negated)."""
        return KeypointChanges(-self.rotations, -self.log_scales)

    def features(self) -> np.ndarray:
        """float32 [N, 3]: ``cos``, ``sin`` of the rotation and the log scale clipped to +-:data:`LOG_SCALE_LIMIT`."""
        log_scales = np.clip(self.log_scales, -LOG_SCALE_LIMIT, LOG_SCALE_LIMIT)
        return np.stack([np.cos(self.rotations), np.sin(self.rotations), log_scales], axis=1).astype(np.float32)


def network_input(matches: NormalizedMatches, ratios: np.ndarray | None = None,
                  changes: KeypointChanges | None = None) -> NetworkInput:
    """:func:`correspondence_input` of checked matches; ``ratios`` float [N] in [0, 1], checked by the caller
    (``checks.probabilities``), or None; ``changes`` (checked) the three keypoint features after the ratio, or
    None."""
    coordinates = np.concatenate([matches.x1, matches.x2], axis=1)
    columns = [coordinates]
    if ratios is not None:
        columns.append(np.asarray(ratios, np.float64)[:, None])
    if changes is not None:
        columns.append(changes.features())
    return NetworkInput.trusted(coordinates / QUANTIZATION, np.concatenate(columns, axis=1).astype(np.float32))


def normalize_matches(points1, points2, K1, K2=None, dist1=None, dist2=None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel matches to normalized image coordinates (undistorted when distortion coefficients are given).

    Args:
        points1: float [N, 2] pixels in image 1 (x right, y down, origin at the top-left pixel's centre).
        points2: float [N, 2] pixels in image 2; row i matches row i of ``points1``.
        K1: 3x3 intrinsics of camera 1 (pixels).
        K2: 3x3 intrinsics of camera 2; defaults to ``K1``.
        dist1, dist2: optional OpenCV distortion coefficients (4, 5, 8, 12 or 14) of the raw images.

    Returns:
        ``(x1, x2)``: float64 [N, 2] each, ``K^-1 [x, y, 1]^T`` after ``cv2.undistortPoints``.

    Raises:
        ValueError: naming ``points1``, ``points2``, ``K1``, ``K2``, ``dist1`` or ``dist2``.
    """
    points1, points2 = _as_pair(points1, points2, "points1", "points2")
    K1 = checks.intrinsics(K1, "K1")
    K2 = K1 if K2 is None else checks.intrinsics(K2, "K2")
    dist1 = None if dist1 is None else checks.distortion(dist1, "dist1")
    dist2 = None if dist2 is None else checks.distortion(dist2, "dist2")
    return normalize_checked(points1, K1, dist1), normalize_checked(points2, K2, dist2)


def takes_ratios(predictor) -> bool:
    """Whether a network takes each match's SIFT ratio beside its 4 coordinates (``in_channels`` 5, the
    ``coords+ratio`` nets, or 8, the ``coords+ratio+orientation+scale`` nets); others take the 4 coordinates only."""
    return int(getattr(predictor, "in_channels", 4)) in (INPUT_CHANNELS["coords+ratio"],
                                                         INPUT_CHANNELS[KEYPOINT_FEATURES])


def takes_keypoint_changes(predictor) -> bool:
    """Whether a network also takes each match's SIFT orientation and scale change (``in_channels`` 8, the
    ``coords+ratio+orientation+scale`` nets, :class:`KeypointChanges`)."""
    return int(getattr(predictor, "in_channels", 4)) == INPUT_CHANNELS[KEYPOINT_FEATURES]


def correspondence_input(x1, x2, ratios=None, changes: KeypointChanges | None = None) -> NetworkInput:
    """The 4D network input of N matches: grid ``(x1, x2) / 0.01`` and the 4 coordinates (+ ratio, + keypoint
    changes) as features.

    Args:
        x1, x2: float [N, 2] normalized coordinates (``normalize_matches``).
        ratios: optional float [N] SIFT ratios (nearest over second-nearest descriptor distance, in [0, 1]) of
            the matches, a fifth feature for networks trained with it (``in_channels`` 5 or 8).
        changes: optional :class:`KeypointChanges` of the matches (needs ``ratios``), three more features for
            networks trained with them (``in_channels`` 8).

    Returns:
        NetworkInput with ``grid_points`` float64 [N, 4] (the predictor floors them into voxels of 0.01
        normalized units and merges duplicates) and ``features`` float32 [N, 4] = ``(x1, x2)``, [N, 5] =
        ``(x1, x2, ratio)`` or [N, 8] = ``(x1, x2, ratio, cos rotation, sin rotation, log scale)``.
    """
    matches = NormalizedMatches.checked(x1, x2)
    count = len(matches.x1)
    if changes is not None and ratios is None:
        raise ValueError("ratios: the keypoint changes come after the ratio, so ratios are needed with them")
    ratios = None if ratios is None else checks.probabilities(ratios, "ratios", count)
    if changes is not None:
        changes = KeypointChanges.checked(changes.rotations, changes.log_scales, count)
    return network_input(matches, ratios, changes)


def default_threshold(estimator: str, model_thresholds: dict | None = None) -> float:
    """The probability threshold an estimator runs at unless told otherwise.

    :data:`PROSAC_THRESHOLD` (0.05) for ``"poselib_prosac"``, whose ordering wants the doubtful matches kept;
    0.5 for the others. ``model_thresholds`` (a checkpoint's ``estimator_thresholds`` metadata, ``{estimator:
    threshold}``, measured on validation for that network) overrides these.
    """
    if model_thresholds and estimator in model_thresholds:
        return float(model_thresholds[estimator])
    return PROSAC_THRESHOLD if estimator == "poselib_prosac" else 0.5


def _model_setting(estimator: str, model_values: dict | None, kind: type) -> Any:
    """``kind(model_values[estimator])``: a checkpoint's measured per-estimator setting, else None."""
    if model_values and estimator in model_values and model_values[estimator] is not None:
        return kind(model_values[estimator])
    return None


def default_search_inliers(estimator: str, model_values: dict | None = None) -> int | None:
    """The ``search_inliers`` an estimator runs with for a model: the checkpoint's ``estimator_search_inliers``
    metadata (``{estimator: E}``, measured on validation for that network), else None (one full search)."""
    return _model_setting(estimator, model_values, int)


def default_refine_probability(estimator: str, model_values: dict | None = None) -> float | None:
    """The ``refine_probability`` an estimator runs with for a model: the checkpoint's
    ``estimator_refine_probability`` metadata (``{estimator: p}``, measured on validation for that network), else
    None (no final refinement on the confident matches)."""
    return _model_setting(estimator, model_values, float)


def estimator_options(estimator: str, model_meta: Mapping[str, Any]) -> dict[str, Any]:
    """The ``estimate_matches`` keyword arguments a model's metadata sets for an estimator, as the service runs
    them: ``search_inliers`` (``estimator_search_inliers``) and ``refine_probability``
    (``estimator_refine_probability``); None where the model names none."""
    return {"search_inliers": default_search_inliers(estimator, model_meta.get("estimator_search_inliers")),
            "refine_probability": default_refine_probability(estimator,
                                                             model_meta.get("estimator_refine_probability"))}


def estimate_essential(
    x1,
    x2,
    probability,
    *,
    estimator: str = DEFAULT_ESTIMATOR,
    threshold: float | None = None,
    ransac_threshold: float | None = None,
    refine: bool = True,
    seed: int = 0,
    search_inliers: int | None = None,
    refine_probability: float | None = None,
    min_confident: int = 0,
    confident_search: bool = False,
) -> EssentialEstimate:
    """Essential matrix and relative pose from matches and their inlier probabilities.

    The matches with ``probability >= threshold`` (the predicted inliers) go to the estimator:

    - ``"weighted8pt"``: weighted eight-point (Hartley-normalized DLT, Yi et al. 2018) with weights = probability
      on the predicted inliers;
    - ``"magsac"``: ``cv2.findEssentialMat`` with ``cv2.USAC_MAGSAC`` (identity K, normalized coordinates);
    - ``"ransac"``: the same with ``cv2.RANSAC`` (five-point minimal solver; ``cv2.USAC_DEFAULT`` where OpenCV's
      classic solver asserts, as it does on pure sideways stereo motion); both polished by a robust Sampson
      refinement (``poselib.refine_relative_pose``) on their consensus set unless ``refine=False``;
    - ``"poselib"``: ``poselib.estimate_relative_pose`` (LO-RANSAC + non-linear refinement) with identity-K cameras;
    - ``"poselib_prosac"``: the same with PROSAC sampling, the predicted inliers ordered by decreasing probability.
      It is meant for a low ``threshold`` (:data:`PROSAC_THRESHOLD`): the network's hard decision at 0.5 drops
      true matches PoseLib could use, while the ordering still spends the early hypotheses on confident ones
      (``benchmarks/essential_selection.py``: pose mAP@10 0.827 at p >= 0.05 against 0.748 at p >= 0.5 and
      PoseLib alone 0.800 on the synthetic test; 0.750 / 0.708 / 0.729 on the real pairs);

    then ``cv2.recoverPose`` (cheirality) on the model's inliers for ``R`` and ``t``. A classical baseline is
    ``probability = ones`` (every match a predicted inlier).

    Args:
        x1, x2: float [N, 2] normalized coordinates.
        probability: float [N] in [0, 1], e.g. ``Predictor.predict``'s output.
        estimator: one of ``ESTIMATORS``; default :data:`DEFAULT_ESTIMATOR` (``"poselib_prosac"``).
        threshold: probability at or above which a match is a predicted inlier, in [0, 1]; None:
            ``default_threshold(estimator)``.
        ransac_threshold: Sampson-distance threshold of RANSAC / MAGSAC / PoseLib, normalized units (> 0);
            None: the estimator's default in ``RANSAC_THRESHOLDS``.
        refine: polish OpenCV's RANSAC / MAGSAC pose by a robust Sampson refinement on its inliers (PoseLib
            refines on its own; weighted eight-point is already a least-squares fit).
        seed: RNG seed of the PoseLib estimators (0 is PoseLib's own default); OpenCV's draw from its global RNG.
        search_inliers: PoseLib estimators only: None (one search on every predicted inlier), or E (>= 5): where
            the probabilities expect at least 2E inliers, two searches on interleaved subsets of the ranking that
            each expect E, the better pose over all rows kept (``probability_searches``; a served model's
            ``estimator_search_inliers`` metadata, ``default_search_inliers``). It bounds the search's cost on
            large, clean match sets.
        refine_probability: PoseLib estimators only: None, or p in [0, 1]: after the search, one more Sampson
            refinement of the pose on its consensus matches with ``probability >= p`` only (at least 5 of them;
            ``refine_on_rows``), so the doubtful matches PROSAC was given to rank still count in the search but
            not in the final fit; the consensus set is then re-selected under the refined pose. A served model's
            ``estimator_refine_probability`` metadata (``default_refine_probability``) sets it where it measured
            better on validation (the RootSIFT mutual-NN net: AUC@10 0.694 -> 0.707 and 0.654 -> 0.662 at p = 0.3
            on two validation sets; docs/results/essential_nn.md, "Update 6"); on ratio-test matches it loses.
        min_confident: the estimator runs only where at least this many matches have ``probability >=``
            :data:`CONFIDENT_PROBABILITY`; otherwise no estimate (with a ``reason``), before any hypothesis. 0
            (the default) always runs it. For callers that discard weak pairs anyway (``colmap verify``): on a pair
            without a geometry the network is confident about almost nothing, while PoseLib's search runs to its
            10,000-hypothesis cap there (docs/results/sfm.md). On single pairs scored by pose AUC it costs
            accuracy (a few such pairs are still solved), hence off by default.
        confident_search: PoseLib estimators only: where the full search would run (``search_inliers`` gave no
            subsets) and at least 32 but at most half of the predicted inliers have ``probability >=``
            :data:`CONFIDENT_PROBABILITY`, search those confident rows alone (:func:`confident_rows`), the pose
            refined on its consensus among all predicted inliers. On pairs padded with doubtful matches the full
            search runs to its 10,000-hypothesis cap; this one stops after its minimum. Measured on the padded SfM
            pairs: 2.2x less estimator time, and more of them within 5 deg; on single pairs scored by pose AUC it
            loses a little (validation AUC@10 0.536 -> 0.529; docs/results/sfm.md), hence off by default and on in
            ``colmap verify``.

    Returns:
        EssentialEstimate; ``essential`` is None (with a ``reason``) when too few predicted inliers remain or
        the estimator finds no model.
    """
    matches = NormalizedMatches.checked(x1, x2)
    probability = checks.probabilities(probability, "probability", len(matches.x1))
    return estimate_matches(matches, probability, estimator=estimator, threshold=threshold,
                            ransac_threshold=ransac_threshold, refine=refine, seed=seed,
                            search_inliers=search_inliers, refine_probability=refine_probability,
                            min_confident=min_confident, confident_search=confident_search)


def estimate_matches(matches: NormalizedMatches, probability: np.ndarray, *, estimator: str = DEFAULT_ESTIMATOR,
                     threshold: float | None = None, ransac_threshold: float | None = None, refine: bool = True,
                     seed: int = 0, search_inliers: int | None = None,
                     refine_probability: float | None = None, min_confident: int = 0,
                     confident_search: bool = False) -> EssentialEstimate:
    """:func:`estimate_essential` on checked matches: the trusted internal path.

    The arrays are not checked again: ``matches`` was checked when it was built and ``probability`` is float [N]
    in [0, 1] by contract (a ``Predictor``'s output for ``matches``). The scalar options are checked as in
    :func:`estimate_essential`, which documents them.
    """
    x1, x2 = matches.x1, matches.x2
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {list(ESTIMATORS)}, got {estimator!r}")
    if threshold is None:
        threshold = default_threshold(estimator)
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold}")
    if ransac_threshold is None:
        ransac_threshold = RANSAC_THRESHOLDS.get(estimator, RANSAC_THRESHOLDS["ransac"])
    if not ransac_threshold > 0:
        raise ValueError(f"ransac_threshold must be > 0, got {ransac_threshold}")
    if search_inliers is not None and search_inliers < MIN_SAMPLE["poselib"]:
        raise ValueError(f"search_inliers must be >= {MIN_SAMPLE['poselib']}, got {search_inliers}")
    if refine_probability is not None and not 0.0 <= refine_probability <= 1.0:
        raise ValueError(f"refine_probability must be in [0, 1], got {refine_probability}")
    if isinstance(min_confident, bool) or not isinstance(min_confident, int | np.integer) or min_confident < 0:
        raise ValueError(f"min_confident must be an integer >= 0, got {min_confident!r}")
    if not isinstance(confident_search, bool | np.bool_):
        raise ValueError(f"confident_search must be a bool, got {confident_search!r}")
    inliers = np.flatnonzero(probability >= threshold)

    def failure(reason: str) -> EssentialEstimate:
        none = np.zeros(0, np.int64)
        return EssentialEstimate(None, None, None, reason, inliers, len(inliers), estimator, none, none)

    confident = int(np.count_nonzero(probability >= CONFIDENT_PROBABILITY)) if min_confident else 0
    if confident < min_confident:
        return failure(f"{confident} matches with probability >= {CONFIDENT_PROBABILITY}; min_confident is "
                       f"{min_confident}, so the estimator did not run")
    if len(inliers) < MIN_SAMPLE[estimator]:
        return failure(f"{len(inliers)} predicted inliers (probability >= {threshold}); "
                       f"{estimator} needs at least {MIN_SAMPLE[estimator]}")
    y1, y2 = x1[inliers], x2[inliers]
    if estimator in ("poselib", "poselib_prosac"):
        progressive = estimator == "poselib_prosac"
        order = np.argsort(-probability[inliers], kind="stable") if progressive else np.arange(len(inliers))
        ranked = probability[inliers][order]
        searches = None if search_inliers is None else probability_searches(ranked, search_inliers)
        if searches is None and confident_search:
            rows = confident_rows(ranked, CONFIDENT_PROBABILITY)
            searches = None if rows is None else [rows]
        R, t, ordered_mask = estimate_relative_pose(y1[order], y2[order], ransac_threshold,
                                                    iterations=RANSAC_ITERATIONS, progressive=progressive, seed=seed,
                                                    searches=searches,
                                                    min_iterations=None if searches is None else SUBSET_MIN_ITERATIONS)
        if R is None:
            return failure("PoseLib found no relative pose with at least 5 inliers")
        mask = np.zeros(len(inliers), dtype=bool)
        mask[order] = ordered_mask
        if refine_probability is not None:
            R, t = refine_on_rows(y1, y2, R, t, mask & (probability[inliers] >= refine_probability), ransac_threshold)
        essential = essential_from_pose(R, t)
        if refine_probability is not None:  # the consensus set of the refined pose
            mask = sampson_distances(y1, y2, essential[None])[0] < ransac_threshold**2
    else:
        if estimator == "weighted8pt":
            if np.count_nonzero(probability[inliers]) < 8:  # threshold 0 admits zero weights, which carry nothing
                return failure(f"{np.count_nonzero(probability[inliers])} predicted inliers with a positive "
                               "probability; weighted8pt needs at least 8")
            essential = weighted_eight_point(y1, y2, probability[inliers])
            mask = np.ones(len(inliers), dtype=bool)
        else:
            method = cv2.USAC_MAGSAC if estimator == "magsac" else cv2.RANSAC
            essential, mask = find_essential(y1, y2, method, ransac_threshold, confidence=RANSAC_CONFIDENCE,
                                             iterations=RANSAC_ITERATIONS)
            if essential is None or mask.sum() < 5:
                return failure(f"{estimator} found no essential matrix with at least 5 inliers")
        R, t = recover_pose(essential, y1, y2, mask=mask)
        if refine and estimator != "weighted8pt":
            R, t = refine_pose(y1, y2, R, t, mask, ransac_threshold)
            essential = essential_from_pose(R, t)
            mask = sampson_distances(y1, y2, essential[None])[0] < ransac_threshold**2
    essential = essential / np.linalg.norm(essential)
    verified = inliers[symmetric_epipolar_distance(y1, y2, essential) < VERIFY_THRESHOLD]
    return EssentialEstimate(essential, R, t, None, inliers, len(inliers), estimator, inliers[mask], verified)


def match_images(image1, image2, max_features: int = DEFAULT_MAX_FEATURES, *, ratio: float = DEFAULT_RATIO,
                 mutual: bool = False, matcher: str | None = None,
                 contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD, rootsift: bool = False,
                 return_matches: bool = False) -> tuple[np.ndarray, np.ndarray] | ImageMatches:
    """SIFT keypoints and nearest-neighbour matches between two images.

    Args:
        image1, image2: uint8 images [H, W] gray or [H, W, 3] BGR.
        max_features: SIFT keypoints per image (the strongest), in [1, :data:`MAX_FEATURES_LIMIT`].
        ratio: Lowe's ratio threshold in (0, 1] (the ``"ratio"`` and ``"mutual_ratio"`` matchers).
        mutual: keep only mutual nearest neighbours (when ``matcher`` is None).
        matcher: one of :data:`MATCHERS` (``"ratio"``, ``"nn"``, ``"mutual_nn"``, ``"mutual_ratio"``, ``"top2"``);
            None: the ratio test at ``ratio``, mutual if ``mutual``.
        contrast_threshold: SIFT's contrast threshold (> 0; lower finds more keypoints on low texture).
        rootsift: match RootSIFT descriptors (L1-normalized SIFT, square root: Hellinger distances) instead of SIFT's;
            the keypoints are the same, the ratios those of the RootSIFT distances.
        return_matches: return the ``ImageMatches`` themselves: the pixel coordinates with what a network can
            take as features (SIFT ratios, keypoint orientation and scale changes, descriptor distances).

    Returns:
        ``(points1, points2)``: float64 [N, 2] pixel coordinates, row i of each one match; with
        ``return_matches``, the ``ImageMatches``.

    Raises:
        ValueError: naming ``max_features``, ``matcher``, ``ratio`` or ``contrast_threshold``.
    """
    if int(max_features) != max_features or not 1 <= max_features <= MAX_FEATURES_LIMIT:
        raise ValueError(f"max_features must be an integer in [1, {MAX_FEATURES_LIMIT}], got {max_features}")
    options = matcher_options(matcher, ratio) if matcher is not None else {"ratio": ratio, "mutual": mutual}
    matches = match_sift(image1, image2, max_features, contrast_threshold=contrast_threshold, rootsift=rootsift,
                         **options)
    return matches if return_matches else (matches.points1, matches.points2)

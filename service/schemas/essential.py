"""Bodies of ``/v1/essential/*``: 2D-2D matches (pixels) or two images in, ``E``, ``R``, ``t`` out.

Conventions (DESIGN.md): ``x_cam2 = R x_cam1 + t``, ``E = [t]_x R``, ``u2^T E u1 = 0`` for normalized
``u = K^-1 [x, y, 1]^T``; pixels have x right, y down, origin at the top-left pixel's centre; ``|t| = 1``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, PrivateAttr, model_validator

from hdcore.pipelines.essential import (
    CONFIDENT_PROBABILITY,
    DEFAULT_IMAGE_CONTRAST_THRESHOLD,
    DEFAULT_IMAGE_FEATURES,
    DEFAULT_RATIO,
    MAX_FEATURES_LIMIT,
    default_threshold,
    estimator_options,
)
from hdcore.tasks import (
    DEFAULT_ESSENTIAL_ESTIMATOR,
    DEFAULT_MATCHER,
    DESCRIPTORS,
    ESSENTIAL_ESTIMATORS,
    MATCHERS,
)
from service.arrays import Array1D, Array2D, ArrayOut
from service.schemas.common import (
    EncodingField,
    InferenceResponse,
    ModelName,
    RequestModel,
    ResponseModel,
    Threshold,
    TimingMs,
)

__all__ = [
    "EssentialBatchRequest",
    "EssentialBatchResponse",
    "EssentialCorrespondencesRequest",
    "EssentialCorrespondencesResponse",
    "EssentialImagesParams",
    "EssentialImagesResponse",
]

# The names of hdcore.tasks, so schema and pipeline cannot drift apart (a Literal of a tuple, which type checkers
# cannot read: they see str).
if TYPE_CHECKING:
    EssentialEstimator = str
    EssentialMatcher = str
    EssentialDescriptor = str
else:
    EssentialEstimator = Literal[ESSENTIAL_ESTIMATORS]
    EssentialMatcher = Literal[MATCHERS]
    EssentialDescriptor = Literal[DESCRIPTORS]
_ESTIMATOR_HELP = (
    "weighted eight-point on the probabilities, MAGSAC++ on the inliers, RANSAC, PoseLib LO-RANSAC, or "
    "PoseLib with PROSAC sampling in order of decreasing probability (the default, the measured best; default "
    "threshold 0.05)"
)
_MATCHER_HELP = (
    "putative matches: 'ratio' (Lowe's ratio test at `ratio`), 'nn' (every nearest neighbour, no ratio test: the "
    "network filters), 'mutual_nn' (mutual nearest neighbours), 'mutual_ratio' (both checks) or 'top2' (the two "
    "nearest neighbours of each keypoint)"
)


_THRESHOLD_HELP = (
    "inlier probability threshold in [0, 1]; default 0.5, or 0.05 for poselib_prosac (its ordering wants the "
    "doubtful matches kept), unless the model's metadata (/v1/models: estimator_thresholds) gives its own"
)


class _Estimation(RequestModel):
    """Estimator options shared by both routes; a missing ``threshold`` becomes the estimator's default."""

    estimator: EssentialEstimator = Field(default=DEFAULT_ESSENTIAL_ESTIMATOR, description=_ESTIMATOR_HELP)
    threshold: Threshold | None = Field(default=None, description=_THRESHOLD_HELP)

    _threshold_given: bool = PrivateAttr(default=False)

    @model_validator(mode="after")
    def _estimator_threshold(self):
        self._threshold_given = self.threshold is not None
        if self.threshold is None:
            self.threshold = default_threshold(self.estimator)
        return self

    def threshold_for(self, model_meta: Mapping[str, Any]) -> float:
        """The threshold to run at: the request's, else the served model's measured default for the estimator
        (its ``estimator_thresholds`` metadata), else the estimator's (``default_threshold``)."""
        if self._threshold_given and self.threshold is not None:
            return float(self.threshold)
        return default_threshold(self.estimator, model_meta.get("estimator_thresholds"))

    def estimator_options_for(self, model_meta: Mapping[str, Any]) -> dict[str, Any]:
        """The served model's measured settings of the estimator (its ``estimator_search_inliers`` and
        ``estimator_refine_probability`` metadata), as ``hdcore.pipelines.essential.estimate_matches`` keyword
        arguments; None where it names none."""
        return estimator_options(self.estimator, model_meta)


class _Cameras(_Estimation):
    K1: Array2D = Field(description="3x3 intrinsics of camera 1, pixels")
    K2: Array2D | None = Field(default=None, description="3x3 intrinsics of camera 2; default K1")
    dist1: Array1D | None = Field(default=None, description="OpenCV distortion coefficients (4, 5, 8, 12 or 14)")
    dist2: Array1D | None = Field(default=None, description="as dist1, for camera 2; default none")


class EssentialCorrespondencesRequest(_Cameras):
    """N matches in pixels: row i of ``points1`` matches row i of ``points2``."""

    points1: Array2D = Field(description="float [N, 2], pixels in image 1")
    points2: Array2D = Field(description="float [N, 2], pixels in image 2")
    ratios: Array1D | None = Field(
        default=None, description="float [N] in [0, 1]: each match's SIFT ratio (nearest over second-nearest "
        "descriptor distance, from image 1); required by models that take it as a feature (/v1/models: "
        "architecture.in_channels 5), ignored by the others")
    min_confident: int = Field(
        default=0, ge=0, description="run the estimator only where at least this many matches "
        f"have probability >= {CONFIDENT_PROBABILITY} (the network is confident about them); otherwise no estimate, "
        "with a `reason`, and no time spent searching. 0 (the default, the best on single pairs' pose accuracy): "
        "always. For pipelines that discard weak pairs anyway: `hdconv-client colmap verify` sends 8, measured to keep "
        "its reconstructions (or improve them) and to end the search at once on most pairs without a geometry")
    confident_search: bool = Field(
        default=False, description="PoseLib estimators: where the full search would run and 32 to half of the "
        f"predicted inliers have probability >= {CONFIDENT_PROBABILITY}, search those confident matches alone and "
        "refine the pose on its consensus among all predicted inliers. On match sets padded with doubtful matches "
        "(an SfM pair seen from far apart) the full search runs to its hypothesis cap; this one stops early. False "
        "(the default, the best on single pairs' pose accuracy): one search on every predicted inlier. "
        "`hdconv-client colmap verify` sends true: 1.5x its throughput on padded pairs, the benchmark sequence's "
        "reconstruction unchanged")
    model: ModelName = None
    array_encoding: EncodingField = "list"


class EssentialCorrespondencesResponse(InferenceResponse):
    """The network's inlier probabilities and the two-view geometry estimated from them."""

    essential: ArrayOut | None = Field(description="E = [t]_x R, float [3, 3], or null")
    rotation: ArrayOut | None = Field(description="R float [3, 3] (x_cam2 = R x_cam1 + t), or null")
    translation: ArrayOut | None = Field(description="t float [3], unit norm, or null")
    reason: str | None
    estimator: str | None = Field(description="the estimator that ran")
    model_inliers: list[int] = Field(description="rows in the final model's consensus set (empty without one)")
    verified_inliers: list[int] = Field(
        default=[], description="rows of `inliers` whose squared symmetric epipolar distance under `essential` is below "
        "1e-4 (normalized units^2, the criterion of the networks' ground-truth labels): the pipeline's inlier "
        "classification, looser than the estimator's consensus set `model_inliers` (empty without an estimate)")
    timing_ms: TimingMs


class EssentialBatchRequest(RequestModel):
    """Many image pairs' matches; each item is a whole single-pair request."""

    items: Annotated[list[EssentialCorrespondencesRequest], Field(min_length=1)]


class EssentialBatchResponse(ResponseModel):
    """One response per item, in order."""

    results: list[EssentialCorrespondencesResponse]


class EssentialImagesParams(_Cameras):
    """The ``params`` form field of ``/v1/essential/images`` (a JSON string)."""

    max_features: int = Field(default=DEFAULT_IMAGE_FEATURES, ge=8, le=MAX_FEATURES_LIMIT,
                              description=f"SIFT keypoints per image at most, 8..{MAX_FEATURES_LIMIT}")
    matcher: EssentialMatcher = Field(default=DEFAULT_MATCHER, description=_MATCHER_HELP)
    ratio: float = Field(default=DEFAULT_RATIO, gt=0.0, le=1.0,
                         description="Lowe's ratio threshold in (0, 1] of the 'ratio' and 'mutual_ratio' matchers")
    contrast_threshold: float = Field(
        default=DEFAULT_IMAGE_CONTRAST_THRESHOLD, gt=0.0, le=1.0,
        description=f"SIFT's contrast threshold in (0, 1], default {DEFAULT_IMAGE_CONTRAST_THRESHOLD} (a quarter "
                    "of OpenCV's 0.04: more keypoints, the measured best); lower values find more keypoints "
                    "on low-texture images")
    descriptor: EssentialDescriptor | None = Field(
        default=None,
        description="keypoint descriptors to match: 'sift' or 'rootsift' (L1-normalized SIFT, square root); default "
                    "the one the served network was trained on (its `descriptor` on /v1/models), else 'sift'")
    model: ModelName = None
    array_encoding: EncodingField = "list"

    def descriptor_for(self, model_meta: Mapping[str, Any]) -> str:
        """The descriptor to match with: the request's, else the served model's training descriptor (its
        ``descriptor`` metadata), else ``"sift"``."""
        if self.descriptor is not None:
            return self.descriptor
        trained = model_meta.get("descriptor")
        return trained if trained in DESCRIPTORS else DESCRIPTORS[0]


class EssentialImagesResponse(EssentialCorrespondencesResponse):
    """As for correspondences, plus the SIFT matches the estimate was computed from."""

    num_correspondences: int
    descriptor: str = Field(default="sift", description="the keypoint descriptors that were matched")
    points1: ArrayOut = Field(description="float [N, 2], matched keypoints in image 1, pixels")
    points2: ArrayOut = Field(description="float [N, 2], matched keypoints in image 2, pixels")
    image_scale: list[float] = Field(
        default=[1.0, 1.0],
        description="factor each image's sides were scaled by before SIFT (images over HDCONV_MAX_SIFT_PIXELS are "
                    "downscaled); 1 = full size. points1 / points2 are always in full-size pixels",
    )

"""Bodies of ``/v1/registration/*``: 3D-3D correspondences or raw clouds in, ``T_target_source`` out."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field

from hdcore.tasks import DEFAULT_REGISTRATION_ESTIMATOR, REGISTRATION_ESTIMATORS
from service.arrays import Array2D, ArrayOut
from service.schemas.common import (
    EncodingField,
    InferenceResponse,
    ModelName,
    PositiveLength,
    RequestModel,
    ResponseModel,
    Threshold,
    TimingMs,
)

__all__ = [
    "RegistrationBatchRequest",
    "RegistrationBatchResponse",
    "RegistrationCorrespondencesRequest",
    "RegistrationCorrespondencesResponse",
    "RegistrationPointcloudsRequest",
    "RegistrationPointcloudsResponse",
]

# hdcore.tasks' names (a Literal of a tuple, which type checkers cannot read: they see str).
if TYPE_CHECKING:
    RegistrationEstimator = str
else:
    RegistrationEstimator = Literal[REGISTRATION_ESTIMATORS]
THRESHOLD_DESCRIPTION = (
    "inlier probability threshold in [0, 1]; omitted: the model's calibrated F1-best threshold on validation "
    "(its metadata calibration.threshold, else 0.5)"
)


class RegistrationCorrespondencesRequest(RequestModel):
    """N paired points: row i of ``source`` corresponds to row i of ``target``."""

    source: Array2D = Field(description="float [N, 3], metres, source frame")
    target: Array2D = Field(description="float [N, 3], metres, target frame")
    voxel_size: PositiveLength = Field(description="quantization size of the 6D network input, metres, > 0")
    estimator: RegistrationEstimator = Field(
        default=DEFAULT_REGISTRATION_ESTIMATOR,
        description="weighted Procrustes with a RANSAC safeguard (default), RANSAC, FGR, or none",
    )
    threshold: Threshold | None = Field(default=None, description=THRESHOLD_DESCRIPTION)
    model: ModelName = None
    array_encoding: EncodingField = "list"


class RegistrationCorrespondencesResponse(InferenceResponse):
    """The network's inlier probabilities and the transform estimated from them."""

    transform: ArrayOut | None = Field(description="T_target_source float [4, 4] (x_target = R x_source + t), or null")
    reason: str | None = Field(description="why transform is null; null otherwise")
    estimator: str = Field(description="the estimator that ran (ransac when the Procrustes safeguard fell back)")
    safeguard_triggered: bool
    timing_ms: TimingMs


class RegistrationBatchRequest(RequestModel):
    """Many correspondence sets; each item is a whole single-pair request."""

    items: Annotated[list[RegistrationCorrespondencesRequest], Field(min_length=1)]


class RegistrationBatchResponse(ResponseModel):
    """One response per item, in order."""

    results: list[RegistrationCorrespondencesResponse]


class RegistrationPointcloudsRequest(RequestModel):
    """Two raw clouds: downsampled, described (FPFH), matched, filtered, estimated, refined."""

    source: Array2D = Field(description="float [M, 3], metres, source frame")
    target: Array2D = Field(description="float [K, 3], metres, target frame")
    voxel_size: PositiveLength = Field(description="downsampling voxel, metres (normals at 2v, FPFH at 5v)")
    estimator: RegistrationEstimator = DEFAULT_REGISTRATION_ESTIMATOR
    refine: Literal["icp", "none"] = Field(
        default="icp", description="point-to-plane ICP from the estimate, on the downsampled clouds"
    )
    mutual: bool = Field(default=False, description="keep only mutual nearest neighbours in FPFH space")
    threshold: Threshold | None = Field(default=None, description=THRESHOLD_DESCRIPTION)
    model: ModelName = None
    array_encoding: EncodingField = "list"


class IcpResult(ResponseModel):
    """Quality of the ICP refinement."""

    fitness: float = Field(description="fraction of source points with a target point within 2 voxels")
    inlier_rmse: float = Field(description="RMS distance of those pairs, metres")


class RegistrationPointcloudsResponse(ResponseModel):
    """The estimate plus the matches it was computed from."""

    model: str
    transform: ArrayOut | None = Field(description="T_target_source float [4, 4], or null")
    reason: str | None
    estimator: str | None
    safeguard_triggered: bool
    num_correspondences: int
    num_inliers: int
    correspondences: list[list[int]] = Field(
        description="[K, 2] index pairs (row of source, row of target) of the FPFH matches"
    )
    inlier_probability: ArrayOut = Field(description="float32 [K], one per correspondence")
    inliers: list[int] = Field(description="correspondence rows with probability >= threshold")
    icp: IcpResult | None
    timing_ms: TimingMs

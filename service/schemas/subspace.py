"""Bodies of ``/v1/subspace/detect``: D-dimensional points in, inlier probabilities and a line or plane out."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import Field

from hdcore.tasks import SUBSPACE_TASKS
from service.arrays import Array2D, ArrayOut
from service.schemas import common

__all__ = ["SubspaceDetectRequest", "SubspaceDetectResponse", "SubspaceOut"]

# hdcore.tasks' subspace kinds (a Literal of a tuple, which type checkers cannot read: they see str).
if TYPE_CHECKING:
    SubspaceKind = str
else:
    SubspaceKind = Literal[SUBSPACE_TASKS]


class SubspaceDetectRequest(common.RequestModel):
    """Points in the cube [-1, 1]^D (DESIGN.md's synthetic spec; the network quantizes at 1/32)."""

    points: Array2D = Field(description="float [N, D]")
    kind: SubspaceKind
    threshold: common.Threshold = 0.5
    model: common.ModelName = None
    array_encoding: common.EncodingField = "list"


class SubspaceOut(common.ResponseModel):
    """An affine subspace {origin + s @ basis}."""

    origin: ArrayOut = Field(description="float [D], centroid of the inliers")
    basis: ArrayOut = Field(description="float [k, D], orthonormal rows; k = 1 line, 2 plane")


class SubspaceDetectResponse(common.InferenceResponse):
    """Per-point probabilities and the least-squares subspace through the inliers."""

    subspace: SubspaceOut | None = Field(description="null when fewer than k + 1 inliers were found")
    reason: str | None
    timing_ms: common.TimingMs

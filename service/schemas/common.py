"""Pieces shared by the request and response models of every task."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from service.arrays import ArrayEncoding, ArrayOut

__all__ = [
    "EncodingField",
    "InferenceResponse",
    "ModelName",
    "PositiveLength",
    "RequestModel",
    "ResponseModel",
    "Threshold",
    "TimingMs",
]


class RequestModel(BaseModel):
    """Base of request bodies: unknown fields are a 422, so a misspelt option never goes silently unused."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


class ResponseModel(BaseModel):
    """Base of response bodies: the routes build them with ``model_construct`` from values already right (no second
    validation) and ``routers.common.json_response`` serializes them with pydantic-core; each is its route's
    ``response_model``, so the OpenAPI document describes exactly what is sent."""

    model_config = ConfigDict(protected_namespaces=())


Threshold = Annotated[
    float, Field(ge=0.0, le=1.0, allow_inf_nan=False, description="inlier probability threshold in [0, 1]")
]
PositiveLength = Annotated[float, Field(gt=0.0, allow_inf_nan=False, description="metres, > 0")]
ModelName = Annotated[
    str | None,
    Field(max_length=200, description="checkpoint name (see /v1/models); default: the task's model"),
]
EncodingField = Annotated[
    ArrayEncoding,
    Field(description='"list" (nested lists) or "base64" ({dtype, shape, data}) for the arrays of the response'),
]
TimingMs = Annotated[
    dict[str, float], Field(description="milliseconds per stage (parse, prepare, queue, network, estimate, ...) and total")
]


class InferenceResponse(ResponseModel):
    """What every inference response starts with: the model that ran and its per-row inlier probabilities."""

    model: str = Field(description="the checkpoint that ran (see /v1/models)")
    inlier_probability: ArrayOut = Field(description="float32 [N], the input's row order")
    inliers: list[int] = Field(description="rows with probability >= threshold, ascending")
    num_inliers: int

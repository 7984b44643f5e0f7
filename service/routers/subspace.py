"""``POST /v1/subspace/detect``: inlier probability of lying on a line or plane in D dimensions, and the fit."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request

from hdcore.pipelines.subspace import fit_subspace, subspace_input
from service.arrays import check_array, encode_array
from service.deps import AdmissionDep, ApiKeyDep, JsonBodyDep, RegistryDep, SettingsDep
from service.errors import ERROR_RESPONSES, InputError
from service.routers.common import (
    JsonRoute,
    StageTimer,
    json_response,
    pipeline_errors,
    run_in_worker,
    run_network,
)
from service.schemas.subspace import SubspaceDetectRequest, SubspaceDetectResponse

__all__ = ["RANK", "router"]

router = APIRouter(
    prefix="/v1/subspace", tags=["subspace"], dependencies=[ApiKeyDep], responses=ERROR_RESPONSES,
    route_class=JsonRoute,
)

RANK = {"line": 1, "plane": 2}  # k of the subspace


@router.post("/detect", response_model=SubspaceDetectResponse, dependencies=[JsonBodyDep, AdmissionDep])
async def detect(body: SubspaceDetectRequest, request: Request, registry: RegistryDep, settings: SettingsDep):
    """Probability that each of N points lies on a line (``kind="line"``) or plane, and the least-squares
    subspace through the points with probability >= threshold (``null`` when fewer than k + 1)."""
    timer = StageTimer(request)
    k = RANK[body.kind]
    points = check_array(
        body.points, "points", min_rows=k + 1, max_rows=settings.max_points, max_columns=settings.max_dimension
    )
    if points.shape[1] <= k:
        raise InputError(f"points: a {body.kind} needs dimension D >= {k + 1}, got D={points.shape[1]}", field="points")
    model = registry.select(body.kind, name=body.model, dimension=points.shape[1])
    with pipeline_errors("points"):
        item = subspace_input(points, model.predictor.in_channels)
    timer.mark("prepare")
    result = await run_network(request, model, item, timer)
    with pipeline_errors("points"):
        subspace = await run_in_worker(
            request, fit_subspace, points, result.probability, k=k, threshold=body.threshold
        )
    timer.mark("estimate")
    request.app.state.metrics.points.labels("/v1/subspace/detect").inc(len(points))
    inliers = np.flatnonzero(result.probability >= body.threshold)
    encoding = body.array_encoding
    return json_response({
        "model": model.name,
        "inlier_probability": encode_array(result.probability, encoding, dtype="float32"),
        "inliers": inliers.tolist(),
        "num_inliers": len(inliers),
        "subspace": None if subspace is None else {
            "origin": encode_array(subspace.origin, encoding),
            "basis": encode_array(subspace.basis, encoding),
        },
        "reason": None if subspace is not None else f"fewer than {k + 1} points with probability >= {body.threshold}",
        "timing_ms": timer.done(),
    })

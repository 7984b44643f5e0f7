"""``POST /v1/subspace/detect``: inlier probability of lying on a line or plane in D dimensions, and the fit."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from hdcore.pipelines.subspace import (
    DOMAIN_TOLERANCE,
    SubspacePoints,
    check_domain,
    fit_points,
    network_input,
)
from hdcore.tasks import SUBSPACE_COUNTS, SUBSPACE_RANK
from service.arrays import encode_array
from service.deps import AdmissionDep, ApiKeyDep, JsonBodyDep, RegistryDep, SettingsDep
from service.errors import ERROR_RESPONSES, InputError
from service.routers.common import (
    JsonRoute,
    StageTimer,
    admit,
    json_response,
    pipeline_errors,
    run_in_worker,
    run_network,
)
from service.schemas.subspace import SubspaceDetectRequest, SubspaceDetectResponse, SubspaceOut

__all__ = ["router"]

router = APIRouter(
    prefix="/v1/subspace", tags=["subspace"], dependencies=[ApiKeyDep], responses=ERROR_RESPONSES,
    route_class=JsonRoute,
)


def _domain_description() -> str:
    """The OpenAPI description's domain section: the cube, the tolerance, and the densities trained for."""
    rows = "\n".join(f"| {d} | {SUBSPACE_COUNTS['line'][d][0]:,} / {SUBSPACE_COUNTS['line'][d][1]:,} "
                     f"| {SUBSPACE_COUNTS['plane'][d][0]:,} / {SUBSPACE_COUNTS['plane'][d][1]:,} |"
                     for d in sorted(SUBSPACE_COUNTS["line"]))
    return (
        "Probability that each of N points lies on a line (`kind=\"line\"`) or plane, and the least-squares "
        "subspace through the points with probability >= threshold (`null` when fewer than k + 1).\n\n"
        "**Domain.** The bundled checkpoints were trained on points in the cube [-1, 1]^D (voxel size 1/32), "
        "outliers uniform in the cube, inliers with N(0, 0.01^2) noise, at these densities (inliers / points per "
        "request):\n\n| D | line | plane |\n| --- | --- | --- |\n" + rows + "\n\n"
        f"Points with a coordinate of magnitude above 1 + {DOMAIN_TOLERANCE} get 400 naming `points` (they are "
        "not rescaled: a rescaled cloud has other densities and neighbour distances than the ones trained for). "
        "Each checkpoint's `domain` in `GET /v1/models` says what it was trained on, including where the "
        "training subspaces lay (`placement`): the spec's origins in [-0.5, 0.5]^D, or placements over the "
        "whole cube. Other densities are accepted, but the detectors' F1 is measured only at these "
        "(docs/results/line.md, plane.md).")


@router.post("/detect", response_model=SubspaceDetectResponse, dependencies=[JsonBodyDep, AdmissionDep],
             description=_domain_description())
async def detect(body: SubspaceDetectRequest, request: Request, registry: RegistryDep,
                 settings: SettingsDep) -> JSONResponse:
    """Probability that each of N points lies on a line (``kind="line"``) or plane, and the least-squares
    subspace through the points with probability >= threshold (``null`` when fewer than k + 1)."""
    timer = StageTimer(request)
    k = SUBSPACE_RANK[body.kind]
    with pipeline_errors("points"):
        points = SubspacePoints.checked(body.points, min_rows=k + 1, max_rows=settings.max_points,
                                        max_columns=settings.max_dimension)
    dimension = points.values.shape[1]
    if dimension <= k:
        raise InputError(f"points: a {body.kind} needs dimension D >= {k + 1}, got D={dimension}", field="points")
    with pipeline_errors("points"):
        check_domain(points.values)
    model = registry.select(body.kind, name=body.model, dimension=dimension)
    with pipeline_errors("points"):
        item = network_input(points, model.predictor.in_channels, features=model.predictor.input_features)
    timer.mark("prepare")
    result = await run_network(request, model, admit(model, item), timer)
    with pipeline_errors("points"):
        subspace = await run_in_worker(request, fit_points, points, result.probability, k=k, threshold=body.threshold)
    timer.mark("estimate")
    request.app.state.metrics.points.labels("/v1/subspace/detect").inc(len(points.values))
    inliers = np.flatnonzero(result.probability >= body.threshold)
    encoding = body.array_encoding
    return json_response(SubspaceDetectResponse.model_construct(
        model=model.name,
        inlier_probability=encode_array(result.probability, encoding, dtype="float32"),
        inliers=inliers.tolist(),
        num_inliers=len(inliers),
        subspace=None if subspace is None else SubspaceOut.model_construct(
            origin=encode_array(subspace.origin, encoding), basis=encode_array(subspace.basis, encoding)),
        reason=None if subspace is not None else f"fewer than {k + 1} points with probability >= {body.threshold}",
        timing_ms=timer.done(),
    ))

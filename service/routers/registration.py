"""``/v1/registration/*``: 6D correspondence filtering and rigid transforms ``T_target_source`` (metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from hdcore.inference import NetworkInput
from hdcore.pipelines.registration import (
    Correspondences,
    default_threshold,
    estimate_correspondences,
    match_checked,
    network_input,
    refine_icp,
)
from service.arrays import check_array, encode_array
from service.deps import AdmissionDep, ApiKeyDep, JsonBodyDep, RegistryDep, SettingsDep
from service.errors import ERROR_RESPONSES, InputError, TooLarge
from service.registry import ModelRegistry, ServedModel
from service.routers.common import (
    JsonRoute,
    StageTimer,
    add_correspondence_routes,
    admit,
    json_response,
    pipeline_errors,
    run_in_worker,
    run_network,
)
from service.schemas.registration import (
    IcpResult,
    RegistrationBatchRequest,
    RegistrationBatchResponse,
    RegistrationCorrespondencesRequest,
    RegistrationCorrespondencesResponse,
    RegistrationPointcloudsRequest,
    RegistrationPointcloudsResponse,
)
from service.settings import Settings

__all__ = ["MIN_CORRESPONDENCES", "router"]

router = APIRouter(
    prefix="/v1/registration", tags=["registration"], dependencies=[ApiKeyDep], responses=ERROR_RESPONSES,
    route_class=JsonRoute,
)

MIN_CORRESPONDENCES = 3  # a rigid transform needs three non-collinear pairs
TASK = "registration"
# Open3D's voxel grids index cells with 32-bit ints: it refuses ("voxel_size is too small") a cloud spanning
# 2^31 - 1 voxels or more. ICP downsamples at half the voxel size, so the route allows half of that.
_OPEN3D_MAX_CELLS = 2**31 - 1
_ICP_VOXEL_FRACTION = 0.5


def _check_voxel_size(voxel_size: float, clouds: dict[str, np.ndarray]) -> None:
    """400 naming ``voxel_size`` when a cloud spans more voxels per axis than Open3D can index (incl. ICP's)."""
    for name, cloud in clouds.items():
        extent = float((cloud.max(0) - cloud.min(0)).max())
        if extent / (voxel_size * _ICP_VOXEL_FRACTION) >= _OPEN3D_MAX_CELLS:
            smallest = extent / (_OPEN3D_MAX_CELLS * _ICP_VOXEL_FRACTION)
            raise InputError(
                f"voxel_size: {voxel_size:g} m is too small for {name}, which spans {extent:g} m (Open3D indexes "
                f"at most 2^31 - 1 voxels per axis, at half the voxel size for ICP): use >= {smallest:.3g} m",
                field="voxel_size",
            )


def _check_downsampled(cloud: np.ndarray, name: str, voxel_size: float, limit: int) -> None:
    """413 naming ``name`` when the cloud keeps more than ``limit`` voxels at ``voxel_size``.

    FPFH, matching and the estimators run on the downsampled clouds; this bounds their cost whatever the
    voxel size. Counted before any of them runs (cells of ``floor(x / voxel_size)``, as the engine quantizes),
    and only for clouds that could exceed the limit at all.
    """
    if len(cloud) <= limit:
        return
    cells = np.floor(cloud / voxel_size)
    cells -= cells.min(0)
    extent = cells.max(0) + 1
    if float(np.prod(extent)) <= limit:
        return
    key = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]  # exact below 2^53 cells
    count = len(np.unique(key)) if float(np.prod(extent)) < 2.0**53 else len(np.unique(cells, axis=0))
    if count > limit:
        raise TooLarge(
            f"{name}: {count} points after downsampling at voxel_size {voxel_size:g} m exceed the limit "
            f"HDCONV_MAX_CLOUD_POINTS={limit}: use a larger voxel_size or crop the cloud", field=name,
        )


@dataclass(frozen=True)
class _Prepared:
    body: RegistrationCorrespondencesRequest
    pairs: Correspondences
    model: ServedModel
    item: NetworkInput
    prefix: str  # "" or "items.<i>." for messages


def _prepare(body: RegistrationCorrespondencesRequest, registry: ModelRegistry, settings: Settings,
             prefix: str = "") -> _Prepared:
    """Boundary validation of one correspondence set, the only one (400 / 413 naming ``prefix + field``)."""
    with pipeline_errors(f"{prefix}source"):
        pairs = Correspondences.checked(body.source, body.target, names=(f"{prefix}source", f"{prefix}target"),
                                        min_rows=MIN_CORRESPONDENCES, max_rows=settings.max_points)
    model = registry.select(TASK, name=body.model, field=f"{prefix}model")
    with pipeline_errors(f"{prefix}source"):
        item = network_input(pairs, body.voxel_size, features=model.predictor.input_features)
    # Checked here, per item, so that an item the network cannot take never joins (and spoils) a batch.
    return _Prepared(body, pairs, model, admit(model, item, field=f"{prefix}voxel_size"), prefix)


async def _complete(request: Request, prepared: _Prepared, timer: StageTimer) -> RegistrationCorrespondencesResponse:
    body = prepared.body
    result = await run_network(request, prepared.model, prepared.item, timer, field=f"{prepared.prefix}voxel_size")
    threshold = default_threshold(prepared.model.meta) if body.threshold is None else body.threshold
    with pipeline_errors(f"{prepared.prefix}source"):
        estimate = await run_in_worker(
            request, estimate_correspondences, prepared.pairs, result.probability,
            voxel_size=body.voxel_size, estimator=body.estimator, threshold=threshold,
        )
    timer.mark("estimate")
    request.app.state.metrics.points.labels("/v1/registration/correspondences").inc(len(prepared.pairs))
    encoding = body.array_encoding
    return RegistrationCorrespondencesResponse.model_construct(
        model=prepared.model.name,
        inlier_probability=encode_array(result.probability, encoding, dtype="float32"),
        inliers=np.asarray(estimate.inliers).tolist(),
        num_inliers=int(estimate.num_inliers),
        transform=None if estimate.transform is None else encode_array(estimate.transform, encoding),
        reason=estimate.reason,
        estimator=estimate.estimator,
        safeguard_triggered=bool(estimate.safeguard_triggered),
        timing_ms=timer.done(),
    )


_SUMMARIES = ("Filter N paired 3D points with the 6D network and estimate ``T_target_source`` from the inliers.",
              "Many correspondence sets in one call; their forwards share batches. Results are in item order.")
add_correspondence_routes(router, request_model=RegistrationCorrespondencesRequest,
                          response_model=RegistrationCorrespondencesResponse, prepare=_prepare, complete=_complete,
                          batch_request_model=RegistrationBatchRequest, batch_response_model=RegistrationBatchResponse,
                          summaries=_SUMMARIES)


@router.post("/pointclouds", response_model=RegistrationPointcloudsResponse, dependencies=[JsonBodyDep, AdmissionDep])
async def pointclouds(
    body: RegistrationPointcloudsRequest, request: Request, registry: RegistryDep, settings: SettingsDep
) -> JSONResponse:
    """Register two raw clouds: voxel downsample, FPFH, nearest-neighbour matches, network filtering,
    estimation, then ICP (``refine="icp"``). Returns ``T_target_source`` and the matches used."""
    timer = StageTimer(request)
    source = check_array(body.source, "source", columns=3, min_rows=MIN_CORRESPONDENCES, max_rows=settings.max_points)
    target = check_array(body.target, "target", columns=3, min_rows=MIN_CORRESPONDENCES, max_rows=settings.max_points)
    model = registry.select(TASK, name=body.model)
    _check_voxel_size(body.voxel_size, {"source": source, "target": target})
    for name, cloud in (("source", source), ("target", target)):
        await run_in_worker(request, _check_downsampled, cloud, name, body.voxel_size, settings.max_cloud_points)
    timer.mark("prepare")
    with pipeline_errors("source"):
        # The clouds were checked above (check_array): the trusted path does not check them again.
        matches = await run_in_worker(request, match_checked, source, target, body.voxel_size, body.mutual)
    timer.mark("matching")
    pairs = np.stack([matches.source_index, matches.target_index], axis=1).astype(np.int64)
    encoding = body.array_encoding
    response = RegistrationPointcloudsResponse.model_construct(
        model=model.name, transform=None, reason=None, estimator=None, safeguard_triggered=False,
        num_correspondences=matches.num_correspondences, num_inliers=0, correspondences=pairs.tolist(),
        inlier_probability=encode_array(np.zeros(0), encoding, dtype="float32"), inliers=[], icp=None,
    )
    if matches.num_correspondences < MIN_CORRESPONDENCES:
        response.reason = f"{matches.num_correspondences} FPFH matches (need >= {MIN_CORRESPONDENCES})"
        request.app.state.metrics.points.labels("/v1/registration/pointclouds").inc(len(source) + len(target))
        response.timing_ms = timer.done()
        return json_response(response)
    found = Correspondences(matches.source_points, matches.target_points)  # checked by match_pointclouds
    with pipeline_errors("source"):
        item = network_input(found, body.voxel_size, features=model.predictor.input_features)
    result = await run_network(request, model, admit(model, item, field="voxel_size"), timer, field="voxel_size")
    threshold = default_threshold(model.meta) if body.threshold is None else body.threshold
    with pipeline_errors("source"):
        estimate = await run_in_worker(
            request, estimate_correspondences, found, result.probability,
            voxel_size=body.voxel_size, estimator=body.estimator, threshold=threshold,
        )
    timer.mark("estimate")
    transform = estimate.transform
    if transform is not None and body.refine == "icp":
        with pipeline_errors("source"):
            # At the working resolution with the FPFH normals (nothing recomputed).
            refined = await run_in_worker(request, refine_icp, matches.source_downsampled, matches.target_downsampled,
                                          transform, body.voxel_size, target_normals=matches.target_normals)
        transform = refined.transform
        response.icp = IcpResult.model_construct(fitness=refined.fitness, inlier_rmse=refined.inlier_rmse)
        timer.mark("refine")
    request.app.state.metrics.points.labels("/v1/registration/pointclouds").inc(len(source) + len(target))
    response.transform = None if transform is None else encode_array(transform, encoding)
    response.reason = estimate.reason
    response.estimator = estimate.estimator
    response.safeguard_triggered = bool(estimate.safeguard_triggered)
    response.num_inliers = int(estimate.num_inliers)
    response.inlier_probability = encode_array(result.probability, encoding, dtype="float32")
    response.inliers = np.asarray(estimate.inliers).tolist()
    response.timing_ms = timer.done()
    return json_response(response)

"""``/v1/essential/*``: 4D match filtering and two-view geometry ``E = [t]_x R`` (``x_cam2 = R x_cam1 + t``)."""

from __future__ import annotations

import functools
import io
import warnings
from dataclasses import dataclass
from typing import Annotated, Any

import cv2
import numpy as np
from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from PIL import Image
from pydantic import ValidationError

from hdcore.pipelines.essential import (
    MIN_SAMPLE,
    PREFERRED_MODELS,
    correspondence_input,
    estimate_essential,
    match_images,
    normalize_matches,
    validate_intrinsics,
)
from service.arrays import check_array, encode_array
from service.deps import AdmissionDep, ApiKeyDep, JsonBodyDep, MultipartBodyDep, RegistryDep, SettingsDep
from service.errors import ERROR_RESPONSES, InputError, TooLarge
from service.registry import ModelRegistry, ServedModel
from service.routers.common import (
    JsonRoute,
    StageTimer,
    json_response,
    pipeline_errors,
    run_batch_route,
    run_in_worker,
    run_network,
)
from service.schemas.essential import (
    EssentialBatchRequest,
    EssentialBatchResponse,
    EssentialCorrespondencesRequest,
    EssentialCorrespondencesResponse,
    EssentialImagesParams,
    EssentialImagesResponse,
)
from service.settings import Settings

__all__ = ["MIN_MATCHES", "decode_image", "router"]

router = APIRouter(
    prefix="/v1/essential", tags=["essential"], dependencies=[ApiKeyDep], responses=ERROR_RESPONSES,
    route_class=JsonRoute,
)

TASK = "essential"
MIN_MATCHES = MIN_SAMPLE  # fewest matches each estimator can use (its minimal sample)
_DIST_LENGTHS = (4, 5, 8, 12, 14)  # the OpenCV distortion models
_IMAGE_FORMATS = ("PNG", "JPEG", "MPO")  # MPO: a multi-picture JPEG (phones, stereo cameras); its first picture


@dataclass
class _Prepared:
    body: EssentialCorrespondencesRequest
    x1: np.ndarray
    x2: np.ndarray
    model: ServedModel
    item: Any  # NetworkInput
    prefix: str


def _check_cameras(body, prefix: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """K1, K2 (default K1), dist1, dist2 checked: 3x3 finite non-singular, 4/5/8/12/14 finite coefficients."""
    matrices = []
    for name, value in (("K1", body.K1), ("K2", body.K2 if body.K2 is not None else body.K1)):
        field = f"{prefix}{name}"
        matrix = check_array(value, field, rows=3, columns=3, min_rows=3)
        with pipeline_errors(field, prefix=prefix):  # the message names the matrix: "K1 must be non-singular"
            matrices.append(validate_intrinsics(matrix, name))
    distortions = []
    for name, value in (("dist1", body.dist1), ("dist2", body.dist2)):
        if value is None:
            distortions.append(None)
            continue
        field = f"{prefix}{name}"
        coefficients = check_array(value, field, ndim=1, min_rows=0)
        if coefficients.size not in _DIST_LENGTHS:
            raise InputError(
                f"{field}: expected 4, 5, 8, 12 or 14 coefficients, got {coefficients.size}", field=field
            )
        distortions.append(coefficients)
    return matrices[0], matrices[1], distortions[0], distortions[1]


def _prepare(body: EssentialCorrespondencesRequest, registry: ModelRegistry, settings: Settings,
             prefix: str = "") -> _Prepared:
    least = MIN_MATCHES[body.estimator]
    points1 = check_array(body.points1, f"{prefix}points1", columns=2, min_rows=least, max_rows=settings.max_points)
    points2 = check_array(body.points2, f"{prefix}points2", columns=2, min_rows=least, max_rows=settings.max_points)
    if len(points1) != len(points2):
        raise InputError(
            f"{prefix}points2: points1 and points2 must have the same number of rows, got {len(points1)} and "
            f"{len(points2)}", field=f"{prefix}points2",
        )
    K1, K2, dist1, dist2 = _check_cameras(body, prefix)
    model = registry.select(TASK, name=body.model, field=f"{prefix}model")
    ratios = None
    if _takes_ratios(model):
        field = f"{prefix}ratios"
        if body.ratios is None:
            raise InputError(f"{field}: model {model.name!r} takes each match's SIFT ratio as a feature; send "
                             f"ratios [N] in [0, 1]", field=field)
        ratios = check_array(body.ratios, field, ndim=1, rows=len(points1), min_rows=0)
    with pipeline_errors(f"{prefix}points1"):
        x1, x2 = normalize_matches(points1, points2, K1, K2, dist1, dist2)
    with pipeline_errors(f"{prefix}ratios"):
        item = correspondence_input(x1, x2, ratios)
    return _Prepared(body, x1, x2, model, item, prefix)


def _takes_ratios(model: ServedModel) -> bool:
    """Whether the model's input has the SIFT ratio beside the 4 coordinates (5 channels)."""
    return int(getattr(model.predictor, "in_channels", 4)) == 5


async def _complete(request: Request, prepared: _Prepared, timer: StageTimer) -> dict[str, Any]:
    body = prepared.body
    threshold = body.threshold_for(prepared.model.meta)
    result = await run_network(request, prepared.model, prepared.item, timer)
    with pipeline_errors(f"{prepared.prefix}points1"):
        estimate = await run_in_worker(
            request, estimate_essential, prepared.x1, prepared.x2, result.probability,
            estimator=body.estimator, threshold=threshold,
        )
    timer.mark("estimate")
    request.app.state.metrics.points.labels("/v1/essential/correspondences").inc(len(prepared.x1))
    return _response(prepared.model, result.probability, threshold, estimate, body.array_encoding, timer)


def _response(model: ServedModel, probability: np.ndarray, threshold: float, estimate: Any, encoding: str,
              timer: StageTimer) -> dict[str, Any]:
    inliers = np.flatnonzero(probability >= threshold)
    essential = getattr(estimate, "essential", None)
    rotation = getattr(estimate, "rotation", None)
    translation = getattr(estimate, "translation", None)
    return {
        "model": model.name,
        "inlier_probability": encode_array(probability, encoding, dtype="float32"),
        "inliers": inliers.tolist(),
        "num_inliers": len(inliers),
        "essential": None if essential is None else encode_array(essential, encoding),
        "rotation": None if rotation is None else encode_array(rotation, encoding),
        "translation": None if translation is None else encode_array(np.ravel(translation), encoding),
        "reason": getattr(estimate, "reason", None),
        "estimator": getattr(estimate, "estimator", None),
        "model_inliers": [] if estimate is None else np.asarray(estimate.model_inliers).tolist(),
        "timing_ms": timer.done(),
    }


@router.post(
    "/correspondences",
    response_model=EssentialCorrespondencesResponse,
    dependencies=[JsonBodyDep, AdmissionDep],
)
async def correspondences(
    body: EssentialCorrespondencesRequest, request: Request, registry: RegistryDep, settings: SettingsDep
):
    """Filter N pixel matches with the 4D network and estimate E, R and t from the inliers."""
    timer = StageTimer(request)
    prepared = _prepare(body, registry, settings)
    timer.mark("prepare")
    return json_response(await _complete(request, prepared, timer))


@router.post(
    "/correspondences/batch",
    response_model=EssentialBatchResponse,
    dependencies=[JsonBodyDep, AdmissionDep],
)
async def correspondences_batch(
    body: EssentialBatchRequest, request: Request, registry: RegistryDep, settings: SettingsDep
):
    """Many image pairs' matches in one call; their forwards share batches. Results are in item order."""
    return await run_batch_route(request, body.items, settings, StageTimer(request),
                                 functools.partial(_prepare, registry=registry, settings=settings), _complete)


def decode_image(data: bytes, field: str, max_pixels: int) -> np.ndarray:
    """Decode an uploaded PNG or JPEG to a gray uint8 image, checking its size from the header first.

    Args:
        data: the file's bytes.
        field: form field name for messages (``"image1"``).
        max_pixels: most width * height accepted (HDCONV_MAX_IMAGE_PIXELS).

    Returns:
        uint8 [H, W].

    Raises:
        InputError: empty, not a PNG or JPEG, or undecodable (400).
        TooLarge: more pixels than ``max_pixels`` (413), detected before decoding, so a decompression bomb
            costs nothing.
    """
    if not data:
        raise InputError(f"{field}: the file is empty", field=field)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PIL warns about large images; our own limit decides
            with Image.open(io.BytesIO(data)) as header:  # reads the header only
                image_format, (width, height) = header.format, header.size
    except (Image.DecompressionBombError, OSError, ValueError, SyntaxError) as exc:
        if isinstance(exc, Image.DecompressionBombError):
            raise TooLarge(f"{field}: image is too large ({exc})", field=field) from None
        raise InputError(f"{field}: not a readable PNG or JPEG image", field=field) from None
    if image_format not in _IMAGE_FORMATS:
        raise InputError(f"{field}: expected a PNG or JPEG image, got {image_format}", field=field)
    if width * height > max_pixels:
        raise TooLarge(
            f"{field}: {width} x {height} pixels exceed the limit HDCONV_MAX_IMAGE_PIXELS={max_pixels}", field=field
        )
    gray = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if gray is None or gray.size == 0:
        raise InputError(f"{field}: the {image_format} data could not be decoded", field=field)
    return gray


def _params_help() -> str:
    """The ``params`` form field's OpenAPI description, generated from ``EssentialImagesParams`` so it cannot drift."""
    lines = ["A JSON object (a string) with these fields; bad values get 422 naming `params.<field>`:"]
    for name, info in EssentialImagesParams.model_fields.items():
        bounds = [f"{key} {value}" for key, value in (
            (">=", getattr(info, "ge", None)), (">", getattr(info, "gt", None)), ("<=", getattr(info, "le", None)))
            if value is not None]
        for item in info.metadata:
            for key, attribute in ((">=", "ge"), (">", "gt"), ("<=", "le")):
                if getattr(item, attribute, None) is not None:
                    bounds.append(f"{key} {getattr(item, attribute)}")
        default = "required" if info.is_required() else f"default {info.default!r}"
        choices = getattr(info.annotation, "__args__", ())
        options = f"; one of {', '.join(repr(c) for c in choices if isinstance(c, str))}" if choices and all(
            isinstance(c, str) for c in choices) else ""
        lines.append(f"- `{name}` ({default}{options}{'; ' + ', '.join(bounds) if bounds else ''}): "
                     f"{info.description or ''}")
    return "\n".join(lines)


_PARAMS_HELP = _params_help()


def downscale_for_sift(gray: np.ndarray, max_pixels: int) -> tuple[np.ndarray, float]:
    """Shrink an image to at most ``max_pixels`` (HDCONV_MAX_SIFT_PIXELS) so SIFT's cost is bounded.

    Returns:
        ``(image, scale)``: the image (itself when small enough) and the factor its sides were multiplied by
        (1.0 when unchanged). A keypoint ``x_small`` maps back as ``(x_small + 0.5) / scale - 0.5``
        (pixel-centre convention, as ``cv2.resize`` samples).
    """
    height, width = gray.shape[:2]
    if width * height <= max_pixels:
        return gray, 1.0
    scale = float(np.sqrt(max_pixels / (width * height)))
    size = (max(1, int(width * scale)), max(1, int(height * scale)))
    small = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return small, size[0] / width


def _to_full_size(points: np.ndarray, scale: float) -> np.ndarray:
    return points if scale == 1.0 else (points + 0.5) / scale - 0.5


def _parse_params(text: str) -> EssentialImagesParams:
    # A malformed params string is a malformed body: FastAPI's 422, located under body.params.
    try:
        return EssentialImagesParams.model_validate_json(text)
    except ValidationError as exc:
        errors = [{**error, "loc": ("body", "params", *error["loc"])} for error in exc.errors()]
        raise RequestValidationError(errors) from None


@router.post("/images", response_model=EssentialImagesResponse, dependencies=[MultipartBodyDep, AdmissionDep])
async def images(
    image1: Annotated[UploadFile, File(description="PNG or JPEG, camera 1")],
    image2: Annotated[UploadFile, File(description="PNG or JPEG, camera 2")],
    params: Annotated[str, Form(description=_PARAMS_HELP)],
    request: Request,
    registry: RegistryDep,
    settings: SettingsDep,
):
    """Two images and their intrinsics: SIFT, matching (``matcher``), network filtering, then E, R, t.

    Fewer matches than the estimator's minimal sample (5, or 8 for weighted8pt) is an answer, not an error: 200
    with ``essential: null`` and a ``reason``.
    """
    timer = StageTimer(request)
    options = _parse_params(params)
    K1, K2, dist1, dist2 = _check_cameras(options, "params.")
    name = options.model
    if name is None and PREFERRED_MODELS.get(options.matcher) in registry.models:
        name = PREFERRED_MODELS[options.matcher]  # the net trained for this regime's matches
    model = registry.select(TASK, name=name, field="params.model")
    threshold = options.threshold_for(model.meta)
    data1, data2 = await image1.read(), await image2.read()
    gray1 = await run_in_worker(request, decode_image, data1, "image1", settings.max_image_pixels)
    gray2 = await run_in_worker(request, decode_image, data2, "image2", settings.max_image_pixels)
    gray1, scale1 = await run_in_worker(request, downscale_for_sift, gray1, settings.max_sift_pixels)
    gray2, scale2 = await run_in_worker(request, downscale_for_sift, gray2, settings.max_sift_pixels)
    timer.mark("decode")
    with pipeline_errors("image1"):
        points1, points2, ratios = await run_in_worker(
            request, match_images, gray1, gray2, options.max_features, ratio=options.ratio,
            matcher=options.matcher, contrast_threshold=options.contrast_threshold, return_ratios=True,
        )
    timer.mark("matching")
    points1 = _to_full_size(np.asarray(points1, dtype=np.float64).reshape(-1, 2), scale1)
    points2 = _to_full_size(np.asarray(points2, dtype=np.float64).reshape(-1, 2), scale2)
    encoding = options.array_encoding
    least = MIN_MATCHES[options.estimator]
    if len(points1) < least:
        timer.mark("estimate")
        response = _response(model, np.zeros(len(points1), np.float32), threshold, None, encoding, timer)
        response["reason"] = (f"{len(points1)} SIFT matches with matcher {options.matcher!r} (the "
                              f"{options.estimator} estimator needs >= {least})")
    else:
        with pipeline_errors("params"):
            x1, x2 = normalize_matches(points1, points2, K1, K2, dist1, dist2)
            item = correspondence_input(x1, x2, np.clip(ratios, 0, 1) if _takes_ratios(model) else None)
        result = await run_network(request, model, item, timer)
        with pipeline_errors("params"):
            estimate = await run_in_worker(
                request, estimate_essential, x1, x2, result.probability,
                estimator=options.estimator, threshold=threshold,
            )
        timer.mark("estimate")
        response = _response(model, result.probability, threshold, estimate, encoding, timer)
    request.app.state.metrics.points.labels("/v1/essential/images").inc(len(points1))
    response.update({
        "num_correspondences": len(points1),
        "points1": encode_array(points1, encoding),
        "points2": encode_array(points2, encoding),
        "image_scale": [scale1, scale2],
    })
    return json_response(response)

"""``/v1/essential/*``: 4D match filtering and two-view geometry ``E = [t]_x R`` (``x_cam2 = R x_cam1 + t``)."""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from typing import Annotated, Any, cast

import cv2
import numpy as np
from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from PIL import Image
from pydantic import ValidationError

from hdcore.inference import NetworkInput
from hdcore.pipelines import checks
from hdcore.pipelines.essential import (
    CORRESPONDENCES_MODEL,
    MIN_SAMPLE,
    PREFERRED_MODELS,
    Cameras,
    EssentialEstimate,
    ImageMatches,
    KeypointChanges,
    NormalizedMatches,
    PixelMatches,
    estimate_matches,
    match_images,
    network_input,
    takes_keypoint_changes,
    takes_ratios,
)
from service.arrays import ArrayEncoding, encode_array
from service.deps import AdmissionDep, ApiKeyDep, MultipartBodyDep, RegistryDep, SettingsDep
from service.errors import ERROR_RESPONSES, InputError, TooLarge
from service.registry import ModelRegistry, ServedModel
from service.routers import common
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
    route_class=common.JsonRoute,
)

TASK = "essential"
MIN_MATCHES = MIN_SAMPLE  # fewest matches each estimator can use (its minimal sample)
_IMAGE_FORMATS = ("PNG", "JPEG", "MPO")  # MPO: a multi-picture JPEG (phones, stereo cameras); its first picture


@dataclass(frozen=True)
class _Prepared:
    body: EssentialCorrespondencesRequest
    matches: NormalizedMatches
    model: ServedModel
    item: NetworkInput
    prefix: str


def _prepare(body: EssentialCorrespondencesRequest, registry: ModelRegistry, settings: Settings,
             prefix: str = "") -> _Prepared:
    """Boundary validation of one match set, the only one (400 / 413 naming ``prefix + field``)."""
    with common.pipeline_errors(f"{prefix}points1"):
        pixels = PixelMatches.checked(body.points1, body.points2, names=(f"{prefix}points1", f"{prefix}points2"),
                                      min_rows=MIN_MATCHES[body.estimator], max_rows=settings.max_points)
        cameras = Cameras.checked(body.K1, body.K2, body.dist1, body.dist2, prefix=prefix)
    name = body.model
    if name is None and CORRESPONDENCES_MODEL in registry.models:
        name = CORRESPONDENCES_MODEL  # the measured best of the nets that need no SIFT ratios
    model = registry.select(TASK, name=name, field=f"{prefix}model")
    if takes_keypoint_changes(model.predictor):
        field = f"{prefix}model"
        raise InputError(f"{field}: model {model.name!r} takes each match's SIFT orientation and scale change, "
                         f"which only /v1/essential/images computes (from the images); choose another model",
                         field=field)
    ratios = None
    if takes_ratios(model.predictor):
        field = f"{prefix}ratios"
        if body.ratios is None:
            raise InputError(f"{field}: model {model.name!r} takes each match's SIFT ratio as a feature; send "
                             f"ratios [N] in [0, 1]", field=field)
        with common.pipeline_errors(field):
            ratios = checks.probabilities(body.ratios, field, len(pixels.points1))
    with common.pipeline_errors(f"{prefix}points1"):
        matches = pixels.normalized(cameras)
    return _Prepared(body, matches, model, common.admit(model, network_input(matches, ratios)), prefix)


async def _complete(request: Request, prepared: _Prepared, timer: common.StageTimer) -> EssentialCorrespondencesResponse:
    body = prepared.body
    threshold = body.threshold_for(prepared.model.meta)
    result = await common.run_network(request, prepared.model, prepared.item, timer)
    with common.pipeline_errors(f"{prepared.prefix}points1"):
        estimate = await common.run_in_worker(
            request, estimate_matches, prepared.matches, result.probability,
            estimator=body.estimator, threshold=threshold, min_confident=body.min_confident,
            confident_search=body.confident_search,
            **body.estimator_options_for(prepared.model.meta),
        )
    timer.mark("estimate")
    request.app.state.metrics.points.labels("/v1/essential/correspondences").inc(len(prepared.matches.x1))
    return EssentialCorrespondencesResponse.model_construct(
        **_estimate_fields(prepared.model, result.probability, threshold, estimate, body.array_encoding),
        timing_ms=timer.done())


def _estimate_fields(model: ServedModel, probability: np.ndarray, threshold: float,
                     estimate: EssentialEstimate | None, encoding: ArrayEncoding) -> dict[str, Any]:
    """The fields both essential responses share, but ``timing_ms``."""
    inliers = np.flatnonzero(probability >= threshold)
    essential = None if estimate is None else estimate.essential
    rotation = None if estimate is None else estimate.rotation
    translation = None if estimate is None else estimate.translation
    return {
        "model": model.name,
        "inlier_probability": encode_array(probability, encoding, dtype="float32"),
        "inliers": inliers.tolist(),
        "num_inliers": len(inliers),
        "essential": None if essential is None else encode_array(essential, encoding),
        "rotation": None if rotation is None else encode_array(rotation, encoding),
        "translation": None if translation is None else encode_array(np.ravel(translation), encoding),
        "reason": None if estimate is None else estimate.reason,
        "estimator": None if estimate is None else estimate.estimator,
        "model_inliers": [] if estimate is None else np.asarray(estimate.model_inliers).tolist(),
        "verified_inliers": [] if estimate is None else np.asarray(estimate.verified_inliers).tolist(),
    }


_SUMMARIES = ("Filter N pixel matches with the 4D network and estimate E, R and t from the inliers.",
              "Many image pairs' matches in one call; their forwards share batches. Results are in item order.")
common.add_correspondence_routes(router, request_model=EssentialCorrespondencesRequest, response_model=EssentialCorrespondencesResponse,
                          batch_request_model=EssentialBatchRequest, batch_response_model=EssentialBatchResponse,
                          prepare=_prepare, complete=_complete, summaries=_SUMMARIES)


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
) -> JSONResponse:
    """Two images and their intrinsics: SIFT, matching (``matcher``), network filtering, then E, R, t.

    Fewer matches than the estimator's minimal sample (5, or 8 for weighted8pt) is an answer, not an error: 200
    with ``essential: null`` and a ``reason``.
    """
    timer = common.StageTimer(request)
    options = _parse_params(params)
    with common.pipeline_errors("params.K1"):
        cameras = Cameras.checked(options.K1, options.K2, options.dist1, options.dist2, prefix="params.")
    name = options.model
    if name is None and PREFERRED_MODELS.get(options.matcher) in registry.models:
        name = PREFERRED_MODELS[options.matcher]  # the net trained for this regime's matches
    model = registry.select(TASK, name=name, field="params.model")
    threshold = options.threshold_for(model.meta)
    descriptor = options.descriptor_for(model.meta)
    data1, data2 = await image1.read(), await image2.read()
    gray1 = await common.run_in_worker(request, decode_image, data1, "image1", settings.max_image_pixels)
    gray2 = await common.run_in_worker(request, decode_image, data2, "image2", settings.max_image_pixels)
    gray1, scale1 = await common.run_in_worker(request, downscale_for_sift, gray1, settings.max_sift_pixels)
    gray2, scale2 = await common.run_in_worker(request, downscale_for_sift, gray2, settings.max_sift_pixels)
    timer.mark("decode")
    with common.pipeline_errors("image1"):
        matched = await common.run_in_worker(
            request, match_images, gray1, gray2, options.max_features, ratio=options.ratio,
            matcher=options.matcher, contrast_threshold=options.contrast_threshold, rootsift=descriptor == "rootsift",
            return_matches=True,
        )
    sift = cast(ImageMatches, matched)  # return_matches=True
    points1, points2, ratios = sift.points1, sift.points2, sift.ratios
    timer.mark("matching")
    pixels = PixelMatches(_to_full_size(np.asarray(points1, dtype=np.float64).reshape(-1, 2), scale1),
                          _to_full_size(np.asarray(points2, dtype=np.float64).reshape(-1, 2), scale2))  # SIFT's own
    encoding = options.array_encoding
    least = MIN_MATCHES[options.estimator]
    if len(pixels.points1) < least:
        timer.mark("estimate")
        fields = _estimate_fields(model, np.zeros(len(pixels.points1), np.float32), threshold, None, encoding)
        fields["reason"] = (f"{len(pixels.points1)} SIFT matches with matcher {options.matcher!r} (the "
                            f"{options.estimator} estimator needs >= {least})")
    else:
        with common.pipeline_errors("params"):
            matches = pixels.normalized(cameras)
            changes = None
            if takes_keypoint_changes(model.predictor):  # SIFT's own frames, in normalized units
                changes = KeypointChanges.from_pixels(sift.rotations, sift.log_scales, cameras.K1, cameras.K2,
                                                      scale1=scale1, scale2=scale2)
            item = network_input(matches, np.clip(ratios, 0, 1) if takes_ratios(model.predictor) else None, changes)
        result = await common.run_network(request, model, common.admit(model, item), timer)
        with common.pipeline_errors("params"):
            estimate = await common.run_in_worker(
                request, estimate_matches, matches, result.probability,
                estimator=options.estimator, threshold=threshold, **options.estimator_options_for(model.meta),
            )
        timer.mark("estimate")
        fields = _estimate_fields(model, result.probability, threshold, estimate, encoding)
    request.app.state.metrics.points.labels("/v1/essential/images").inc(len(pixels.points1))
    return common.json_response(EssentialImagesResponse.model_construct(
        **fields,
        timing_ms=timer.done(),
        num_correspondences=len(pixels.points1),
        descriptor=descriptor,
        points1=encode_array(pixels.points1, encoding),
        points2=encode_array(pixels.points2, encoding),
        image_scale=[scale1, scale2],
    ))

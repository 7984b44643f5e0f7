"""Pure core shared by :class:`Client` and :class:`AsyncClient`: no sockets, no sleeping, no files.

Each route is a ``build_*`` function returning a :class:`RequestSpec` (method, path, body, and the parser of
its answer); the twins only send it, and loop over :func:`retry_delay`. Everything else lives here:
array encoding (DESIGN.md: ``{"dtype", "shape", "data"}`` with base64 of the C-order little-endian bytes),
response parsing into the frozen result types, status -> exception, and the retry policy.
"""

from __future__ import annotations

import base64
import binascii
import email.utils
import json
import math
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Generic, TypeVar

import httpx
import numpy as np

from . import _constants as C
from .errors import (
    STATUS_ERRORS,
    APIConnectionError,
    APIResponseError,
    APIStatusError,
    APITimeoutError,
    HdconvError,
    ServiceUnavailableError,
)
from .types import (
    EssentialPair,
    EssentialResult,
    HealthStatus,
    ModelInfo,
    ReadinessStatus,
    RegistrationPair,
    RegistrationResult,
    Subspace,
    SubspaceResult,
    as_points,
    check_option,
    check_positive,
    check_probability,
)

__all__ = [
    "Reply",
    "RequestSpec",
    "build_essential_correspondences",
    "build_essential_correspondences_batch",
    "build_essential_images",
    "build_health",
    "build_metrics",
    "build_models",
    "build_ready",
    "build_registration_correspondences",
    "build_registration_correspondences_batch",
    "build_registration_pointclouds",
    "build_subspace_detect",
    "check_encoding",
    "connection_error",
    "decode_array",
    "default_headers",
    "encode_array",
    "error_from_response",
    "error_message",
    "handle_response",
    "parse_retry_after",
    "retry_delay",
]

T = TypeVar("T")

_WIRE_DTYPES = {  # DESIGN.md allows float32 / float64; integer indices are accepted should a server send them
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
}
_ENCODINGS = ("base64", "list")


# ---------------------------------------------------------------------------------------------------------
# Arrays on the wire


def check_encoding(encoding: str) -> str:
    """Return ``encoding`` if it is ``"base64"`` or ``"list"``, else raise ValueError naming array_encoding."""
    if encoding not in _ENCODINGS:
        raise ValueError(f"array_encoding must be 'base64' or 'list', got {encoding!r}")
    return encoding


def encode_array(array: np.ndarray, encoding: str) -> Any:
    """Encode a float32 / float64 array for a request body.

    Args:
        array: float32 or float64 array of any shape (already validated, e.g. by ``as_points``).
        encoding: ``"base64"``: ``{"dtype", "shape", "data"}`` with the base64 of the C-order little-endian
            bytes (DESIGN.md), about 4x smaller than decimal text and exact; ``"list"``: nested lists.

    Returns:
        A JSON-ready value (dict or nested lists).
    """
    if encoding == "list":
        return array.tolist()
    name = "float32" if array.dtype == np.float32 else "float64"
    little = np.ascontiguousarray(array, dtype=_WIRE_DTYPES[name])  # byte-swaps big-endian input
    return {
        "dtype": name,
        "shape": list(little.shape),
        "data": base64.b64encode(little.tobytes()).decode("ascii"),
    }


def decode_array(value: Any, name: str, dtype: Any = np.float64) -> np.ndarray:
    """Decode an array field of a response: nested lists or a DESIGN.md encoded array.

    Args:
        value: nested lists / numbers, or ``{"dtype": "float32" | "float64", "shape": [...], "data": base64}``.
        name: field name used in error messages.
        dtype: numpy dtype of the returned array (float64 for geometry, int64 for indices, ...).

    Returns:
        A new, writable, C-contiguous array of ``dtype``.

    Raises:
        ValueError: naming ``name`` when the encoded form is inconsistent (unknown dtype, bad base64, byte
            count not matching the shape).
    """
    if isinstance(value, Mapping):
        if value.get("dtype") not in _WIRE_DTYPES:
            raise ValueError(f"{name}: unsupported encoded dtype {value.get('dtype')!r} (float32 | float64)")
        try:
            wire = _WIRE_DTYPES[value["dtype"]]
            shape = tuple(int(size) for size in value["shape"])
            raw = base64.b64decode(value["data"], validate=True)
        except KeyError as exc:
            raise ValueError(
                f"{name}: encoded array needs dtype (float32 | float64), shape and data: {exc}"
            ) from None
        except (TypeError, ValueError, binascii.Error) as exc:
            raise ValueError(f"{name}: invalid encoded array: {exc}") from None
        expected = math.prod(shape) * wire.itemsize
        if len(raw) != expected or any(size < 0 for size in shape):
            raise ValueError(
                f"{name}: shape {list(shape)} needs {expected} bytes of {value['dtype']}, got {len(raw)}"
            )
        return (
            np.frombuffer(raw, dtype=wire).reshape(shape).astype(dtype)
        )  # astype copies: writable, native order
    try:
        return np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array: {exc}") from None


# ---------------------------------------------------------------------------------------------------------
# Requests


@dataclass(frozen=True)
class Reply:
    """A response reduced to what parsers need.

    Attributes:
        status_code: HTTP status.
        headers: response headers.
        body: decoded JSON (or text for ``/metrics``).
    """

    status_code: int
    headers: httpx.Headers
    body: Any


@dataclass(frozen=True)
class RequestSpec(Generic[T]):
    """Everything needed to send one call and interpret its answer.

    Attributes:
        method: ``"GET"`` or ``"POST"``.
        path: route path relative to the base URL, e.g. ``"/v1/models"``.
        parse: turns a successful :class:`Reply` into the result (raises KeyError / ValueError / TypeError on
            a body that breaks the contract; the twins turn those into APIResponseError).
        json: JSON body, or None.
        files: multipart files ``{field: (filename, bytes, content_type)}``, or None.
        data: multipart form fields, or None.
        ok_statuses: statuses passed to ``parse`` instead of raising (``/readyz`` accepts 503).
        retry: whether retryable statuses and connection errors are retried for this call.
        text: parse the body as text instead of JSON.
    """

    method: str
    path: str
    parse: Callable[[Reply], T]
    json: Any = None
    files: Mapping[str, tuple[str, bytes, str]] | None = None
    data: Mapping[str, str] | None = None
    ok_statuses: frozenset[int] = field(default_factory=lambda: frozenset({200}))
    retry: bool = True
    text: bool = False


def default_headers(api_key: str | None, headers: Mapping[str, str] | None = None) -> dict[str, str]:
    """Headers sent with every request: User-Agent, Accept, the API key when given, then ``headers``.

    Args:
        api_key: the server's HDCONV_API_KEY, or None for a server without auth.
        headers: extra headers (e.g. for a gateway), applied last.
    """
    out = {"User-Agent": f"hdconv-client/{C.VERSION} httpx/{httpx.__version__}", "Accept": "application/json"}
    if api_key is not None:
        if not isinstance(api_key, str) or not api_key:
            raise ValueError("api_key must be a non-empty string or None")
        out["Authorization"] = f"Bearer {api_key}"
        out[C.API_KEY_HEADER] = api_key
    out.update(headers or {})
    return out


def _body(payload: dict[str, Any], encoding: str) -> dict[str, Any]:
    """Drop unset optional fields (so the server's defaults apply) and ask for ``encoding`` back."""
    out = {key: value for key, value in payload.items() if value is not None}
    if encoding == "base64":
        out["array_encoding"] = "base64"
    return out


def _registration_body(pair: RegistrationPair, encoding: str) -> dict[str, Any]:
    return _body(
        {
            "source": encode_array(pair.source, encoding),
            "target": encode_array(pair.target, encoding),
            "voxel_size": pair.voxel_size,
            "estimator": pair.estimator,
            "threshold": pair.threshold,
            "model": pair.model,
        },
        encoding,
    )


def _essential_body(pair: EssentialPair, encoding: str) -> dict[str, Any]:
    return _body(
        {
            "points1": encode_array(pair.points1, encoding),
            "points2": encode_array(pair.points2, encoding),
            "K1": pair.K1.tolist(),  # 9 numbers: lists are smaller than an encoded array
            "K2": None if pair.K2 is None else pair.K2.tolist(),
            "dist1": None if pair.dist1 is None else pair.dist1.tolist(),
            "dist2": None if pair.dist2 is None else pair.dist2.tolist(),
            "estimator": pair.estimator,
            "threshold": pair.threshold,
            "model": pair.model,
        },
        encoding,
    )


def build_health() -> RequestSpec[HealthStatus]:
    """GET /healthz (liveness). Not retried: a probe wants the current answer."""
    return RequestSpec("GET", "/healthz", parse_health, retry=False)


def build_ready() -> RequestSpec[ReadinessStatus]:
    """GET /readyz (readiness). A 503 is an answer (not ready yet), not an error, and is not retried."""
    return RequestSpec("GET", "/readyz", parse_ready, ok_statuses=frozenset({200, 503}), retry=False)


def build_models() -> RequestSpec[list[ModelInfo]]:
    """GET /v1/models."""
    return RequestSpec("GET", "/v1/models", parse_models)


def build_metrics() -> RequestSpec[str]:
    """GET /metrics (Prometheus text exposition)."""
    return RequestSpec("GET", "/metrics", lambda reply: str(reply.body), text=True)


def build_registration_correspondences(
    pair: RegistrationPair, encoding: str
) -> RequestSpec[RegistrationResult]:
    """POST /v1/registration/correspondences for one validated pair."""
    return RequestSpec(
        "POST",
        "/v1/registration/correspondences",
        parse_registration,
        json=_registration_body(pair, encoding),
    )


def build_registration_correspondences_batch(
    pairs: Sequence[RegistrationPair], encoding: str
) -> RequestSpec[list[RegistrationResult]]:
    """POST /v1/registration/correspondences/batch: ``{"items": [...]}`` -> ``{"results": [...]}`` in order."""
    items = [_registration_body(_as_pair(pair, RegistrationPair, "pairs"), encoding) for pair in pairs]
    return RequestSpec(
        "POST",
        "/v1/registration/correspondences/batch",
        lambda reply: _parse_batch(reply, parse_registration, len(items)),
        json={"items": items},
    )


def build_registration_pointclouds(
    source: Any,
    target: Any,
    *,
    voxel_size: float,
    estimator: str | None,
    refine: str | None,
    model: str | None,
    encoding: str,
    threshold: float | None = None,
    mutual: bool | None = None,
) -> RequestSpec[RegistrationResult]:
    """POST /v1/registration/pointclouds. Validates: source [M, 3], target [K, 3] finite, voxel_size > 0,
    threshold in [0, 1], mutual a bool."""
    if mutual is not None and not isinstance(mutual, bool):
        raise ValueError(f"mutual must be a bool, got {type(mutual).__name__}")
    body = _body(
        {
            "source": encode_array(as_points(source, "source", 3), encoding),
            "target": encode_array(as_points(target, "target", 3), encoding),
            "voxel_size": check_positive(voxel_size, "voxel_size"),
            "estimator": check_option(estimator, "estimator"),
            "refine": check_option(refine, "refine"),
            "threshold": check_probability(threshold, "threshold"),
            "mutual": mutual,
            "model": check_option(model, "model"),
        },
        encoding,
    )
    return RequestSpec("POST", "/v1/registration/pointclouds", parse_registration, json=body)


def build_essential_correspondences(pair: EssentialPair, encoding: str) -> RequestSpec[EssentialResult]:
    """POST /v1/essential/correspondences for one validated pair."""
    return RequestSpec(
        "POST", "/v1/essential/correspondences", parse_essential, json=_essential_body(pair, encoding)
    )


def build_essential_correspondences_batch(
    pairs: Sequence[EssentialPair], encoding: str
) -> RequestSpec[list[EssentialResult]]:
    """POST /v1/essential/correspondences/batch: ``{"items": [...]}`` -> ``{"results": [...]}`` in order."""
    items = [_essential_body(_as_pair(pair, EssentialPair, "pairs"), encoding) for pair in pairs]
    return RequestSpec(
        "POST",
        "/v1/essential/correspondences/batch",
        lambda reply: _parse_batch(reply, parse_essential, len(items)),
        json={"items": items},
    )


def build_essential_images(
    image1: tuple[str, bytes, str],
    image2: tuple[str, bytes, str],
    *,
    K1: Any,
    K2: Any,
    dist1: Any,
    dist2: Any,
    max_features: int | None,
    estimator: str | None,
    threshold: float | None,
    model: str | None,
    encoding: str,
    matcher: str | None = None,
    ratio: float | None = None,
    contrast_threshold: float | None = None,
) -> RequestSpec[EssentialResult]:
    """POST /v1/essential/images (multipart: ``image1``, ``image2`` and the JSON string ``params``).

    Args:
        image1, image2: ``(filename, PNG or JPEG bytes, content type)``, as ``io.encode_image`` returns.
        K1, K2, dist1, dist2, estimator, threshold, model: as in :class:`EssentialPair` (validated here).
        max_features: SIFT keypoints per image (> 0), or None for the server's default.
        encoding: response array encoding requested.
        matcher: ``"ratio"``, ``"nn"``, ``"mutual_nn"``, ``"mutual_ratio"`` or ``"top2"`` (the server checks the
            name), or None for the server's default.
        ratio: Lowe's ratio threshold in (0, 1], or None.
        contrast_threshold: SIFT contrast threshold (> 0), or None.
    """
    # EssentialPair validates K / dist / threshold the same way as the correspondence route.
    empty = np.zeros((0, 2))
    pair = EssentialPair(empty, empty, K1, K2, dist1, dist2, estimator, threshold, model)
    if max_features is not None and (
        isinstance(max_features, bool) or not isinstance(max_features, int) or max_features <= 0
    ):
        raise ValueError(f"max_features must be a positive integer, got {max_features!r}")
    params = _essential_body(pair, "list")
    for key in ("points1", "points2"):
        del params[key]
    if ratio is not None and not 0.0 < check_positive(ratio, "ratio") <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio!r}")
    if contrast_threshold is not None:
        check_positive(contrast_threshold, "contrast_threshold")
    params.update(_body({"max_features": max_features, "matcher": check_option(matcher, "matcher"), "ratio": ratio,
                         "contrast_threshold": contrast_threshold}, encoding))
    return RequestSpec(
        "POST",
        "/v1/essential/images",
        parse_essential,
        files={"image1": image1, "image2": image2},
        data={"params": json.dumps(params)},
    )


def build_subspace_detect(
    points: Any, *, kind: str, threshold: float | None, model: str | None, encoding: str
) -> RequestSpec[SubspaceResult]:
    """POST /v1/subspace/detect. Validates: points [N, D] finite with D >= 2, kind "line" | "plane"."""
    if kind not in ("line", "plane"):
        raise ValueError(f"kind must be 'line' or 'plane', got {kind!r}")
    body = _body(
        {
            "points": encode_array(as_points(points, "points", min_dimension=2), encoding),
            "kind": kind,
            "threshold": check_probability(threshold, "threshold"),
            "model": check_option(model, "model"),
        },
        encoding,
    )
    return RequestSpec("POST", "/v1/subspace/detect", parse_subspace, json=body)


def _as_pair(item: Any, kind: type, name: str) -> Any:
    if isinstance(item, kind):
        return item
    if isinstance(item, Mapping):
        try:
            return kind(**item)
        except TypeError as exc:  # unknown or missing field
            raise ValueError(
                f"{name}: each item must be a {kind.__name__} or its fields as a dict: {exc}"
            ) from None
    raise ValueError(f"{name}: each item must be a {kind.__name__} or a dict, got {type(item).__name__}")


# ---------------------------------------------------------------------------------------------------------
# Responses


def _freeze(value: Any) -> Mapping[str, Any]:
    return MappingProxyType(dict(value)) if isinstance(value, Mapping) else MappingProxyType({})


def _extra(body: Mapping[str, Any], known: set[str]) -> Mapping[str, Any]:
    return MappingProxyType(
        {key: value for key, value in body.items() if key not in known and key != "array_encoding"}
    )


def _optional(body: Mapping[str, Any], key: str, dtype: Any) -> np.ndarray | None:
    value = body.get(key)
    return None if value is None else decode_array(value, key, dtype)


def _int_or_none(value: Any) -> int | None:
    return None if value is None else int(value)


def _require_mapping(reply: Reply) -> Mapping[str, Any]:
    if not isinstance(reply.body, Mapping):
        raise TypeError(f"expected a JSON object, got {type(reply.body).__name__}")
    return reply.body


_REGISTRATION_KEYS = {f for f in RegistrationResult.__dataclass_fields__}
_ESSENTIAL_KEYS = {f for f in EssentialResult.__dataclass_fields__}
_SUBSPACE_KEYS = {f for f in SubspaceResult.__dataclass_fields__}
_MODEL_KEYS = {f for f in ModelInfo.__dataclass_fields__}


def parse_registration(reply: Reply | Mapping[str, Any]) -> RegistrationResult:
    """Body of a registration route -> :class:`RegistrationResult` (``transform`` as float64 [4, 4])."""
    body = _require_mapping(reply) if isinstance(reply, Reply) else reply
    transform = _optional(body, "transform", np.float64)
    if transform is not None and transform.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got shape {transform.shape}")
    return RegistrationResult(
        transform=transform,
        num_inliers=int(body["num_inliers"]),
        inliers=_optional(body, "inliers", np.int64),
        inlier_probability=_optional(body, "inlier_probability", np.float32),
        reason=body.get("reason"),
        num_correspondences=_int_or_none(body.get("num_correspondences")),
        correspondences=_optional(body, "correspondences", np.int64),
        model=body.get("model"),
        timing_ms=_freeze(body.get("timing_ms")),
        extra=_extra(body, _REGISTRATION_KEYS),
    )


def parse_essential(reply: Reply | Mapping[str, Any]) -> EssentialResult:
    """Body of an essential route -> :class:`EssentialResult` (E, R as float64 [3, 3], t as float64 [3])."""
    body = _require_mapping(reply) if isinstance(reply, Reply) else reply
    essential = _optional(body, "essential", np.float64)
    rotation = _optional(body, "rotation", np.float64)
    translation = _optional(body, "translation", np.float64)
    for name, value, shape in (("essential", essential, (3, 3)), ("rotation", rotation, (3, 3))):
        if value is not None and value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
    if translation is not None:
        translation = translation.reshape(-1)
        if translation.shape != (3,):
            raise ValueError(f"translation must have 3 entries, got {translation.size}")
    return EssentialResult(
        essential=essential,
        rotation=rotation,
        translation=translation,
        num_inliers=int(body["num_inliers"]),
        inliers=_optional(body, "inliers", np.int64),
        inlier_probability=_optional(body, "inlier_probability", np.float32),
        reason=body.get("reason"),
        num_correspondences=_int_or_none(body.get("num_correspondences")),
        points1=_optional(body, "points1", np.float64),
        points2=_optional(body, "points2", np.float64),
        model=body.get("model"),
        timing_ms=_freeze(body.get("timing_ms")),
        extra=_extra(body, _ESSENTIAL_KEYS),
    )


def parse_subspace(reply: Reply | Mapping[str, Any]) -> SubspaceResult:
    """Body of /v1/subspace/detect -> :class:`SubspaceResult` (``basis`` as float64 [k, D])."""
    body = _require_mapping(reply) if isinstance(reply, Reply) else reply
    inliers = decode_array(body["inliers"], "inliers", np.int64)
    raw = body.get("subspace")
    subspace = None
    if raw is not None:
        origin = decode_array(raw["origin"], "subspace.origin", np.float64).reshape(-1)
        basis = np.atleast_2d(decode_array(raw["basis"], "subspace.basis", np.float64))
        if basis.shape[1] != origin.shape[0]:
            raise ValueError(f"subspace.basis must have {origin.shape[0]} columns, got shape {basis.shape}")
        subspace = Subspace(origin=origin, basis=basis)
    return SubspaceResult(
        inlier_probability=decode_array(body["inlier_probability"], "inlier_probability", np.float32),
        inliers=inliers,
        num_inliers=int(body.get("num_inliers", inliers.shape[0])),
        subspace=subspace,
        reason=body.get("reason"),
        model=body.get("model"),
        timing_ms=_freeze(body.get("timing_ms")),
        extra=_extra(body, _SUBSPACE_KEYS),
    )


def parse_models(reply: Reply) -> list[ModelInfo]:
    """Body of /v1/models (``{"models": [...]}`` or a bare list) -> list of :class:`ModelInfo`."""
    items = reply.body["models"] if isinstance(reply.body, Mapping) else reply.body
    if not isinstance(items, list):
        raise TypeError(f"expected a list of models, got {type(items).__name__}")
    out = []
    for item in items:
        out.append(
            ModelInfo(
                name=str(item["name"]),
                task=str(item["task"]),
                dimension=_int_or_none(item.get("dimension")),
                kernel=item.get("kernel"),
                channels=item.get("channels"),
                num_parameters=_int_or_none(item.get("num_parameters", item.get("parameter_count"))),
                sha256=item.get("sha256"),
                training=_freeze(item.get("training")),
                metrics=_freeze(item.get("metrics")),
                extra=_extra(item, _MODEL_KEYS | {"parameter_count"}),
            )
        )
    return out


def parse_health(reply: Reply) -> HealthStatus:
    """Body of /healthz -> :class:`HealthStatus`."""
    body = _require_mapping(reply)
    return HealthStatus(status=str(body["status"]), extra=_extra(body, {"status"}))


def parse_ready(reply: Reply) -> ReadinessStatus:
    """Reply of /readyz (200 or 503) -> :class:`ReadinessStatus`."""
    return ReadinessStatus(ready=reply.status_code == 200, status_code=reply.status_code, detail=reply.body)


def _parse_batch(reply: Reply, parse_item: Callable[[Mapping[str, Any]], T], expected: int) -> list[T]:
    results = _require_mapping(reply)["results"]
    if not isinstance(results, list) or len(results) != expected:
        count = len(results) if isinstance(results, list) else type(results).__name__
        raise ValueError(f"batch answered {count} results for {expected} items")
    return [parse_item(item) for item in results]


def _decode_body(content: bytes, text: bool) -> Any:
    if text:
        return content.decode("utf-8", errors="replace")
    if not content:
        return None
    return json.loads(content)


def error_message(body: Any, text: str, reason: str) -> str:
    """The server's explanation of an error response.

    Args:
        body: decoded JSON body, or None when it was not JSON.
        text: raw body text.
        reason: HTTP reason phrase, used when the body says nothing.

    Returns:
        FastAPI's ``detail`` string; for a 422 list of details, ``"loc.path: msg"`` items joined by ``"; "``;
        else the body text (first 1,000 characters); else the reason phrase.
    """
    if isinstance(body, Mapping):
        detail = body.get("detail", body.get("message", body.get("error")))
        if isinstance(detail, str):
            return detail
        if isinstance(detail, list):
            parts = []
            for item in detail:
                if isinstance(item, Mapping):
                    location = ".".join(str(part) for part in item.get("loc", ()))
                    message = str(item.get("msg", item))
                    parts.append(f"{location}: {message}" if location else message)
                else:
                    parts.append(str(item))
            return "; ".join(parts)
        if detail is not None:
            return json.dumps(detail)
    text = text.strip()
    return text[:1000] if text else (reason or "error")


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a Retry-After header value.

    Args:
        value: delay-seconds (``"2"``, ``"0.5"``) or an HTTP-date (RFC 9110), or None.
        now: current POSIX time in seconds (defaults to ``time.time()``), for HTTP-dates.

    Returns:
        Seconds (>= 0), or None when the header is absent or unparseable.
    """
    if value is None:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            moment = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if moment is None:
            return None
        seconds = moment.timestamp() - (time.time() if now is None else now)
    if not math.isfinite(seconds):
        return None
    return max(seconds, 0.0)


def error_from_response(
    status_code: int, headers: httpx.Headers, content: bytes, reason: str = ""
) -> APIStatusError:
    """Build the exception for an error response (class from ``errors.STATUS_ERRORS``).

    Args:
        status_code: HTTP status (4xx / 5xx).
        headers: response headers (X-Request-ID and Retry-After are read).
        content: raw body.
        reason: HTTP reason phrase.
    """
    text = content.decode("utf-8", errors="replace")
    try:
        body: Any = json.loads(text) if text else None
    except ValueError:
        body = text
    message = error_message(body if not isinstance(body, str) else None, text, reason)
    kind = STATUS_ERRORS.get(status_code, APIStatusError)
    fields = body if isinstance(body, Mapping) else {}
    common = {
        "status_code": status_code,
        "request_id": headers.get(C.REQUEST_ID_HEADER) or _str_or_none(fields.get("request_id")),
        "body": body,
        "headers": headers,
        "field": _str_or_none(fields.get("field")),
    }
    if kind is ServiceUnavailableError:
        return ServiceUnavailableError(
            message, retry_after=parse_retry_after(headers.get("Retry-After")), **common
        )
    return kind(message, **common)


def _str_or_none(value: Any) -> str | None:
    return None if value is None else str(value)


def handle_response(
    spec: RequestSpec[T], status_code: int, headers: httpx.Headers, content: bytes, reason: str = ""
) -> T:
    """Interpret one HTTP response for ``spec``.

    Returns:
        The parsed result when ``status_code`` is in ``spec.ok_statuses``.

    Raises:
        APIStatusError: (a subclass by status) for any other status.
        APIResponseError: when a successful body breaks the contract.
    """
    if status_code not in spec.ok_statuses:
        raise error_from_response(status_code, headers, content, reason)
    request_id = headers.get(C.REQUEST_ID_HEADER)
    try:
        body = _decode_body(content, spec.text)
    except ValueError as exc:
        raise APIResponseError(
            f"{spec.method} {spec.path}: response is not JSON: {exc}",
            status_code=status_code,
            request_id=request_id,
            body=content.decode("utf-8", errors="replace"),
        ) from None
    try:
        return spec.parse(Reply(status_code, headers, body))
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        problem = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        raise APIResponseError(
            f"{spec.method} {spec.path}: unexpected response: {problem}",
            status_code=status_code,
            request_id=request_id,
            body=body,
        ) from exc


def connection_error(exc: httpx.TransportError, url: str) -> APIConnectionError:
    """Wrap an httpx transport failure (no response) in :class:`APIConnectionError` / :class:`APITimeoutError`."""
    kind = APITimeoutError if isinstance(exc, httpx.TimeoutException) else APIConnectionError
    what = "timed out" if kind is APITimeoutError else "failed"
    error = kind(
        f"request to {url} {what}: {type(exc).__name__}: {exc}", request=getattr(exc, "_request", None)
    )
    error.__cause__ = exc
    return error


def _retryable(error: HdconvError) -> bool:
    if isinstance(error, APIStatusError):
        return error.status_code in C.RETRY_STATUSES
    if isinstance(error, APIConnectionError):
        # A read timeout means the server has the request and is still computing: sending it again would
        # only double its load. Every other transport failure happened before the server had the request
        # (connect, pool, write) or lost the replica (reset, closed keep-alive), so a retry is safe: every
        # route is a pure computation.
        return not isinstance(error.__cause__, httpx.ReadTimeout)
    return False


def retry_delay(
    error: HdconvError, attempt: int, max_retries: int, rng: random.Random | None = None
) -> float | None:
    """Seconds to wait before retrying after ``error``, or None to raise it.

    Policy (STYLE.md section 6): retry 502 / 503 / 504 and connection errors (not read timeouts), never a
    4xx or a 500. Wait the server's Retry-After when it sent one in (0, MAX_RETRY_AFTER] seconds; give up at
    once when it asks for longer (the hdconv server says 3600 s for a task it has no checkpoint for);
    otherwise wait ``min(INITIAL_RETRY_DELAY * 2**attempt, MAX_RETRY_DELAY)`` scaled by a uniform jitter
    in ``[1 - RETRY_JITTER, 1]`` so that clients that failed together do not come back together.

    Args:
        error: what the attempt raised.
        attempt: 0 for the first retry, 1 for the second, ...
        max_retries: retries allowed in all; None is returned once ``attempt >= max_retries``.
        rng: random source for the jitter (defaults to the ``random`` module).
    """
    if attempt >= max_retries or not _retryable(error):
        return None
    retry_after = None
    if isinstance(error, APIStatusError):
        retry_after = parse_retry_after(error.headers.get("Retry-After"))
    if retry_after is not None and retry_after > C.MAX_RETRY_AFTER:
        return None  # e.g. 3600 s for a task with no checkpoint: the server says a retry now is pointless
    if retry_after is not None and retry_after > 0:
        return retry_after
    backoff = min(C.INITIAL_RETRY_DELAY * 2.0**attempt, C.MAX_RETRY_DELAY)
    return backoff * (1.0 - C.RETRY_JITTER * (rng or random).random())


def not_ready_error(base_url: str, timeout: float, last: str) -> APITimeoutError:
    """The error ``wait_until_ready`` raises when the deadline passes."""
    return APITimeoutError(f"{base_url} not ready after {timeout:g} s (last: {last})")

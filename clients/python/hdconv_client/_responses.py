"""Responses: the body of each route parsed into the frozen result types, and an error status into the exception
of ``errors.STATUS_ERRORS``; pure functions, no I/O.
"""

from __future__ import annotations

import email.utils
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, TypeVar

import httpx
import numpy as np

from . import _constants as C
from ._wire import decode_array
from .errors import (
    STATUS_ERRORS,
    APIConnectionError,
    APIResponseError,
    APIStatusError,
    APITimeoutError,
    ServiceUnavailableError,
)
from .types import (
    EssentialResult,
    HealthStatus,
    ModelInfo,
    ReadinessStatus,
    RegistrationResult,
    Subspace,
    SubspaceResult,
)

if TYPE_CHECKING:  # the spec is built by _requests, which imports the parsers from here
    from ._requests import RequestSpec

__all__ = [
    "Reply",
    "connection_error",
    "error_from_response",
    "error_message",
    "handle_response",
    "parse_batch",
    "parse_essential",
    "parse_health",
    "parse_models",
    "parse_ready",
    "parse_registration",
    "parse_retry_after",
    "parse_subspace",
]

T = TypeVar("T")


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



def _freeze(value: Any) -> Mapping[str, Any]:
    return MappingProxyType(dict(value)) if isinstance(value, Mapping) else MappingProxyType({})


def _freeze_numbers(body: Mapping[str, Any], name: str, kind: type) -> Mapping[str, Any]:
    """``body[name]``, a name -> number mapping (``kind`` float or int), read-only; empty where absent or null."""
    value = body.get(name)
    if value is None:
        return MappingProxyType({})
    try:
        if not isinstance(value, Mapping):
            raise TypeError(f"a mapping of estimator names to numbers, got {type(value).__name__}")
        return MappingProxyType({str(key): kind(number) for key, number in value.items()})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: {exc}") from None


def _extra(body: Mapping[str, Any], known: set[str]) -> Mapping[str, Any]:
    return MappingProxyType(
        {key: value for key, value in body.items() if key not in known and key != "array_encoding"}
    )


def _optional(body: Mapping[str, Any], key: str, dtype: Any) -> np.ndarray | None:
    value = body.get(key)
    return None if value is None else decode_array(value, key, dtype)


def _int_or_none(value: Any) -> int | None:
    return None if value is None else int(value)


def _optional_str(value: Any, name: str) -> str | None:
    """``value`` if it is a string or None, else ValueError naming ``name`` (a field the contract types)."""
    if value is not None and not isinstance(value, str):
        raise ValueError(f"{name} must be a string, got {type(value).__name__}")
    return value


def _require_mapping(reply: Reply) -> Mapping[str, Any]:
    if not isinstance(reply.body, Mapping):
        raise TypeError(f"expected a JSON object, got {type(reply.body).__name__}")
    return reply.body


_REGISTRATION_KEYS = {f for f in RegistrationResult.__dataclass_fields__}
_ESSENTIAL_KEYS = {f for f in EssentialResult.__dataclass_fields__}
_SUBSPACE_KEYS = {f for f in SubspaceResult.__dataclass_fields__}
_MODEL_KEYS = {f for f in ModelInfo.__dataclass_fields__}


def _estimate_fields(body: Mapping[str, Any], known: set[str]) -> dict[str, Any]:
    """The fields every estimate (registration, essential) carries besides its geometry."""
    return {
        "num_inliers": int(body["num_inliers"]),
        "inliers": _optional(body, "inliers", np.int64),
        "inlier_probability": _optional(body, "inlier_probability", np.float32),
        "reason": body.get("reason"),
        "num_correspondences": _int_or_none(body.get("num_correspondences")),
        "model": body.get("model"),
        "timing_ms": _freeze(body.get("timing_ms")),
        "extra": _extra(body, known),
    }


def parse_registration(reply: Reply | Mapping[str, Any]) -> RegistrationResult:
    """Body of a registration route -> :class:`RegistrationResult` (``transform`` as float64 [4, 4])."""
    body = _require_mapping(reply) if isinstance(reply, Reply) else reply
    transform = _optional(body, "transform", np.float64)
    if transform is not None and transform.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got shape {transform.shape}")
    common = _estimate_fields(body, _REGISTRATION_KEYS)  # shared fields first, then the route's arrays
    return RegistrationResult(
        transform=transform, correspondences=_optional(body, "correspondences", np.int64), **common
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
    common = _estimate_fields(body, _ESSENTIAL_KEYS)
    return EssentialResult(
        essential=essential,
        rotation=rotation,
        translation=translation,
        points1=_optional(body, "points1", np.float64),
        points2=_optional(body, "points2", np.float64),
        verified_inliers=_optional(body, "verified_inliers", np.int64),
        descriptor=_optional_str(body.get("descriptor"), "descriptor"),
        **common,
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
                estimator_thresholds=_freeze_numbers(item, "estimator_thresholds", float),
                estimator_search_inliers=_freeze_numbers(item, "estimator_search_inliers", int),
                estimator_refine_probability=_freeze_numbers(item, "estimator_refine_probability", float),
                descriptor=_optional_str(item.get("descriptor"), "descriptor"),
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


def parse_batch(reply: Reply, parse_item: Callable[[Mapping[str, Any]], T], expected: int) -> list[T]:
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


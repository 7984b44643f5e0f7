"""Errors the service raises on purpose, and the handlers that turn every error into a JSON response.

Hierarchy (each carries the HTTP status it becomes; the body is ``{"detail", "field", "request_id"}``)::

    ServiceError
    ├── InputError            400  well-formed but unusable input (NaN, shape, lengths, too few points, singular K)
    ├── Unauthorized          401  an API key is configured and the request's is missing or wrong
    ├── TooLarge              413  a body, a point count or an image over the configured limits
    ├── UnsupportedMediaType  415  a body that is not the content type the route reads
    ├── Unavailable           503  + Retry-After: queue full, model warming or absent, server shutting down
    └── DeadlineExceeded      504  the request's time budget (HDCONV_REQUEST_TIMEOUT_S) ran out

408 (body too slow) and 413 of a streamed body come from ``service.guard`` as Starlette HTTP exceptions.

Malformed bodies stay FastAPI's 422 (``{"detail": [{"loc", "msg", "type"}]}``), minus the echoed input, which
for a 64 MB body would be 64 MB of error message. Anything else is a bug: it is logged with its traceback and
answered 500 with the request id (by ``service.guard.RequestGuard``, which keeps the connection open), and the
server keeps serving. Every JSON body is rendered by :class:`JsonResponse`: never a ``NaN`` / ``Infinity`` token.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import pydantic_core
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from hdcore.pipelines.checks import CheckError, TooMany

__all__ = [
    "ERROR_RESPONSES",
    "DeadlineExceeded",
    "ErrorResponse",
    "InputError",
    "JsonResponse",
    "ServiceError",
    "TooLarge",
    "Unauthorized",
    "Unavailable",
    "UnsupportedMediaType",
    "check_failure",
    "install_error_handlers",
]

logger = logging.getLogger("hdconv.service")


class ServiceError(Exception):
    """Base of the errors the service raises deliberately.

    Args:
        message: what went wrong, for the client; names the offending argument where there is one.
        field: dotted path of the request field at fault (``"source"``, ``"items.2.K1"``), or None.
    """

    status_code = 500

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def headers(self) -> dict[str, str]:
        """Extra response headers (``Retry-After``, ``WWW-Authenticate``)."""
        return {}


class InputError(ServiceError):
    """400: the body parsed, but its values cannot be used (NaN, wrong shape or dimension, singular K, ...)."""

    status_code = 400


class Unauthorized(ServiceError):
    """401: an API key is configured and the request did not present it."""

    status_code = 401

    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": "Bearer"}


class TooLarge(ServiceError):
    """413: a body, point count, batch or image over the configured limits."""

    status_code = 413


class UnsupportedMediaType(ServiceError):
    """415: the request's Content-Type is not the one the route reads."""

    status_code = 415


class Unavailable(ServiceError):
    """503 with ``Retry-After``: the work cannot be taken now (queue full, deadline, model warming or absent).

    Args:
        message: why.
        retry_after_s: seconds the client should wait; rounded up to a whole second, at least 1.
        field: the request field that selected the unavailable model, if any.
    """

    status_code = 503

    def __init__(self, message: str, *, retry_after_s: float = 1.0, field: str | None = None) -> None:
        super().__init__(message, field=field)
        self.retry_after_s = retry_after_s

    def headers(self) -> dict[str, str]:
        # Retry-After takes whole seconds (RFC 9110 10.2.3).
        return {"Retry-After": str(max(1, math.ceil(self.retry_after_s)))}


class DeadlineExceeded(ServiceError):
    """504: the request's time budget (HDCONV_REQUEST_TIMEOUT_S, from its arrival) ran out; its work was
    abandoned (queued jobs cancelled)."""

    status_code = 504


def check_failure(exc: CheckError, *, rows_limit: str = "HDCONV_MAX_POINTS") -> ServiceError:
    """The HTTP answer to an input check that failed (``hdcore.pipelines.checks``): the one mapping of the service.

    Args:
        exc: the check's error; its ``name`` is the request field (``"items.0.source"``), its message reads
            ``"<field> must ..., got ..."``.
        rows_limit: the setting that bounds the rows of this field (named in a 413).

    Returns:
        :class:`TooLarge` (413) naming the setting for a size bound (``TooMany``), else :class:`InputError` (400).
    """
    if isinstance(exc, TooMany):
        setting = rows_limit if exc.axis == "rows" else "HDCONV_MAX_DIMENSION"
        return TooLarge(f"{exc}: over the limit {setting}={exc.limit}", field=exc.name)
    return InputError(str(exc), field=exc.name)


class JsonResponse(JSONResponse):
    """JSONResponse rendered by pydantic-core (Rust): several times faster than ``json.dumps`` on the long
    float lists of list-encoded responses, and a non-finite float is written as ``null``, never as the tokens
    ``NaN`` / ``Infinity`` (which are not JSON; ``json.dumps`` would write them, Starlette's default refuses)."""

    def render(self, content: Any) -> bytes:
        return pydantic_core.to_json(content, inf_nan_mode="null")


class ErrorResponse(BaseModel):
    """Body of every 400, 401, 408, 413, 415, 500, 503 and 504 answer."""

    detail: str
    field: str | None = None
    request_id: str | None = None


# For the OpenAPI document (and hence schemathesis): every route may answer these.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "Well-formed but unusable input"},
    401: {"model": ErrorResponse, "description": "API key missing or wrong"},
    408: {"model": ErrorResponse, "description": "Body not received within HDCONV_BODY_TIMEOUT_S"},
    413: {"model": ErrorResponse, "description": "Body, point count or image over the limits"},
    415: {"model": ErrorResponse, "description": "Wrong Content-Type"},
    503: {"model": ErrorResponse, "description": "Queue full, model unavailable or server shutting down"},
    504: {"model": ErrorResponse, "description": "The request's time budget ran out"},
}


def _request_id(request: Request) -> str | None:
    return request.scope.get("hdconv.request_id")


def error_json(request: Request, status: int, detail: str, field: str | None, headers=None) -> JSONResponse:
    """Build the JSON error response every handler uses."""
    body = {"detail": detail, "field": field, "request_id": _request_id(request)}
    return JsonResponse(body, status_code=status, headers=headers)


async def _service_error_handler(request: Request, exc: ServiceError) -> JSONResponse:
    level = logging.WARNING if exc.status_code >= 500 else logging.INFO
    logger.log(level, "%d %s (field=%s)", exc.status_code, exc.message, exc.field)
    return error_json(request, exc.status_code, exc.message, exc.field, exc.headers())


_STATUS_FIELDS = {408: "body", 413: "body", 415: "content-type"}


async def _http_error_handler(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    # Starlette's own errors (404, 405, the body limit's 413, a multipart parse failure's 400) get our body shape.
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if exc.status_code == 413:
        detail = "request body is larger than HDCONV_MAX_BODY_MB allows"
    return error_json(request, exc.status_code, detail, _STATUS_FIELDS.get(exc.status_code), exc.headers)


def _clean_error(error: dict[str, Any]) -> dict[str, Any]:
    # Drop "input" (the offending value, possibly the whole body) and make ctx JSON-safe.
    cleaned = {"loc": list(error.get("loc", ())), "msg": str(error.get("msg", "")), "type": error.get("type", "")}
    ctx = error.get("ctx")
    if ctx:
        cleaned["ctx"] = {key: value if isinstance(value, int | str) else str(value) for key, value in ctx.items()}
    return cleaned


async def _validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = [_clean_error(error) for error in exc.errors()]
    logger.info("422 %s", "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors[:5]))
    return JsonResponse(jsonable_encoder({"detail": errors}), status_code=422)


async def _unexpected_error_handler(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error: %s", exc)
    return error_json(request, 500, "internal error; see the server log for this request id", None)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers above on ``app``."""
    # Starlette types a handler as taking any Exception; each of these gets only its own class.
    app.add_exception_handler(ServiceError, _service_error_handler)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error_handler)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, _validation_error_handler)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _unexpected_error_handler)

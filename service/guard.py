"""``RequestGuard``: the pure-ASGI layer that decides what a request may cost before the app reads a byte of it.

In this order, from the request line and headers alone (nothing of the body is read, decoded or buffered):

1. **API key** (401): when HDCONV_API_KEY is set, every path but the probes and the API document needs
   ``Authorization: Bearer <key>`` or ``X-API-Key: <key>``.
2. **Declared size** (413): a ``Content-Length`` over HDCONV_MAX_BODY_MB.
3. **Admission** (503 + Retry-After): inference routes (``POST /v1/registration|essential|subspace/...``) hold one
   of HDCONV_MAX_QUEUE + HDCONV_MAX_BATCH slots for their whole life; none free, or the server draining for
   shutdown, is a 503.

Then, while the app runs:

* the body is counted as it streams (a chunked body over the limit: 413 as soon as it passes it) and must
  arrive within HDCONV_BODY_TIMEOUT_S (408 otherwise);
* the whole request runs under its time budget, HDCONV_REQUEST_TIMEOUT_S from its arrival (504 at expiry), or
  less when the client asks for less with ``X-Request-Timeout: <seconds>`` (a client's own deadline, as gRPC
  propagates one; it can only shorten the server's).
  Expiry cancels the route's task: a job still queued for an estimator thread or the model is cancelled with
  it, and a job already running finishes on its own (every stage is bounded by the input caps) for nobody;
* an exception that escaped every handler (a bug) is answered 500 with the request id, without closing the
  connection.

A refusal of a request whose unread body is large (or chunked) says ``Connection: close``: discarding it would
cost what refusing early saves. Everything else keeps the connection alive.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import math
import time
from dataclasses import dataclass

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import (
    DeadlineExceeded,
    InputError,
    ServiceError,
    TooLarge,
    Unauthorized,
    Unavailable,
    error_json,
)

__all__ = ["PUBLIC_PATHS", "TIMEOUT_HEADER", "InFlight", "RequestGuard", "check_api_key", "is_inference",
           "request_budget_s"]

logger = logging.getLogger("hdconv.service")

# Probes must work without the secret (a load balancer has none); the API document describes the API to anyone.
PUBLIC_PATHS = frozenset({"/healthz", "/readyz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"})
_INFERENCE_PREFIXES = ("/v1/registration/", "/v1/essential/", "/v1/subspace/")
# An unread body up to this size is read and discarded by the server to keep the connection; beyond, the
# refusal closes it (bytes).
_DISCARD_LIMIT = 1 << 20
TIMEOUT_HEADER = "X-Request-Timeout"


def request_budget_s(headers: Headers, server_budget_s: float) -> float:
    """The request's time budget, seconds: HDCONV_REQUEST_TIMEOUT_S, or the client's shorter
    ``X-Request-Timeout`` (a positive number of seconds).

    Raises:
        InputError: the header is not a positive finite number (400).
    """
    value = headers.get(TIMEOUT_HEADER.lower())
    if value is None:
        return server_budget_s
    try:
        asked = float(value)
    except ValueError:
        asked = float("nan")
    if not (asked > 0 and math.isfinite(asked)):
        raise InputError(f"{TIMEOUT_HEADER.lower()}: expected a positive number of seconds, got {value[:40]!r}",
                         field=TIMEOUT_HEADER.lower())
    return min(asked, server_budget_s)


def is_inference(scope: Scope) -> bool:
    """True for the routes that take model or estimator work (``POST /v1/<task>/...``)."""
    return scope["method"] == "POST" and scope["path"].startswith(_INFERENCE_PREFIXES)


def check_api_key(expected: str | None, headers: Headers) -> None:
    """Accept when no key is configured, or when ``Authorization: Bearer <key>`` or ``X-API-Key: <key>``
    carries it; compared in constant time.

    Raises:
        Unauthorized: a key is configured and neither header carries it (401).
    """
    if expected is None:
        return
    offered = []
    scheme, _, token = headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        offered.append(token.strip())
    if headers.get("x-api-key"):
        offered.append(headers["x-api-key"])
    # compare_digest on every offered value (no early exit) so timing says nothing about which one was tried.
    matches = [hmac.compare_digest(value.encode(), expected.encode()) for value in offered]
    if not any(matches):
        reason = "missing API key" if not offered else "wrong API key"
        raise Unauthorized(f"{reason}: send Authorization: Bearer <key> or X-API-Key: <key>", field="authorization")


class RequestTimeout(StarletteHTTPException):
    """408: the body did not arrive within HDCONV_BODY_TIMEOUT_S (raised from ``receive``)."""

    def __init__(self, timeout_s: float) -> None:
        super().__init__(408, f"body: not received within HDCONV_BODY_TIMEOUT_S={timeout_s:g} s",
                         headers={"Connection": "close"})


class BodyTooLarge(StarletteHTTPException):
    """413: a streamed body passed HDCONV_MAX_BODY_MB (raised from ``receive``)."""

    def __init__(self) -> None:
        super().__init__(413, "request body is larger than HDCONV_MAX_BODY_MB allows", headers={"Connection": "close"})


@dataclass(eq=False)
class _Request:
    timeout: asyncio.Timeout
    cancelled_for_shutdown: bool = False


class InFlight:
    """The requests being served, so that shutdown can end those still running after the grace period."""

    def __init__(self) -> None:
        self._requests: set[_Request] = set()

    def __len__(self) -> int:
        return len(self._requests)

    def add(self, request: _Request) -> None:
        self._requests.add(request)

    def discard(self, request: _Request) -> None:
        self._requests.discard(request)

    def cancel_all(self) -> int:
        """Expire every in-flight request now; each answers 503 "shutting down". Returns how many."""
        now = asyncio.get_running_loop().time()
        requests = list(self._requests)
        for request in requests:
            request.cancelled_for_shutdown = True
            request.timeout.reschedule(now)
        return len(requests)


class RequestGuard:
    """The ASGI middleware described in the module docstring.

    Args:
        app: the wrapped ASGI app.
        state: the FastAPI ``app.state``: ``settings``, ``admission``, ``in_flight`` and ``draining`` (bool,
            set on SIGTERM) are read from it per request, so tests and the lifespan may replace them.
    """

    def __init__(self, app: ASGIApp, state) -> None:
        self.app = app
        self.state = state

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        settings = self.state.settings
        headers = Headers(scope=scope)
        declared = _content_length(headers)
        # Refusing leaves the body unread: keep the connection only when the rest is cheap to discard.
        unread_is_cheap = declared is not None and declared <= _DISCARD_LIMIT
        try:
            if scope["path"] not in PUBLIC_PATHS and scope["method"] != "OPTIONS":
                key = settings.api_key.get_secret_value() if settings.api_key is not None else None
                check_api_key(key, headers)
            if declared is not None and declared > settings.max_body_bytes:
                raise TooLarge("request body is larger than HDCONV_MAX_BODY_MB allows", field="body")
            budget_s = request_budget_s(headers, settings.request_timeout_s)
            inference = is_inference(scope)
            if inference and getattr(self.state, "draining", False):
                raise Unavailable("server is shutting down; retry on another instance", retry_after_s=1.0)
            slot = self.state.admission.admit() if inference else None
            if slot is not None:
                slot.__enter__()
        except ServiceError as exc:
            extra = {} if unread_is_cheap else {"Connection": "close"}
            response = error_json(Request(scope), exc.status_code, exc.message, exc.field, {**exc.headers(), **extra})
            await response(scope, receive, send)
            return
        if slot is not None:
            scope["hdconv.admitted"] = True
        scope["hdconv.budget_s"] = budget_s
        try:
            await self._serve(scope, receive, send, settings, budget_s)
        finally:
            if slot is not None:
                slot.__exit__(None, None, None)

    async def _serve(self, scope: Scope, receive: Receive, send: Send, settings, budget_s: float) -> None:
        loop = asyncio.get_running_loop()
        started = scope.get("hdconv.start")
        arrival = loop.time() if started is None else loop.time() - max(0.0, time.perf_counter() - started)
        body_deadline = arrival + settings.body_timeout_s
        state = {"received": 0, "body_done": False, "response_started": False, "response_done": False}

        async def guarded_receive() -> Message:
            if state["body_done"]:
                return await receive()
            try:
                async with asyncio.timeout_at(body_deadline):
                    message = await receive()
            except TimeoutError:
                raise RequestTimeout(settings.body_timeout_s) from None
            if message["type"] == "http.request":
                state["received"] += len(message.get("body", b""))
                if state["received"] > settings.max_body_bytes:
                    raise BodyTooLarge()
                if not message.get("more_body", False):
                    state["body_done"] = True
            return message

        async def guarded_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                state["response_started"] = True
            elif message["type"] == "http.response.body" and not message.get("more_body", False):
                state["response_done"] = True
            await send(message)

        in_flight: InFlight = self.state.in_flight
        entry: _Request | None = None
        try:
            async with asyncio.timeout_at(arrival + budget_s) as timeout:
                entry = _Request(timeout)
                in_flight.add(entry)
                await self.app(scope, guarded_receive, guarded_send)
        except TimeoutError:
            if state["response_started"]:
                raise  # half a response went out; only closing the connection can tell the client
            if entry is not None and entry.cancelled_for_shutdown:
                error: ServiceError = Unavailable("server is shutting down; the request was not completed")
            else:
                error = DeadlineExceeded(
                    f"the request's time budget of {budget_s:g} s (HDCONV_REQUEST_TIMEOUT_S="
                    f"{settings.request_timeout_s:g}, or {TIMEOUT_HEADER}) ran out; its remaining work was abandoned"
                )
            logger.warning("%d %s", error.status_code, error.message)
            await error_json(Request(scope), error.status_code, error.message, error.field, error.headers())(
                scope, receive, send)
        except Exception as exc:  # noqa: BLE001 - a bug: answer 500 and keep serving (and the connection)
            if state["response_started"]:
                raise
            logger.exception("unhandled error: %s", exc)
            await error_json(Request(scope), 500, "internal error; see the server log for this request id",
                             None)(scope, receive, send)
        finally:
            if entry is not None:
                in_flight.discard(entry)


def _content_length(headers: Headers) -> int | None:
    value = headers.get("content-length")
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        return None

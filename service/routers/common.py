"""What every inference route does around its pipeline: stage timings, the batched forward, worker threads.

A route is: validate (event loop, cheap) -> pipeline input -> :func:`run_network` (dynamic batcher, model
thread) -> pipeline estimate via :func:`run_in_worker` (estimator threads) -> JSON response. Nothing heavy runs
on the event loop, so one slow RANSAC never stalls ``/healthz`` or the batcher.

Time budget: ``service.guard.RequestGuard`` runs the route under HDCONV_REQUEST_TIMEOUT_S and cancels it at
expiry (504). Cancelling the route cancels the awaited futures: a job still queued for an estimator thread is
dropped (``run_in_executor`` chains the cancellation), an item still queued for the model is skipped by the
batcher. The pipelines know nothing of HTTP or deadlines; the caps on their inputs (points after
downsampling, SIFT pixels, points per forward) bound what a job already running can still cost.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import functools
import inspect
import json
import logging
import sys
import time
from collections.abc import Awaitable, Callable, Coroutine, Iterator, Sequence
from typing import Any, TypeVar

import pydantic_core
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel

from hdcore.inference import NetworkInput
from hdcore.pipelines.checks import CheckError
from service.batcher import BatchResult
from service.deps import AdmissionDep, JsonBodyDep, RegistryDep, SettingsDep
from service.errors import DeadlineExceeded, InputError, JsonResponse, ServiceError, TooLarge, check_failure
from service.registry import ModelRegistry, ServedModel
from service.schemas.common import ResponseModel
from service.settings import Settings

__all__ = ["FastJsonResponse", "JsonRoute", "StageTimer", "add_correspondence_routes", "admit", "json_response",
           "pipeline_errors",
           "run_batch_route", "run_in_worker", "run_network"]

T = TypeVar("T")
P = TypeVar("P")  # a route's prepared item
R = TypeVar("R", bound=ResponseModel)  # a route's response model
logger = logging.getLogger("hdconv.service")


class StageTimer:
    """Milliseconds per stage of one request, for the response's ``timing_ms``.

    The ``parse`` stage runs from the moment the request reached the service (the middleware's clock) to the
    route's first line: receiving the body, JSON decoding and array parsing.
    """

    def __init__(self, request: Request) -> None:
        now = time.perf_counter()
        self._start = request.scope.get("hdconv.start", now)
        self._last = now
        self.stages: dict[str, float] = {"parse": (now - self._start) * 1e3}

    def mark(self, stage: str) -> None:
        """Close ``stage`` at now (adds to it when it was already timed)."""
        now = time.perf_counter()
        self.stages[stage] = self.stages.get(stage, 0.0) + (now - self._last) * 1e3
        self._last = now

    def add_batch(self, result: BatchResult) -> None:
        """Split the time spent in the batcher into ``queue`` and ``network`` (the shared forward)."""
        now = time.perf_counter()
        self.stages["queue"] = self.stages.get("queue", 0.0) + result.queue_ms
        self.stages["network"] = self.stages.get("network", 0.0) + result.network_ms
        self._last = now

    def fork(self) -> StageTimer:
        """An independent copy (same arrival time and stages so far), for one item of a batch request."""
        copy = object.__new__(StageTimer)
        copy._start, copy._last, copy.stages = self._start, self._last, dict(self.stages)
        return copy

    def elapsed_s(self) -> float:
        """Seconds since the request arrived."""
        return time.perf_counter() - self._start

    def done(self) -> dict[str, float]:
        """The stages plus ``total`` (arrival to now), rounded to microseconds."""
        stages = {key: round(value, 3) for key, value in self.stages.items()}
        stages["total"] = round(self.elapsed_s() * 1e3, 3)
        return stages


def admit(model: ServedModel, item: NetworkInput, field: str | None = None) -> NetworkInput:
    """Check once, when the request arrives, that ``model`` can take ``item`` (``Predictor.validate``).

    Every route calls it before :func:`run_network`, so an item the network cannot take never joins (and spoils) a
    batch, and a batch request fails before any of its items runs; the batcher then runs the forward with
    ``validated=True`` and checks nothing again.

    Raises:
        InputError: 400 naming ``field`` (e.g. ``"voxel_size"``: the grid coordinates are out of range).
    """
    try:
        model.predictor.validate(item)
    except ValueError as exc:
        prefix = f"{field}: " if field else ""
        raise InputError(f"{prefix}the model cannot take this input: {exc}", field=field) from None
    return item


async def run_network(request: Request, model: ServedModel, item: NetworkInput, timer: StageTimer,
                      field: str | None = None) -> BatchResult:
    """Inlier probabilities of one ``NetworkInput`` (checked by :func:`admit`) through the model's batcher.

    The deadline is what is left of the request's budget (HDCONV_REQUEST_TIMEOUT_S or the client's shorter
    ``X-Request-Timeout``) since it arrived.

    Args:
        field: the request field to name when the model refuses the item (e.g. ``"voxel_size"``).

    Raises:
        Unavailable: queue full (503 + Retry-After).
        DeadlineExceeded: the budget ran out before or while the item waited (504).
        InputError: the model refused the item, 400 naming ``field``.
    """
    batcher = request.app.state.batchers[model.name]
    budget_s = request.scope.get("hdconv.budget_s", request.app.state.settings.request_timeout_s)
    remaining = budget_s - timer.elapsed_s()
    if remaining <= 0:
        raise DeadlineExceeded("the request's time budget ran out before the model could run it")
    try:
        result = await batcher.submit(item, timeout_s=remaining)
    except ValueError as exc:
        prefix = f"{field}: " if field else ""
        raise InputError(f"{prefix}the model cannot take this input: {exc}", field=field) from None
    timer.add_batch(result)
    return result


async def run_in_worker(request: Request, function: Callable[..., T], /, *args: Any, **kwargs: Any) -> T:
    """Run ``function(*args, **kwargs)`` on the estimator threads, with this request's context (its id)."""
    loop = asyncio.get_running_loop()
    context = contextvars.copy_context()  # run_in_executor does not carry context variables by itself
    call = functools.partial(context.run, function, *args, **kwargs)
    return await loop.run_in_executor(request.app.state.estimator_executor, call)


def _client_data_errors() -> tuple[type[BaseException], ...]:
    # What libraries raise on data they cannot use: ValueError (numpy's LinAlgError too), RuntimeError (Open3D's
    # "voxel_size is too small", PoseLib), ArithmeticError, and OpenCV's cv2.error where OpenCV is loaded.
    errors: tuple[type[BaseException], ...] = (ValueError, RuntimeError, ArithmeticError)
    cv2 = sys.modules.get("cv2")
    return errors + ((cv2.error,) if cv2 is not None else ())


@contextlib.contextmanager
def pipeline_errors(field: str | None = None, prefix: str = "") -> Iterator[None]:
    """Turn what a pipeline raises on the client's data into a 400 naming ``field``.

    The pipelines validate their arguments with ``ValueError`` (the message names the argument); the libraries
    under them raise ``RuntimeError`` (Open3D), ``cv2.error`` and the like on inputs that passed those checks but
    that they still cannot use. Both are the client's input, so 400; the traceback is logged at warning, since a
    library error the route's validation did not foresee is worth a look.
    """
    try:
        yield
    except ServiceError:
        raise
    except CheckError as exc:  # a check of the request's arrays: its message already names the field
        raise check_failure(exc) from None
    except ValueError as exc:
        raise InputError(f"{prefix}{exc}", field=field) from None
    except _client_data_errors() as exc:
        logger.warning("pipeline failed on the request's data (field %s): %r", field, exc, exc_info=True)
        name = f"{prefix}{field}" if field else "input"
        raise InputError(f"{name}: the pipeline cannot use this input ({type(exc).__name__}: {exc})",
                         field=field) from None


FastJsonResponse = JsonResponse  # the name the routes use


async def run_batch_route(request: Request, items: Sequence[BaseModel], settings: Settings, timer: StageTimer,
                          prepare: Callable[..., P], complete: Callable[[Request, P, StageTimer], Awaitable[R]]
                          ) -> list[R]:
    """The shared body of the ``.../correspondences/batch`` routes.

    Refuses more than ``HDCONV_MAX_BATCH_ITEMS`` items (413), validates every item up front with field names
    ``items.<i>.<field>`` (``prepare(item, prefix=...)``), then completes them in chunks of one forward's worth so
    a huge batch request never fills the queue on its own. Returns the results in item order.
    """
    if len(items) > settings.max_batch_items:
        raise TooLarge(
            f"items: {len(items)} items exceed the limit HDCONV_MAX_BATCH_ITEMS={settings.max_batch_items}",
            field="items",
        )
    prepared = [prepare(item, prefix=f"items.{i}.") for i, item in enumerate(items)]
    timer.mark("prepare")
    results: list[R] = []
    chunk = max(1, min(settings.max_batch, settings.max_queue))
    for start in range(0, len(prepared), chunk):
        part = prepared[start:start + chunk]
        results.extend(await asyncio.gather(*(complete(request, p, timer.fork()) for p in part)))
    return results


def add_correspondence_routes(
    router: APIRouter,
    *,
    request_model: type[BaseModel],
    batch_request_model: type[BaseModel],
    response_model: type[ResponseModel],
    batch_response_model: type[ResponseModel],
    prepare: Callable[..., P],
    complete: Callable[[Request, P, StageTimer], Awaitable[ResponseModel]],
    summaries: tuple[str, str],
) -> None:
    """Add a task's ``POST /correspondences`` and ``POST /correspondences/batch`` to ``router``.

    Both routes are ``prepare(body, registry, settings, prefix=...)`` (the boundary validation, on the event loop)
    then ``complete(request, prepared, timer)`` (network, estimator, response model); the batch route runs every
    item's ``prepare`` before any ``complete`` (:func:`run_batch_route`) and answers ``{"results": [...]}``.

    Args:
        router: the task's router (prefix ``/v1/<task>``).
        request_model, batch_request_model: the bodies (the batch one has ``items: list[request_model]``).
        response_model, batch_response_model: what the routes answer (the batch one has ``results``).
        prepare, complete: the task's two steps.
        summaries: the two routes' docstrings (OpenAPI descriptions), single first.
    """

    async def correspondences(body: Any, request: Request, registry: ModelRegistry, settings: Settings) -> JSONResponse:
        timer = StageTimer(request)
        prepared = prepare(body, registry, settings)
        timer.mark("prepare")
        return json_response(await complete(request, prepared, timer))

    async def correspondences_batch(body: Any, request: Request, registry: ModelRegistry,
                                    settings: Settings) -> JSONResponse:
        results = await run_batch_route(request, body.items, settings, StageTimer(request),
                                        functools.partial(prepare, registry=registry, settings=settings), complete)
        return json_response(batch_response_model.model_construct(results=results))

    # FastAPI reads the body model and the dependencies from the signature: give each endpoint its own.
    for endpoint, body_model, summary in ((correspondences, request_model, summaries[0]),
                                          (correspondences_batch, batch_request_model, summaries[1])):
        endpoint.__doc__ = summary
        endpoint.__signature__ = inspect.Signature([  # type: ignore[attr-defined]
            inspect.Parameter("body", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=body_model),
            inspect.Parameter("request", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=Request),
            inspect.Parameter("registry", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=RegistryDep),
            inspect.Parameter("settings", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=SettingsDep),
        ], return_annotation=JSONResponse)
    router.post("/correspondences", response_model=response_model,
                dependencies=[JsonBodyDep, AdmissionDep])(correspondences)
    router.post("/correspondences/batch", response_model=batch_response_model,
                dependencies=[JsonBodyDep, AdmissionDep])(correspondences_batch)


def json_response(content: ResponseModel | dict[str, Any]) -> JSONResponse:
    """The route's JSON response (see :class:`service.errors.JsonResponse`: no NaN / Infinity tokens).

    ``content`` is the route's response model, built with ``model_construct`` from values the route already has
    right (no second validation); pydantic-core serializes it in Rust through the model's own serializer, so the
    body is what ``response_model`` documents (about 0.6 ms more than a plain dict for a 10,000-probability
    list-encoded registration response, a few percent of its serialization and well under 1 % of the request).
    """
    return JsonResponse(content)


class _JiterRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                # pydantic-core's parser (jiter) decodes the long number lists of list-encoded arrays 3-10x
                # faster than json.loads, and holds the GIL (which the model thread needs) that much less.
                # allow_inf_nan: NaN / Infinity tokens parse, so they reach the 400 "contains NaN or inf" check.
                self._json = pydantic_core.from_json(body, allow_inf_nan=True)
            except ValueError:
                # Invalid JSON: let the standard parser raise the JSONDecodeError FastAPI turns into its 422
                # (with the error position), or accept what it alone can read. JSON is UTF-8 (RFC 8259 8.1):
                # other bytes are a malformed body too, 422 rather than json.loads' UnicodeDecodeError (a 400).
                try:
                    text = body.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise json.JSONDecodeError(f"body is not UTF-8 ({exc.reason})", body.decode("latin-1"),
                                               exc.start) from None
                self._json = json.loads(text)
        return self._json


class JsonRoute(APIRoute):
    """APIRoute whose request bodies are decoded by pydantic-core instead of ``json.loads``."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            return await handler(_JiterRequest(request.scope, request.receive))

        return route_handler

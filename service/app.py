"""``create_app(settings)``: the FastAPI application, its middleware, routers and lifespan.

Lifespan, in order:

1. set the torch thread count (HDCONV_THREADS) and start the model threads (HDCONV_MODEL_THREADS) and the
   estimator threads;
2. load and sha256-verify every checkpoint of HDCONV_CHECKPOINT_DIR. A missing or corrupt one raises
   :class:`~service.registry.StartupError`, which uvicorn reports as a startup failure: the server never
   listens, so it cannot fail at the first request instead;
3. start one dynamic batcher per model, then warm the models up in the background; ``/readyz`` turns 200
   only after that (``/healthz`` is 200 throughout). A warm-up failure marks the instance failed and asks the
   server to exit (``app.state.request_exit``, set by :func:`service.main.serve`);
4. on shutdown (after :func:`drain` and uvicorn have finished the in-flight requests): stop the batchers, cancel
   the estimator jobs still queued, and stop the threads.

Shutdown (:func:`drain`, started by ``service.main`` on SIGTERM): ``/readyz`` turns 503 at once and new inference
requests get 503, so a load balancer stops sending; in-flight requests may finish for HDCONV_SHUTDOWN_GRACE_S;
those still running then are ended with 503 and their queued work cancelled.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version

import torch
from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from hdcore.inference import NetworkInput
from service.batcher import Admission, DynamicBatcher, ForwardThreads
from service.errors import JsonResponse, install_error_handlers
from service.guard import TIMEOUT_HEADER, InFlight, RequestGuard
from service.observability import REQUEST_ID_HEADER, Metrics, RequestContextMiddleware
from service.registry import ModelRegistry, StartupError
from service.routers import essential, health, models, registration, subspace
from service.routers import metrics as metrics_router
from service.settings import Settings

__all__ = ["create_app", "drain"]

logger = logging.getLogger("hdconv.service")

_DESCRIPTION = """High-dimensional sparse convolutional networks for geometric pattern recognition
(Choy et al., CVPR 2020): 3D registration, two-view geometry and subspace detection.

Arrays are nested lists or `{"dtype": "float32" | "float64", "shape": [...], "data": "<base64>"}`;
`"array_encoding": "base64"` asks for the latter in responses. Errors: 422 malformed body, 400 unusable values,
413 over a limit, 415 wrong content type, 401 missing API key (decided before the body is read), 408 body too
slow, 503 + Retry-After when busy, unavailable or shutting down, 504 when the request's time budget ran out."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service.

    Args:
        settings: configuration; None reads ``HDCONV_*`` from the environment now.

    Returns:
        The FastAPI app. ``app.state`` holds ``settings`` and ``metrics`` at once, and, during the lifespan,
        ``admission`` (:class:`Admission`), ``in_flight`` (:class:`~service.guard.InFlight`) and ``draining``
        at once, and, during the lifespan, ``registry`` (:class:`ModelRegistry`), ``batchers`` (model name ->
        :class:`DynamicBatcher`) and ``estimator_executor``.
    """
    settings = settings if settings is not None else Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.threads is not None:
            torch.set_num_threads(settings.threads)
        # model_threads forwards at once, of any models together: the next batch starts while the last one's
        # estimators run, and overlapping forwards share the intra-op threads (ForwardThreads).
        model_executor = ThreadPoolExecutor(max_workers=settings.model_threads, thread_name_prefix="hdconv-model")
        forward_threads = ForwardThreads(settings.threads or torch.get_num_threads())
        estimator_executor = ThreadPoolExecutor(settings.estimator_threads, thread_name_prefix="hdconv-estimate")
        loop = asyncio.get_running_loop()
        registry = ModelRegistry(settings.checkpoint_dir, settings.device)
        try:
            await loop.run_in_executor(model_executor, registry.load)
        except StartupError as exc:
            logger.error("startup failed: %s", exc)
            model_executor.shutdown(wait=False)
            estimator_executor.shutdown(wait=False)
            raise
        batchers = {
            name: DynamicBatcher(
                # The routes check every item once, when its request arrives (routers.common.admit): the forward
                # runs it unchecked.
                name, forward_threads.wrap(functools.partial(model.predictor.predict, validated=True)),
                model_executor, max_batch=settings.max_batch, delay_s=settings.batch_delay_ms / 1e3,
                max_queue=settings.max_queue, metrics=metrics, size=_rows, max_batch_points=settings.max_batch_points,
                concurrency=settings.model_threads,
            )
            for name, model in registry.models.items()
        }
        for batcher in batchers.values():
            batcher.start()
        app.state.batchers = batchers
        app.state.estimator_executor = estimator_executor
        app.state.registry = registry
        warm = loop.create_task(_warm_up(app, registry, model_executor, settings.warmup_delay_ms / 1e3))
        logger.info("serving %d model(s) from %s", len(registry.models), settings.checkpoint_dir)
        try:
            yield
        finally:
            warm.cancel()
            for batcher in batchers.values():
                await batcher.stop()
            # cancel_futures: jobs of requests that are gone must not run; a running one finishes (bounded).
            model_executor.shutdown(wait=True, cancel_futures=True)
            estimator_executor.shutdown(wait=True, cancel_futures=True)
            logger.info("stopped")

    app = FastAPI(
        title="hdconv",
        version=_package_version(),
        summary="High-dimensional convolutional networks for geometric pattern recognition",
        description=_DESCRIPTION,
        lifespan=lifespan,
        default_response_class=JsonResponse,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.startup_failure = None
    app.state.request_exit = None
    app.state.admission = Admission(settings.max_queue + settings.max_batch)
    app.state.in_flight = InFlight()
    app.state.draining = False
    install_error_handlers(app)
    # add_middleware wraps what is there: the last added runs first. Order, outermost first:
    # request context (ids, metrics, access log) -> CORS (so refusals carry CORS headers too, and preflights
    # need no key) -> the guard (key, size, admission, body timeout, time budget, 500s).
    app.add_middleware(RequestGuard, state=app.state)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "Content-Type", REQUEST_ID_HEADER, TIMEOUT_HEADER],
            expose_headers=[REQUEST_ID_HEADER, "Retry-After"],
        )
    app.add_middleware(RequestContextMiddleware, metrics=metrics)

    for module in (health, models, metrics_router, registration, essential, subspace):
        app.include_router(module.router)
    if settings.api_key is None:
        _document_without_auth(app)
    return app


def _document_without_auth(app: FastAPI) -> None:
    # Without HDCONV_API_KEY nothing is checked, so the document must not claim security schemes.
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = generate()
            schema.get("components", {}).pop("securitySchemes", None)
            for operations in schema.get("paths", {}).values():
                for operation in operations.values():
                    operation.pop("security", None)
                    operation.get("responses", {}).pop("401", None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to customize the document


def _package_version() -> str:
    """The installed ``hdconv`` distribution's version (pyproject.toml), the API document's ``info.version``."""
    try:
        return version("hdconv")
    except PackageNotFoundError:  # a checkout on PYTHONPATH, never installed: no metadata to read
        return "0+unknown"


def _rows(item: NetworkInput) -> int:
    return int(item.grid_points.shape[0])


async def drain(app: FastAPI, grace_s: float, poll_s: float = 0.05) -> None:
    """Graceful shutdown's first part: refuse new work, let in-flight requests finish, end the rest.

    ``/readyz`` turns 503 and new inference requests get 503 at once; requests already admitted may finish for
    up to ``grace_s`` seconds. Those still running then are ended with 503 (their queued estimator and model
    jobs cancelled) and queued batcher items fail. Returns when no admitted request is left (or 5 s after
    ending them, whichever is first); the caller then stops the server.
    """
    state = app.state
    state.draining = True
    loop = asyncio.get_running_loop()
    admission: Admission = state.admission
    logger.info("shutting down: /readyz is 503; waiting up to %g s for %d request(s)", grace_s, admission.active)
    deadline = loop.time() + grace_s
    while admission.active > 0 and loop.time() < deadline:
        await asyncio.sleep(poll_s)
    if admission.active > 0:
        ended = state.in_flight.cancel_all()
        for batcher in getattr(state, "batchers", {}).values():
            batcher.fail_queued("server is shutting down")
        logger.warning("grace period over: ended %d request(s) with 503", ended)
        until = loop.time() + 5.0
        while admission.active > 0 and loop.time() < until:
            await asyncio.sleep(poll_s)


async def _warm_up(app: FastAPI, registry: ModelRegistry, executor: ThreadPoolExecutor, delay_s: float) -> None:
    registry.warming = True
    try:
        await asyncio.get_running_loop().run_in_executor(executor, registry.warm_up)
        if delay_s > 0:
            await asyncio.sleep(delay_s)
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # noqa: BLE001 - any warm-up failure makes the instance unusable
        app.state.startup_failure = f"warm-up failed: {exc}"
        logger.error("%s; the server will exit", app.state.startup_failure)
        if app.state.request_exit is not None:
            app.state.request_exit()
        return
    finally:
        registry.warming = False
    registry.ready = True
    logger.info("ready: %s", ", ".join(sorted(registry.models)) or "no models")

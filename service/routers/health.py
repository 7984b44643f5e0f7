"""``/healthz`` (liveness) and ``/readyz`` (readiness); never behind the API key, so probes need no secret."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from hdcore.tasks import TASKS
from service.schemas.service import HealthResponse, ReadyResponse

__all__ = ["router"]

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthResponse)
async def healthz() -> dict[str, str]:
    """200 ``{"status": "ok"}`` while the process serves requests (it runs on the event loop only)."""
    return {"status": "ok"}


@router.get("/readyz", response_model=ReadyResponse, responses={503: {"model": ReadyResponse}})
async def readyz(request: Request) -> JSONResponse:
    """200 once every checkpoint of the folder is loaded, verified and warmed up and every batcher's worker
    runs; 503 (+ Retry-After) before, while a dead batcher worker restarts (``"degraded"``), from the first
    moment of a shutdown (``"shutting_down"``), or for good when warm-up failed."""
    state = request.app.state
    registry = getattr(state, "registry", None)
    failure = getattr(state, "startup_failure", None)
    if registry is None:
        body = {"status": "loading", "models": [], "missing_tasks": list(TASKS), "detail": failure}
    else:
        status = "ready" if registry.ready else ("failed" if failure else "warming")
        body = {"status": status, "models": sorted(registry.models), "missing_tasks": registry.missing_tasks(),
                "detail": failure}
        dead = sorted(name for name, batcher in getattr(state, "batchers", {}).items() if not batcher.alive)
        if status == "ready" and dead:
            body.update(status="degraded", detail=f"batcher worker restarting: {', '.join(dead)}")
    if failure:
        body["status"] = "failed"
    if getattr(state, "draining", False):
        body.update(status="shutting_down", detail="the server is shutting down")
    if body["status"] == "ready":
        return JSONResponse(body)
    return JSONResponse(body, status_code=503, headers={"Retry-After": "1"})

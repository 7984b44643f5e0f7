"""``GET /v1/models``: what this instance serves, from each checkpoint's metadata, and which tasks lack one."""

from __future__ import annotations

from fastapi import APIRouter

from hdcore.tasks import TASKS
from service.deps import ApiKeyDep, RegistryDep
from service.errors import ERROR_RESPONSES
from service.schemas.service import ModelsResponse

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["models"], dependencies=[ApiKeyDep], responses=ERROR_RESPONSES)


@router.get("/models", response_model=ModelsResponse)
async def list_models(registry: RegistryDep) -> dict:
    """Every loaded model (name, task, dimension, kernel, channels, parameter count, sha256, training data,
    metrics) and, per task, whether its routes can answer."""
    models = sorted(registry.models.values(), key=lambda m: m.name)
    tasks = []
    for task in TASKS:
        names = [m.name for m in models if m.task == task]
        reason = None if names else f"no trained checkpoint for task {task!r} in {registry.checkpoint_dir}"
        tasks.append({"task": task, "available": bool(names), "models": names, "reason": reason})
    return {
        "ready": registry.ready,
        "checkpoint_dir": str(registry.checkpoint_dir),
        "models": [m.describe() for m in models],
        "tasks": tasks,
    }

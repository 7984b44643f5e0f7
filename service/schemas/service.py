"""Bodies of the service's own routes: health, readiness and the model list."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field

from hdcore.tasks import TASKS
from service.schemas.common import ResponseModel

__all__ = ["HealthResponse", "ModelInfo", "ModelsResponse", "ReadyResponse", "TaskInfo"]

# hdcore.tasks' task names (a Literal of a tuple, which type checkers cannot read: they see str).
if TYPE_CHECKING:
    TaskName = str
else:
    TaskName = Literal[TASKS]


class HealthResponse(ResponseModel):
    """Liveness: the process serves HTTP."""

    status: Literal["ok"]


class ReadyResponse(ResponseModel):
    """Readiness: every checkpoint loaded and warmed up (200), or not yet (503)."""

    status: Literal["ready", "loading", "warming", "degraded", "shutting_down", "failed"]
    models: list[str] = Field(description="names of the loaded checkpoints")
    missing_tasks: list[str] = Field(description="tasks without a checkpoint: their routes answer 503")
    detail: str | None = None


class ModelInfo(ResponseModel):
    """One served checkpoint, as its metadata describes it."""

    name: str
    task: TaskName
    dimension: int
    kernel: Any = None
    channels: Any = None
    num_parameters: int | None = None
    sha256: str | None = None
    architecture: dict[str, Any] | None = None
    training: Any = None
    metrics: Any = None
    reproduce: Any = None
    domain: Any = Field(default=None, description="line / plane: the input domain, densities and subspace "
                                                  "placements the checkpoint was trained for")
    estimator_thresholds: dict[str, float] | None = Field(
        default=None, description="essential: the inlier probability threshold measured best per estimator, used "
                                  "when a request sends none")
    estimator_search_inliers: dict[str, int] | None = Field(
        default=None, description="essential: per PoseLib estimator, the inliers E each of two subset searches is "
                                  "sized for where the probabilities expect at least 2E (else one full search)")
    estimator_refine_probability: dict[str, float] | None = Field(
        default=None, description="essential: per PoseLib estimator, the probability at or above which the "
                                  "consensus matches enter a final refinement of the pose (else none)")
    descriptor: str | None = Field(
        default=None, description="essential: the keypoint descriptors of the training matches ('sift' or "
                                  "'rootsift'), which /v1/essential/images computes for this model unless a request "
                                  "names one; null: SIFT")


class TaskInfo(ResponseModel):
    """Whether a task's routes can answer."""

    task: TaskName
    available: bool
    models: list[str]
    reason: str | None = Field(description="why the task is unavailable (its routes answer 503); null when available")


class ModelsResponse(ResponseModel):
    """Every loaded model, and every task with or without one."""

    ready: bool
    checkpoint_dir: str
    models: list[ModelInfo]
    tasks: list[TaskInfo]

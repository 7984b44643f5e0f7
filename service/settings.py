"""Service configuration: every ``HDCONV_*`` variable of DESIGN.md, validated when the server boots.

Each default is named once, here, with its unit. Reading the environment happens only when ``Settings()`` is
constructed (by ``serve`` or ``create_app(None)``), never at import, so tests build their own ``Settings``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import torch
from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["BUNDLED_CHECKPOINT_DIR", "Settings"]

# The checkpoints shipped with the repository (``checkpoints/`` at the repository root).
BUNDLED_CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "checkpoints"


class Settings(BaseSettings):
    """Configuration of one service instance.

    Every field reads ``HDCONV_<FIELD>`` from the environment (case-insensitive); lists (``cors_origins``) are
    JSON or comma-separated. Invalid values raise ``pydantic.ValidationError`` at construction, i.e. at boot.

    Defaults admit every input DESIGN.md's users send: 64 MB bodies, raw clouds of 1,000,000 points each,
    200,000 correspondences, subspace inputs of 100,000 points x 32 D.
    """

    model_config = SettingsConfigDict(env_prefix="HDCONV_", extra="ignore", validate_default=True)

    host: str = "127.0.0.1"  # loopback unless told otherwise: exposing the service is a deliberate choice
    port: int = Field(default=8000, ge=0, le=65535)  # 0 asks the OS for a free port
    checkpoint_dir: Path = BUNDLED_CHECKPOINT_DIR
    device: Literal["cpu", "cuda"] = "cpu"

    max_points: int = Field(default=1_000_000, ge=1)  # rows per array (cloud, correspondence set, subspace input)
    max_dimension: int = Field(default=64, ge=1)  # columns of a subspace input (DESIGN.md: up to 32)
    max_body_mb: float = Field(default=64.0, gt=0)  # request body, megabytes (10^6 bytes), Triton's limit
    max_image_pixels: int = Field(default=50_000_000, ge=1)  # width * height of one uploaded image
    max_batch_items: int = Field(default=256, ge=1)  # items of one ``.../batch`` request

    max_batch: int = Field(default=16, ge=1)  # items in one batched sparse forward
    batch_delay_ms: float = Field(default=5.0, ge=0)  # how long the first queued item waits for company, ms
    max_queue: int = Field(default=64, ge=1)  # items waiting per model; beyond it: 503 + Retry-After
    max_batch_points: int = Field(default=1_000_000, ge=1)  # rows of all items of one batched forward together
    # Rows of a raw cloud after voxel downsampling (413 beyond), counted before FPFH. It bounds the matcher's worst
    # case: points without neighbours get identical all-zero FPFH rows, and the k-d tree search over identical rows
    # is quadratic (measured on the shared, loaded 2-core dev machine: 3.3 s at 10,000 such points, 22 s at 20,000).
    max_cloud_points: int = Field(default=50_000, ge=1)
    max_sift_pixels: int = Field(default=4_000_000, ge=1)  # images beyond are downscaled before SIFT
    # Time budget of one request from its arrival, seconds: body, queue, features, network, estimator,
    # refinement. At expiry the answer is 504 and the request's queued work is cancelled.
    request_timeout_s: float = Field(default=60.0, gt=0)
    body_timeout_s: float = Field(default=30.0, gt=0)  # a body not received in full after this: 408, seconds

    # uvicorn: most connections + requests at once (beyond: its 503), and how long an idle keep-alive
    # connection stays open, seconds.
    limit_concurrency: int = Field(default=512, ge=1)
    keepalive_timeout_s: float = Field(default=5.0, gt=0)

    api_key: SecretStr | None = None  # unset: no auth; set: bearer token or X-API-Key on every non-health route
    threads: int | None = Field(default=None, ge=1)  # torch intra-op threads; None keeps torch's default
    estimator_threads: int = Field(default=2, ge=1)  # worker threads for estimators (RANSAC, ICP, SIFT)
    # Forwards at once (model threads); overlapping ones share the intra-op threads. 2: the next batch's forward
    # runs beside the last one's estimators (colmap verify on 2 cores: docs/results/sfm.md, 2026-12-25).
    model_threads: int = Field(default=2, ge=1)
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)  # empty: no CORS headers at all

    warmup_delay_ms: float = Field(default=0.0, ge=0)  # extra wait after warm-up before /readyz turns 200, ms
    # Graceful shutdown: on SIGTERM /readyz turns 503 at once, new inference requests get 503, and in-flight ones
    # may finish for this long, seconds; then queued work is cancelled (503) and the server exits.
    shutdown_grace_s: float = Field(default=30.0, gt=0)
    log_level: Literal["debug", "info", "warning", "error"] = "info"

    @field_validator("api_key")
    @classmethod
    def _api_key_not_blank(cls, value: SecretStr | None) -> SecretStr | None:
        # A set-but-empty key would silently mean "no auth" to an operator who believed they enabled it.
        if value is not None and not value.get_secret_value().strip():
            raise ValueError("HDCONV_API_KEY is set but empty; unset it to disable authentication")
        return value

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        # Accept a JSON list or the common "a,b" form.
        if isinstance(value, str):
            if value.strip().startswith("["):
                return json.loads(value)
            return [item.strip() for item in value.split(",") if item.strip()]
        return value

    @field_validator("checkpoint_dir")
    @classmethod
    def _checkpoint_dir_exists(cls, value: Path) -> Path:
        if not value.is_dir():
            raise ValueError(f"HDCONV_CHECKPOINT_DIR {str(value)!r} is not a directory")
        return value

    @model_validator(mode="after")
    def _device_available(self) -> Settings:
        if self.device == "cuda":
            if not torch.cuda.is_available():
                raise ValueError("HDCONV_DEVICE is 'cuda' but torch reports no CUDA device")
        return self

    @property
    def max_body_bytes(self) -> int:
        """The body limit in bytes (``max_body_mb`` megabytes of 10^6 bytes)."""
        return int(self.max_body_mb * 1_000_000)

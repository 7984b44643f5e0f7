"""Fixtures of the service tests: small untrained checkpoints and real uvicorn processes on 127.0.0.1.

Every server is ``python -m service.main`` in a subprocess on a free port, configured only through
``HDCONV_*`` variables, exactly as it runs in production; tests talk to it with httpx. The checkpoints are
tiny untrained U-Nets (fine for validation, batching, auth, overload and readiness; ground-truth tests use
estimators that recover the answer regardless of the network, or the bundled ``checkpoints/``).
"""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import torch

from hdcore.checkpoints import save_checkpoint
from hdcore.models import build_model

REPO = Path(__file__).resolve().parents[2]
API_KEY = "test-key-5f0c2a9e7d"
STARTUP_TIMEOUT_S = 120.0  # generous: the CI machine has two cores shared with other jobs

# name -> (task, dimension, input channels); no "plane" on purpose: its routes must answer 503. The 4-D line
# model takes ones and the radial feature (2 channels), as the committed 24-32-D subspace nets do.
TEST_MODELS = {
    "registration-test": ("registration", 6, 1),
    "essential-test": ("essential", 4, 4),
    "line-d3-test": ("line", 3, 1),
    "line-d4-test": ("line", 4, 2),
}


def write_checkpoints(directory: Path, models: dict[str, tuple[str, int, int]] = TEST_MODELS) -> Path:
    """Save small untrained U-Nets (cross kernel, channels [4, 8]) as checkpoints in ``directory``."""


    torch.manual_seed(0)
    for name, (task, dimension, channels) in models.items():
        architecture = {"type": "unet", "dimension": dimension, "in_channels": channels, "channels": [4, 8],
                        "region": "cross"}
        meta = {"task": task, "dimension": dimension, "training": {"steps": 0, "note": "untrained, tests only"},
                "metrics": {}}
        save_checkpoint(build_model(architecture), meta, directory, name)
    return directory


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@dataclass
class Server:
    """A running ``python -m service.main``."""

    process: subprocess.Popen
    base_url: str
    log_path: Path
    env: dict[str, str] = field(repr=False)

    def client(self, **kwargs) -> httpx.Client:
        """An httpx client on this server (30 s timeout unless given)."""
        return httpx.Client(base_url=self.base_url, timeout=kwargs.pop("timeout", 30.0), **kwargs)

    def log(self) -> str:
        """Everything the server wrote so far."""
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGTERM (graceful shutdown), wait, and return the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise


def launch(log_dir: Path, checkpoint_dir: Path, **settings) -> Server:
    """Start a server (does not wait). ``settings`` become ``HDCONV_<NAME>`` variables."""
    port = free_port()
    env = {key: value for key, value in os.environ.items() if not key.startswith("HDCONV_")}
    env.update({
        "PYTHONPATH": os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        "HDCONV_HOST": "127.0.0.1",
        "HDCONV_PORT": str(port),
        "HDCONV_CHECKPOINT_DIR": str(checkpoint_dir),
        "HDCONV_THREADS": "1",
        "HDCONV_ESTIMATOR_THREADS": "1",
        "OMP_NUM_THREADS": "1",
    })
    env.update({f"HDCONV_{name.upper()}": str(value) for name, value in settings.items()})
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f"server-{port}.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "service.main"], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT
        )
    return Server(process, f"http://127.0.0.1:{port}", log_path, env)


def wait_for(server: Server, path: str = "/readyz", timeout_s: float = STARTUP_TIMEOUT_S) -> None:
    """Poll ``path`` until it answers 200; fail with the server log if the process dies or time runs out."""
    deadline = time.monotonic() + timeout_s
    with server.client(timeout=5.0) as client:
        while time.monotonic() < deadline:
            if server.process.poll() is not None:
                pytest.fail(f"server exited with {server.process.returncode}:\n{server.log()[-4000:]}")
            try:
                if client.get(path).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
    server.stop()
    pytest.fail(f"server did not answer 200 on {path} within {timeout_s} s:\n{server.log()[-4000:]}")


def start(log_dir: Path, checkpoint_dir: Path, **settings) -> Server:
    """Start a server and wait until it is ready."""
    server = launch(log_dir, checkpoint_dir, **settings)
    wait_for(server)
    return server


@pytest.fixture(scope="session")
def checkpoint_dir(tmp_path_factory) -> Path:
    """Untrained test checkpoints: registration (6D), essential (4D), line D=3 and D=4; no plane."""
    return write_checkpoints(tmp_path_factory.mktemp("checkpoints"))


@pytest.fixture(scope="session")
def server(tmp_path_factory, checkpoint_dir) -> Iterator[Server]:
    """The default server: no auth, default limits, a 30 ms batching window of up to 8 items."""
    running = start(tmp_path_factory.mktemp("logs"), checkpoint_dir, batch_delay_ms=30, max_batch=8)
    yield running
    running.stop()


@pytest.fixture(scope="session")
def strict_server(tmp_path_factory, checkpoint_dir) -> Iterator[Server]:
    """API key, CORS for one origin, small limits, and a batcher that holds items for 1 s in a queue of 2
    (so a third concurrent request is deterministically turned away with 503). Images over 20,000 pixels are
    downscaled before SIFT; raw clouds may keep 2,000 points after downsampling."""
    running = start(
        tmp_path_factory.mktemp("logs"), checkpoint_dir,
        api_key=API_KEY, cors_origins="https://app.example", max_body_mb=1, max_points=5000,
        max_image_pixels=250_000, max_batch_items=4, max_queue=2, max_batch=16, batch_delay_ms=1000,
        max_sift_pixels=20_000, max_cloud_points=2000,
    )
    yield running
    running.stop()


BATCH = 6  # the batching server's forward size


@pytest.fixture(scope="session")
def batching_server(tmp_path_factory, checkpoint_dir) -> Iterator[Server]:
    """A batcher that waits (10 minutes) until BATCH items are queued: a forward runs exactly when a batch is
    full, so which requests share a forward is decided by the test, never by a timing window. A request that
    cannot fill a batch ends at its budget (the test's ``X-Request-Timeout``)."""
    running = start(tmp_path_factory.mktemp("logs"), checkpoint_dir, max_batch=BATCH, batch_delay_ms=600_000)
    yield running
    running.stop()


@pytest.fixture(scope="session")
def quiet_server(tmp_path_factory, checkpoint_dir) -> Iterator[Server]:
    """A server only test_metrics, test_models and the slow-body test use, so request counts are exact (and only
    their small bodies face its 3 s HDCONV_BODY_TIMEOUT_S); its ``line-d3-test`` metadata records non-finite
    metrics (``NaN``, ``Infinity``: Python's json module writes and reads them)."""

    directory = tmp_path_factory.mktemp("checkpoints")
    shutil.copytree(checkpoint_dir, directory, dirs_exist_ok=True)
    meta_path = directory / "line-d3-test.json"
    meta = json.loads(meta_path.read_text())
    meta["metrics"] = {"mse": float("nan"), "f1": float("inf"), "ap": 0.5}
    meta_path.write_text(json.dumps(meta))
    running = start(tmp_path_factory.mktemp("logs"), directory, body_timeout_s=3)
    yield running
    running.stop()


class RawConnection:
    """One HTTP/1.1 connection (``http.client``), to see whether the server kept it open after a response."""

    def __init__(self, server: Server, timeout_s: float = 30.0) -> None:
        host, port = server.base_url.removeprefix("http://").split(":")
        self.http = http.client.HTTPConnection(host, int(port), timeout=timeout_s)
        self.http.connect()
        self.socket = self.http.sock

    def request(self, method: str, path: str, body: bytes | None = None, headers: dict | None = None):
        """Send one request and read the whole response; returns ``(status, headers, body bytes)``."""
        self.http.request(method, path, body=body, headers=headers or {})
        response = self.http.getresponse()
        return response.status, {k.lower(): v for k, v in response.getheaders()}, response.read()

    def still_open(self) -> bool:
        """True when the connection survived the last response (http.client drops a socket the server closed
        or said ``Connection: close`` about)."""
        return self.http.sock is not None and self.http.sock is self.socket

    def close(self) -> None:
        self.http.close()


@pytest.fixture(scope="session")
def bundled_server(tmp_path_factory) -> Iterator[Server]:
    """A default server on the bundled, trained ``checkpoints/`` (for the ground-truth tests of real models)."""
    running = start(tmp_path_factory.mktemp("logs"), REPO / "checkpoints")
    yield running
    running.stop()


def require_task(client: httpx.Client, task: str) -> list[dict]:
    """The bundled models of ``task``; fails (never skips) when ``checkpoints/`` has none."""
    models = [m for m in client.get("/v1/models").json()["models"] if m["task"] == task]
    if not models:
        pytest.fail(f"checkpoints/ has no trained {task!r} checkpoint; this ground-truth test of the served "
                    f"model needs one (train it with `hdconv train {task}`)")
    return models


@pytest.fixture
def client(server) -> Iterator[httpx.Client]:
    """httpx client on the default server."""
    with server.client() as http:
        yield http


@pytest.fixture
def strict_client(strict_server) -> Iterator[httpx.Client]:
    """httpx client on the strict server, sending the API key."""
    with strict_server.client(headers={"X-API-Key": API_KEY}) as http:
        yield http


def forwards(client: httpx.Client, model: str = "registration-test") -> tuple[float, float]:
    """(forwards, items) of ``model`` so far, from /metrics."""
    lines = client.get("/metrics").text.splitlines()

    def value(name: str) -> float:
        return next((float(line.split()[-1]) for line in lines if line.startswith(name) and model in line), 0.0)

    return value("hdconv_batch_size_count"), value("hdconv_batch_size_sum")


def concurrently(server: Server, bodies: list[dict], timeout_s: float = 60,
                 path: str = "/v1/registration/correspondences") -> list[httpx.Response]:
    """POST every body at once (one connection each), each with a ``timeout_s`` budget; responses in order."""

    async def send():
        async with httpx.AsyncClient(base_url=server.base_url, timeout=timeout_s) as http:
            return await asyncio.gather(*(http.post(path, json=b, headers={"X-Request-Timeout": str(timeout_s)})
                                          for b in bodies))

    return asyncio.run(send())

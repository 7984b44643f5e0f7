"""Load and fault soak of the inference service (issue 18). Not part of CI.

Runs one real ``python -m service.main`` (the bundled ``checkpoints/``, an API key, default limits) on
127.0.0.1 and drives it for ``--minutes`` (default 10) with:

* ``--clients`` (default 16) keep-alive clients sending mixed traffic over every route (probes, models, metrics,
  registration correspondences / batch / raw clouds, essential correspondences / batch / images, subspace line and
  plane detection), of which ``--hostile`` (default 5 %) are hostile requests (NaN, invalid JSON, non-UTF-8,
  wrong key, wrong content type, tiny voxels, out-of-range grids, truncated images, mismatched lengths, ...);
* one client sending its bodies slowly (a byte a second), which the server must cut off (408);
* once a minute a request whose budget (``X-Request-Timeout``) is too short for it (504).

It reports requests, status counts, p50 / p99 latency per route, broken connections (transport errors), every
5xx other than 503 / 504 (with its request id), and the server's RSS over time (a PNG), in JSON and markdown.

Usage::

    python benchmarks/soak.py [--minutes 10] [--clients 16] [--hostile 0.05] [--out docs/results]
                              [--plot docs/soak_rss.png]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import platform
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import httpx
import numpy as np
from matplotlib.figure import Figure

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.service import scenes  # noqa: E402 - the service tests' scenes with known answers

API_KEY = "soak-key-7c1e"
REG = "/v1/registration/correspondences"
CLOUDS = "/v1/registration/pointclouds"
ESS = "/v1/essential/correspondences"
IMAGES = "/v1/essential/images"
SUB = "/v1/subspace/detect"


# -------------------------------------------------------------------------------------------- bodies


def registration_body(seed: int, n: int) -> dict:
    """N 3D-3D correspondences of a random rigid motion, 30 % outliers, 2 m extent."""
    scene = scenes.registration_scene(seed, n=n, outlier_ratio=0.3, noise=0.01)
    return {"source": scene.source.tolist(), "target": scene.target.tolist(), "voxel_size": 0.05}


def cloud_body(seed: int, n: int = 4000) -> dict:
    """Two raw object-scale clouds, the second moved by a random rigid motion and reordered."""
    source = scenes.shape_cloud(seed, n)
    motion = scenes.registration_scene(seed, n=3)
    rng = np.random.default_rng(seed)
    target = source @ motion.T[:3, :3].T + motion.T[:3, 3] + rng.normal(0, 0.003, source.shape)
    return {"source": source.tolist(), "target": rng.permutation(target).tolist(), "voxel_size": 0.05,
            "estimator": "ransac"}


def essential_body(seed: int, n: int) -> dict:
    """N pixel matches of random 3D points seen by two cameras, 20 % outliers."""
    scene = scenes.essential_scene(seed, n=n, outlier_ratio=0.2, noise_px=0.5)
    return {"points1": scene.points1.tolist(), "points2": scene.points2.tolist(), "K1": scene.K.tolist()}


def subspace_body(rng: np.random.Generator, kind: str, dimension: int, n: int = 2000) -> dict:
    """N points in [-1, 1]^D, a fifth of them near a random line or plane."""
    points = rng.uniform(-1, 1, (n, dimension))
    k = 1 if kind == "line" else 2
    basis = np.linalg.qr(rng.standard_normal((dimension, k)))[0].T
    inliers = n // 5
    points[:inliers] = rng.uniform(-0.5, 0.5, dimension) * 0.5 + rng.uniform(-1, 1, (inliers, k)) @ basis
    points[:inliers] += rng.normal(0, 0.01, (inliers, dimension))
    return {"points": np.clip(points, -1, 1).tolist(), "kind": kind}


def image_files(seed: int) -> dict:
    image = scenes.textured_image(seed)
    shifted = np.zeros_like(image)
    shifted[6:, 10:] = image[:-6, :-10]
    png1, png2 = (cv2.imencode(".png", im)[1].tobytes() for im in (image, shifted))
    params = {"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], "max_features": 500}
    return {"image1": ("a.png", png1, "image/png"), "image2": ("b.png", png2, "image/png"),
            "params": (None, json.dumps(params))}


class Workload:
    """A fixed pool of bodies per route (generated once, so the client spends its time sending)."""

    def __init__(self, seed: int, subspace_dims: dict[str, list[int]]) -> None:
        rng = np.random.default_rng(seed)
        self.reg = [registration_body(seed + i, int(n)) for i, n in enumerate(rng.integers(300, 2000, 8))]
        self.clouds = [cloud_body(seed + i) for i in range(3)]
        self.ess = [essential_body(seed + i, int(n)) for i, n in enumerate(rng.integers(200, 1500, 8))]
        self.images = [image_files(seed + i) for i in range(2)]
        self.sub = [subspace_body(rng, kind, d) for kind, dims in subspace_dims.items() for d in dims[:2]]
        self.budget_cloud = cloud_body(seed, 60_000) | {"voxel_size": 0.01}  # far more than a 0.2 s budget
        # 10,000 points, none with a neighbour within the FPFH radius: identical all-zero descriptors, the
        # matcher's quadratic worst case (under HDCONV_MAX_CLOUD_POINTS, so it runs).
        sparse = rng.uniform(0, 10, (10_000, 3))
        self.isolated = {"source": sparse.tolist(), "target": sparse[::-1].tolist(), "voxel_size": 0.001}


# (name, weight): the mix of normal traffic.
MIX = [("GET /healthz", 2), ("GET /readyz", 2), ("GET /v1/models", 1), ("GET /metrics", 1), (REG, 14),
       (REG + "/batch", 4), (CLOUDS, 3), (ESS, 14), (ESS + "/batch", 4), (IMAGES, 3), (SUB, 10)]

HOSTILE = ["nan", "invalid-json", "not-utf8", "wrong-key", "text-plain", "tiny-voxel", "grid-range",
           "truncated-png", "mismatched", "ragged", "bad-base64", "unknown-field", "empty", "huge-threshold",
           "isolated-points"]


def _json_request(path: str, body: dict | bytes, headers: dict | None = None) -> dict:
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    return {"method": "POST", "url": path, "content": content,
            "headers": {"content-type": "application/json", **(headers or {})}}


def normal_request(work: Workload, rng: random.Random) -> tuple[str, dict]:
    name = rng.choices([m[0] for m in MIX], weights=[m[1] for m in MIX])[0]
    if name.startswith("GET "):
        return name, {"method": "GET", "url": name[4:]}
    if name == REG:
        return name, _json_request(REG, rng.choice(work.reg))
    if name == REG + "/batch":
        return name, _json_request(name, {"items": rng.sample(work.reg, 3)})
    if name == CLOUDS:
        return name, _json_request(CLOUDS, rng.choice(work.clouds))
    if name == ESS:
        return name, _json_request(ESS, rng.choice(work.ess))
    if name == ESS + "/batch":
        return name, _json_request(name, {"items": rng.sample(work.ess, 3)})
    if name == IMAGES:
        return name, {"method": "POST", "url": IMAGES, "files": rng.choice(work.images)}
    return name, _json_request(SUB, rng.choice(work.sub))


def hostile_request(work: Workload, rng: random.Random) -> tuple[str, dict]:
    kind = rng.choice(HOSTILE)
    reg = rng.choice(work.reg)
    label = f"hostile:{kind}"
    if kind == "nan":  # a NaN token (Python's json writes it): parses, then 400 "contains NaN or inf"
        source = [list(row) for row in reg["source"]]
        source[0][0] = float("nan")
        return label, _json_request(REG, json.dumps(reg | {"source": source}).encode())
    if kind == "invalid-json":
        return label, _json_request(ESS, b'{"points1": [[1, 2], ')
    if kind == "not-utf8":
        return label, _json_request(SUB, b'{"points": "\xff\xfe\xfd", "kind": "line"}')
    if kind == "wrong-key":
        return label, _json_request(REG, reg, {"X-API-Key": "wrong"})
    if kind == "text-plain":
        return label, _json_request(REG, reg, {"content-type": "text/plain"})
    if kind == "isolated-points":
        return label, _json_request(CLOUDS, work.isolated)
    if kind == "tiny-voxel":
        return label, _json_request(CLOUDS, rng.choice(work.clouds) | {"voxel_size": 1e-12})
    if kind == "grid-range":
        return label, _json_request(REG, reg | {"voxel_size": 1e-16})
    if kind == "truncated-png":
        files = dict(rng.choice(work.images))
        name, data, media = files["image2"]
        files["image2"] = (name, data[: len(data) // 3], media)
        return label, {"method": "POST", "url": IMAGES, "files": files}
    if kind == "mismatched":
        return label, _json_request(ESS, rng.choice(work.ess) | {"points2": [[1.0, 2.0]] * 5})
    if kind == "ragged":
        return label, _json_request(SUB, {"points": [[0.0, 1.0], [2.0]], "kind": "line"})
    if kind == "bad-base64":
        return label, _json_request(REG, reg | {"source": {"dtype": "float64", "shape": [3, 3], "data": "@@@"}})
    if kind == "unknown-field":
        return label, _json_request(REG, reg | {"voxelsize": 0.05})
    if kind == "empty":
        return label, _json_request(REG, b"")
    return label, _json_request(REG, reg | {"threshold": 7.0})


# ---------------------------------------------------------------------------------------------- clients


class Recorder:
    def __init__(self, start: float) -> None:
        self.start = start
        self.rows: list[tuple[float, str, int, float]] = []  # (t since start s, route, status, latency s)
        self.transport_errors: Counter = Counter()
        self.server_errors: list[dict] = []

    def record(self, route: str, status: int, latency: float, response: httpx.Response | None = None) -> None:
        self.rows.append((time.monotonic() - self.start, route, status, latency))
        if status >= 500 and status not in (503, 504) and response is not None:
            self.server_errors.append({"route": route, "status": status,
                                       "request_id": response.headers.get("x-request-id"),
                                       "body": response.text[:300]})


async def client_loop(base_url: str, work: Workload, recorder: Recorder, end: float, hostile: float,
                      seed: int) -> None:
    rng = random.Random(seed)
    headers = {"X-API-Key": API_KEY}
    async with httpx.AsyncClient(base_url=base_url, headers=headers, timeout=120,
                                 limits=httpx.Limits(max_connections=1)) as http:
        while time.monotonic() < end:
            route, request = hostile_request(work, rng) if rng.random() < hostile else normal_request(work, rng)
            started = time.monotonic()
            try:
                response = await http.request(**request)
            except httpx.TransportError as exc:
                recorder.transport_errors[f"{route}: {type(exc).__name__}"] += 1
                continue
            recorder.record(route, response.status_code, time.monotonic() - started, response)


async def slow_client(host: str, port: int, work: Workload, recorder: Recorder, end: float) -> None:
    """Send a registration body at one byte a second: the server must end it with 408 (HDCONV_BODY_TIMEOUT_S)."""
    body = json.dumps(work.reg[0]).encode()
    while time.monotonic() < end - 45:  # an attempt lasts HDCONV_BODY_TIMEOUT_S (30 s): none cut by the end
        started = time.monotonic()
        try:
            reader, writer = await asyncio.open_connection(host, port)
            head = (f"POST {REG} HTTP/1.1\r\nHost: {host}\r\nX-API-Key: {API_KEY}\r\n"
                    f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n")
            writer.write(head.encode())
            await writer.drain()
            status_line = None
            dripping = asyncio.create_task(_drip(writer, body))
            try:
                status_line = await asyncio.wait_for(reader.readline(), timeout=120)
            finally:
                dripping.cancel()
                writer.close()
            status = int(status_line.split()[1]) if status_line else 0
            recorder.record("slow-body", status, time.monotonic() - started)
        except (TimeoutError, OSError, IndexError, ValueError) as exc:
            recorder.transport_errors[f"slow-body: {type(exc).__name__}"] += 1
            await asyncio.sleep(1.0)


async def _drip(writer: asyncio.StreamWriter, body: bytes) -> None:
    for start in range(len(body)):
        writer.write(body[start:start + 1])
        await writer.drain()
        await asyncio.sleep(1.0)


async def budget_client(base_url: str, work: Workload, recorder: Recorder, end: float) -> None:
    """Once a minute, a raw-cloud request (60,000 points at 1 cm) under a 0.2 s budget: a 504."""
    async with httpx.AsyncClient(base_url=base_url, headers={"X-API-Key": API_KEY}, timeout=120) as http:
        next_at = time.monotonic() + 30
        while time.monotonic() < end - 10:
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
            next_at += 60
            if time.monotonic() >= end - 10:
                break
            started = time.monotonic()
            try:
                response = await http.post(CLOUDS, json=work.budget_cloud, headers={"X-Request-Timeout": "0.2"})
            except httpx.TransportError as exc:
                recorder.transport_errors[f"budget: {type(exc).__name__}"] += 1
                continue
            recorder.record("budget", response.status_code, time.monotonic() - started, response)


async def rss_sampler(pid: int, start: float, end: float, samples: list[tuple[float, float]]) -> None:
    while time.monotonic() < end:
        samples.append((time.monotonic() - start, _rss_mb(pid)))
        await asyncio.sleep(5.0)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


# -------------------------------------------------------------------------------------------- server


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def launch(checkpoints: Path, log_path: Path) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDCONV_")}
    env.update({"PYTHONPATH": str(REPO), "HDCONV_PORT": str(port), "HDCONV_CHECKPOINT_DIR": str(checkpoints),
                "HDCONV_API_KEY": API_KEY, "HDCONV_THREADS": "1", "OMP_NUM_THREADS": "1",
                "HDCONV_LOG_LEVEL": "warning"})
    log = open(log_path, "wb")  # noqa: SIM115 - the server writes to it for its whole life
    process = subprocess.Popen([sys.executable, "-m", "service.main"], cwd=REPO, env=env, stdout=log,
                               stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"server exited with {process.returncode}; see {log_path}")
        try:
            if httpx.get(f"{base}/readyz", timeout=5).status_code == 200:
                return process, base
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit(f"server not ready within 180 s; see {log_path}")


# ------------------------------------------------------------------------------------------- report


def summarize(recorder: Recorder, rss: list[tuple[float, float]], minutes: float, exit_status: int,
              args: argparse.Namespace) -> dict:
    by_route: dict[str, list[float]] = defaultdict(list)
    statuses: dict[str, Counter] = defaultdict(Counter)
    total = Counter()
    for _, route, status, latency in recorder.rows:
        by_route[route].append(latency)
        statuses[route][status] += 1
        total[status] += 1
    routes = {}
    for route in sorted(by_route):
        values = np.asarray(by_route[route]) * 1e3
        routes[route] = {"requests": len(values), "p50_ms": round(float(np.percentile(values, 50)), 1),
                         "p99_ms": round(float(np.percentile(values, 99)), 1),
                         "statuses": dict(sorted(statuses[route].items()))}
    times = np.asarray([t for t, _ in rss])
    values = np.asarray([v for _, v in rss])

    def rss_at(minute: float) -> float:
        near = np.abs(times - minute * 60) <= 15
        return float(values[near].mean()) if near.any() else float("nan")

    # Minute 2 (after warm-up and the first allocations) to the end; a trial shorter than 3 minutes uses a third.
    first = min(2.0, minutes / 3)
    at2, at_end = rss_at(first), float(values[times >= times.max() - 15].mean())
    hostile = sum(n for route, r in routes.items() if route.startswith("hostile:") for n in [r["requests"]])
    return {
        "minutes": minutes, "clients": args.clients, "hostile_share": args.hostile,
        "requests": len(recorder.rows), "hostile_requests": hostile,
        "status_counts": dict(sorted(total.items())),
        "server_errors_other_than_503_504": recorder.server_errors,
        "num_500": total.get(500, 0),
        "transport_errors": dict(recorder.transport_errors),
        "routes": routes,
        "rss_mb": {"from_minute": round(first, 2), "at_from_minute": round(at2, 1), "end": round(at_end, 1),
                   "growth_percent": round(100 * (at_end - at2) / at2, 2),
                   "max": round(float(values.max()), 1)},
        "rss_samples": [[round(t, 1), round(v, 1)] for t, v in rss],
        "server_exit_status": exit_status,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs (shared with other jobs), Python "
                   f"{platform.python_version()}",
    }


def plot(result: dict, path: Path) -> None:
    samples = np.asarray(result["rss_samples"])
    figure = Figure(figsize=(7, 3.2))
    axis = figure.add_subplot()
    axis.plot(samples[:, 0] / 60, samples[:, 1], lw=1.5)
    axis.axvline(result["rss_mb"]["from_minute"], color="grey", ls=":", lw=1)
    axis.set_xlabel("minutes")
    axis.set_ylabel("server RSS (MB)")
    axis.set_title(f"soak: {result['clients']} clients, {result['hostile_share']:.0%} hostile, "
                   f"{result['requests']} requests")
    axis.set_ylim(0, samples[:, 1].max() * 1.15)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def markdown(result: dict, command: str, plot_path: str) -> str:
    rss = result["rss_mb"]
    lines = [
        "# Service soak (issue 18)",
        "",
        f"Command: `{command}`",
        "",
        f"{result['minutes']:g} minutes against one `python -m service.main` (bundled checkpoints, API key, "
        f"default limits, `HDCONV_THREADS=1`) on {result['machine']}: {result['clients']} keep-alive clients "
        f"of mixed traffic over every route with {result['hostile_share']:.0%} hostile requests, one client "
        "sending its bodies at a byte a second (expects 408), and once a minute a raw-cloud request under a "
        "0.2 s `X-Request-Timeout` budget (expects 504). Latencies come from a loaded, shared 2-core machine.",
        "",
        f"- requests: **{result['requests']}** ({result['hostile_requests']} hostile)",
        f"- status counts: {result['status_counts']}",
        f"- 500s: **{result['num_500']}**; other 5xx than 503/504: "
        f"**{len(result['server_errors_other_than_503_504'])}**",
        f"- broken connections (transport errors): **{sum(result['transport_errors'].values())}** "
        f"{result['transport_errors'] or ''}",
        f"- server RSS: {rss['at_from_minute']} MB at minute {rss['from_minute']:g}, {rss['end']} MB at the end "
        f"(growth **{rss['growth_percent']} %**), max {rss['max']} MB",
        f"- server exit status after SIGTERM: {result['server_exit_status']}",
        "",
        f"![RSS over time]({plot_path})",
        "",
        "| route | requests | p50 ms | p99 ms | statuses |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for route, row in result["routes"].items():
        lines.append(f"| {route} | {row['requests']} | {row['p50_ms']} | {row['p99_ms']} | {row['statuses']} |")
    if result["server_errors_other_than_503_504"]:
        lines += ["", "5xx other than 503/504:", ""]
        lines += [f"- {e}" for e in result["server_errors_other_than_503_504"][:20]]
    return "\n".join(lines) + "\n"


async def soak(base: str, pid: int, work: Workload, args: argparse.Namespace) -> tuple[Recorder, list]:
    start = time.monotonic()
    end = start + args.minutes * 60
    recorder = Recorder(start)
    rss: list[tuple[float, float]] = []
    host, port = base.removeprefix("http://").split(":")
    tasks = [client_loop(base, work, recorder, end, args.hostile, args.seed + i) for i in range(args.clients)]
    tasks += [slow_client(host, int(port), work, recorder, end), budget_client(base, work, recorder, end),
              rss_sampler(pid, start, end, rss)]
    await asyncio.gather(*tasks)
    return recorder, rss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--clients", type=int, default=16)
    parser.add_argument("--hostile", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoints", type=Path, default=REPO / "checkpoints")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results")
    parser.add_argument("--plot", type=Path, default=REPO / "docs" / "soak_rss.png")
    parser.add_argument("--name", default="soak", help="file stem of the JSON and markdown results")
    args = parser.parse_args()
    command = "python benchmarks/soak.py " + " ".join(sys.argv[1:])
    log_path = Path(tempfile.mkdtemp(prefix="hdconv-soak-")) / "server.log"
    process, base = launch(args.checkpoints, log_path)
    try:
        models = httpx.get(f"{base}/v1/models", headers={"X-API-Key": API_KEY}, timeout=30).json()["models"]
        dims: dict[str, list[int]] = defaultdict(list)
        for model in models:
            if model["task"] in ("line", "plane"):
                dims[model["task"]].append(model["dimension"])
        work = Workload(args.seed, {kind: sorted(d) for kind, d in dims.items()})
        print(f"soak: {args.minutes:g} min, {args.clients} clients, server log {log_path}", flush=True)
        recorder, rss = asyncio.run(soak(base, process.pid, work, args))
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            exit_status = process.wait(120)
        except subprocess.TimeoutExpired:
            process.kill()
            exit_status = -9
    result = summarize(recorder, rss, args.minutes, exit_status, args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.plot)
    plot_rel = os.path.relpath(args.plot, args.out)
    (args.out / f"{args.name}.md").write_text(markdown(result, command, plot_rel))
    buffer = io.StringIO()
    json.dump({k: v for k, v in result.items() if k != "rss_samples"}, buffer, indent=1)
    print(buffer.getvalue())


if __name__ == "__main__":
    main()

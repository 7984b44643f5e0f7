"""``hdconv bench service``: bounded loopback benchmark of the inference service (issue 4). Not part of CI.

Measures, against real ``python -m service.main`` processes on 127.0.0.1:

1. p50 / p95 latency per route against N (sequential client), with the server's ``timing_ms`` per stage;
2. throughput at 1, 4 and 16 concurrent clients of 1,000 correspondences, batching on (HDCONV_MAX_BATCH=16)
   and off (HDCONV_MAX_BATCH=1, no delay);
3. parse time of a 50,000 x 6 float body: nested lists vs base64 (in-process JSON decode + request validation,
   and the server's own ``timing_ms.parse``);
4. a bounded load (default 120 s) at 16 concurrent clients over the routes: status counts and server RSS;
5. at 16 clients of 1,000 correspondences, batching on, the default estimator's throughput against
   ``estimator="none"`` (alternating rounds; ``--estimator-only`` runs just this).

Every run is capped in requests and seconds. Checkpoints: the folder given (default: the bundled
``checkpoints/``); a task without a checkpoint there gets an *untrained* stand-in of the task's default
architecture, labelled as such in the results (latency does not depend on the weights, but estimator time
does: an untrained network's probabilities make Procrustes fall back to RANSAC).

Usage::

    hdconv bench service [--checkpoints DIR] [--out docs/results] [--load-seconds 120] [--quick]
    hdconv bench service --estimator-only --out runs/service   # 16 clients: default estimator vs none

Paths are relative to the working directory (run it from the checkout for the bundled ``checkpoints/`` and
``data_cache/``); the servers import the same ``hdcore`` / ``service`` as this process.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import pydantic_core
from matplotlib.figure import Figure
from prometheus_client.parser import text_string_to_metric_families

import hdcore
from hdcore.checkpoints import find_checkpoints, reproduce_command, save_checkpoint
from hdcore.data.registration import make_correspondence_pair
from hdcore.data.registration_io import load_pairs
from hdcore.data.scan_pairs import generate_scan_pair
from hdcore.data.subspace import generate_sample
from hdcore.models import build_model
from hdcore.training import essential, registration, subspace
from service.schemas.registration import RegistrationCorrespondencesRequest

# The folder holding the hdcore and service packages this process runs (a checkout or site-packages): the
# servers get it on their PYTHONPATH so they run the same code.
PACKAGE_ROOT = Path(hdcore.__file__).resolve().parents[1]

REG = "/v1/registration/correspondences"
ESS = "/v1/essential/correspondences"
SUB = "/v1/subspace/detect"
K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
VOXEL = 0.05


# ------------------------------------------------------------------------------------------ workloads


_PAIRS: list = []


def _correspondence_pairs() -> list:
    """FPFH correspondence pairs like the network's training data: the registration test split when
    ``data_cache/registration/test.npz`` exists, else three pairs generated from seeds no split uses."""
    if not _PAIRS:
        path = Path("data_cache") / "registration" / "test.npz"
        if path.exists():
            _PAIRS.extend(load_pairs(path)[:6])
        else:
            for seed in (900_001, 900_002, 900_003):
                pair = generate_scan_pair(seed)
                _PAIRS.append(make_correspondence_pair(pair.source, pair.target, pair.T_target_source,
                                                       pair.voxel_size))
    return _PAIRS


def registration_body(n: int, seed: int = 0) -> dict:
    """N FPFH correspondences of a synthetic scan pair (sampled with replacement beyond the pair's count)."""
    pairs = _correspondence_pairs()
    pair = pairs[seed % len(pairs)]
    rng = np.random.default_rng(seed)
    rows = rng.choice(len(pair.source), n, replace=n > len(pair.source))
    return {"source": pair.source[rows].astype(float).tolist(), "target": pair.target[rows].astype(float).tolist(),
            "voxel_size": float(pair.voxel_size)}


def registration_body_base64(n: int, seed: int = 0) -> dict:
    body = registration_body(n, seed)
    return {**body, "source": encode(np.array(body["source"])), "target": encode(np.array(body["target"])),
            "array_encoding": "base64"}


def essential_body(n: int, seed: int = 0) -> dict:
    """N pixel matches of two cameras 0.5 m apart, 30 % outliers."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(4, 8, n)])
    X2 = X + [0.5, 0.0, 0.0]
    def project(P):
        return P[:, :2] / P[:, 2:] * 500 + [320, 240]
    p1, p2 = project(X), project(X2)
    outlier = rng.random(n) < 0.3
    p2[outlier] = rng.uniform([0, 0], [640, 480], (int(outlier.sum()), 2))
    return {"points1": p1.tolist(), "points2": p2.tolist(), "K1": K}


def subspace_body(n: int, dimension: int, seed: int = 0) -> dict:
    inliers = max(2, int(0.15 * n))
    sample = generate_sample("line", dimension, seed, num_inliers=inliers, num_points=n)
    return {"points": sample.points.astype(float).tolist(), "kind": "line"}


def encode(array: np.ndarray) -> dict:
    values = np.ascontiguousarray(array, dtype="<f8")
    return {"dtype": "float64", "shape": list(values.shape), "data": base64.b64encode(values.tobytes()).decode()}


# ---------------------------------------------------------------------------------------- the server


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """``python -m service.main`` with HDCONV_* settings, stdout to a log file."""

    def __init__(self, checkpoint_dir: Path, log_dir: Path, **settings) -> None:
        self.port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("HDCONV_")}
        env.update({"PYTHONPATH": os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")])), "HDCONV_PORT": str(self.port), "HDCONV_CHECKPOINT_DIR": str(checkpoint_dir),
                    "HDCONV_LOG_LEVEL": "warning"})
        env.update({f"HDCONV_{k.upper()}": str(v) for k, v in settings.items()})
        self.log = log_dir / f"server-{self.port}.log"
        with open(self.log, "wb") as log:
            self.process = subprocess.Popen([sys.executable, "-m", "service.main"], env=env, stdout=log,
                                            stderr=subprocess.STDOUT)
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited:\n{self.log.read_text()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError("server not ready in 180 s")

    def rss_mb(self) -> float:
        import psutil

        return psutil.Process(self.process.pid).memory_info().rss / 1e6

    def stop(self) -> None:
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(60)


def prepare_checkpoints(source: Path, work: Path) -> tuple[Path, dict[str, str]]:
    """Copy the checkpoints; add untrained stand-ins for tasks without one. Returns (folder, task -> label)."""
    folder = work / "checkpoints"
    folder.mkdir(parents=True)
    labels = {}
    for path in find_checkpoints(source):
        meta = json.loads(path.read_text())
        shutil.copy(path, folder)
        shutil.copy(path.parent / meta["weights"], folder)
        labels.setdefault(meta["task"], f"{meta['name']} (trained, {meta['architecture'].get('region')} kernel)")
    stand_ins = {
        "registration": registration.default_architecture("ours-cross"),
        "essential": essential.default_architecture("ours"),
        "line": subspace.default_architecture("line", 4),
    }
    for task, architecture in stand_ins.items():
        if task not in labels:
            name = f"{task}-untrained"
            meta = {"task": task, "dimension": architecture["dimension"], "training": {"steps": 0}}
            save_checkpoint(build_model(architecture), meta, folder, name)
            labels[task] = f"{name} (UNTRAINED stand-in, {architecture.get('region')} kernel)"
    return folder, labels


# ------------------------------------------------------------------------------------------ measuring


def percentile(values, q) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def latency_sweep(url: str, route: str, make_body, sizes, max_requests: int, max_seconds: float,
                  label: str | None = None) -> list[dict]:
    rows = []
    with httpx.Client(base_url=url, timeout=120) as client:
        for n in sizes:
            content = json.dumps(make_body(n)).encode()
            headers = {"content-type": "application/json"}
            client.post(route, content=content, headers=headers)  # warm this size up
            latencies, stages, start = [], [], time.monotonic()
            while len(latencies) < max_requests and time.monotonic() - start < max_seconds:
                t0 = time.perf_counter()
                response = client.post(route, content=content, headers=headers)
                latencies.append((time.perf_counter() - t0) * 1e3)
                response.raise_for_status()
                stages.append(response.json()["timing_ms"])
            medians = {key: float(np.median([s.get(key, 0.0) for s in stages])) for key in stages[0]}
            rows.append({"route": label or route, "n": n, "requests": len(latencies), "p50_ms": percentile(latencies, 50),
                         "p95_ms": percentile(latencies, 95), "stages_ms": medians, "body_bytes": len(content)})
            print(f"  {label or route} N={n}: p50 {rows[-1]['p50_ms']:.0f} ms, p95 {rows[-1]['p95_ms']:.0f} ms "
                  f"({len(latencies)} requests) {medians}", flush=True)
    return rows


async def _closed_loop(url: str, bodies: list[tuple[str, bytes]], clients: int, seconds: float, max_requests: int,
                       on_sample=None) -> dict:
    statuses: dict[int, int] = {}
    latencies: list[float] = []
    done = 0
    stop_at = time.monotonic() + seconds
    headers = {"content-type": "application/json"}
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)

    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as http:
        async def worker(index: int) -> None:
            nonlocal done
            i = index
            while time.monotonic() < stop_at and done < max_requests:
                route, content = bodies[i % len(bodies)]
                i += clients
                done += 1
                t0 = time.perf_counter()
                try:
                    status = (await http.post(route, content=content, headers=headers)).status_code
                except httpx.TransportError:
                    status = -1
                latencies.append((time.perf_counter() - t0) * 1e3)
                statuses[status] = statuses.get(status, 0) + 1

        async def sampler() -> None:
            while time.monotonic() < stop_at and done < max_requests:
                on_sample()
                await asyncio.sleep(1.0)

        start = time.monotonic()
        tasks = [worker(i) for i in range(clients)] + ([sampler()] if on_sample else [])
        await asyncio.gather(*tasks)
        elapsed = time.monotonic() - start
    ok = statuses.get(200, 0)
    return {"clients": clients, "seconds": elapsed, "requests": sum(statuses.values()), "statuses": statuses,
            "throughput_rps": ok / elapsed, "p50_ms": percentile(latencies, 50), "p95_ms": percentile(latencies, 95)}


def _batch_totals(url: str) -> tuple[float, float]:
    """(forwards, items) summed over every model, from /metrics."""
    count = total = 0.0
    for family in text_string_to_metric_families(httpx.get(f"{url}/metrics", timeout=30).text):
        for sample in family.samples:
            if sample.name == "hdconv_batch_size_count":
                count += sample.value
            elif sample.name == "hdconv_batch_size_sum":
                total += sample.value
    return count, total


def throughput_pair(on_url: str, off_url: str, clients: int, seconds: float, rounds: int,
                    estimator: str = "procrustes") -> dict[str, dict]:
    """Closed-loop throughput of two servers (batching on / off), measured in alternating rounds so that the
    background load of the shared machine drifts over both alike; each mode totals ``rounds`` x ``seconds``."""
    bodies = [(REG, json.dumps({**registration_body(1000, seed), "estimator": estimator}).encode())
              for seed in range(8)]
    runs: dict[str, list[dict]] = {"on": [], "off": []}
    batches = {mode: [0.0, 0.0] for mode in runs}
    for _ in range(rounds):
        for mode, url in (("on", on_url), ("off", off_url)):
            before = _batch_totals(url)
            runs[mode].append(asyncio.run(_closed_loop(url, bodies, clients, seconds, max_requests=10_000)))
            after = _batch_totals(url)
            batches[mode][0] += after[0] - before[0]
            batches[mode][1] += after[1] - before[1]
    result = {}
    for mode, parts in runs.items():
        statuses: dict[int, int] = {}
        for part in parts:
            for status, count in part["statuses"].items():
                statuses[status] = statuses.get(status, 0) + count
        elapsed = sum(part["seconds"] for part in parts)
        result[mode] = {"clients": clients, "seconds": elapsed, "requests": sum(statuses.values()),
                        "statuses": statuses, "throughput_rps": statuses.get(200, 0) / elapsed,
                        "p50_ms": float(np.median([part["p50_ms"] for part in parts])),
                        "p95_ms": float(np.median([part["p95_ms"] for part in parts])),
                        "mean_batch_size": batches[mode][1] / max(batches[mode][0], 1.0),
                        "rounds_rps": [part["throughput_rps"] for part in parts]}
        print(f"  {clients} clients, {estimator}, batching {mode}: {result[mode]['throughput_rps']:.2f} req/s "
              f"(rounds {[round(r, 1) for r in result[mode]['rounds_rps']]}), mean batch "
              f"{result[mode]['mean_batch_size']:.1f}", flush=True)
    return result


def estimator_throughput(url: str, clients: int, seconds: float, rounds: int) -> dict:
    """Closed-loop throughput of one server (batching on) with the default estimator and with ``estimator="none"``,
    in alternating rounds (background load drifts over both alike); the default's share of the none throughput
    is what the estimator stage costs a sidecar (issue 16: >= 0.5 at 16 clients)."""
    bodies = {estimator: [(REG, json.dumps({**registration_body(1000, seed),
                                            **({"estimator": estimator} if estimator == "none" else {})}).encode())
                          for seed in range(8)] for estimator in ("default", "none")}
    runs: dict[str, list[dict]] = {"default": [], "none": []}
    for _ in range(rounds):
        for estimator in runs:
            runs[estimator].append(asyncio.run(_closed_loop(url, bodies[estimator], clients, seconds,
                                                            max_requests=10_000)))
    result: dict = {"clients": clients}
    for estimator, parts in runs.items():
        ok = sum(part["statuses"].get(200, 0) for part in parts)
        result[estimator] = {"throughput_rps": ok / sum(part["seconds"] for part in parts),
                             "p50_ms": float(np.median([part["p50_ms"] for part in parts])),
                             "rounds_rps": [part["throughput_rps"] for part in parts]}
    result["ratio"] = result["default"]["throughput_rps"] / result["none"]["throughput_rps"]
    print(f"  {clients} clients: default estimator {result['default']['throughput_rps']:.2f} req/s, none "
          f"{result['none']['throughput_rps']:.2f} req/s: ratio {result['ratio']:.2f}", flush=True)
    return result


def parse_comparison(rows: int = 50_000, repeats: int = 5) -> dict:
    """In-process: the service's JSON decode (pydantic-core, as ``JsonRoute``) + request validation of
    source / target [50,000, 3] each (50,000 x 6 floats)."""
    rng = np.random.default_rng(0)
    source, target = rng.standard_normal((rows, 3)), rng.standard_normal((rows, 3))
    bodies = {
        "list": json.dumps({"source": source.tolist(), "target": target.tolist(), "voxel_size": VOXEL}).encode(),
        "base64": json.dumps({"source": encode(source), "target": encode(target), "voxel_size": VOXEL}).encode(),
    }
    result = {}
    for name, body in bodies.items():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            RegistrationCorrespondencesRequest.model_validate(pydantic_core.from_json(body, allow_inf_nan=True))
            times.append((time.perf_counter() - t0) * 1e3)
        result[name] = {"median_ms": float(np.median(times)), "body_bytes": len(body)}
    result["speedup"] = result["list"]["median_ms"] / result["base64"]["median_ms"]
    return result


def server_parse(url: str, rows: int = 50_000) -> dict:
    rng = np.random.default_rng(1)
    source, target = rng.uniform(-2, 2, (rows, 3)), rng.uniform(-2, 2, (rows, 3))
    out = {}
    with httpx.Client(base_url=url, timeout=300) as client:
        for name, body in (("list", {"source": source.tolist(), "target": target.tolist()}),
                           ("base64", {"source": encode(source), "target": encode(target)})):
            content = json.dumps({**body, "voxel_size": VOXEL, "estimator": "none"}).encode()
            parses = [client.post(REG, content=content, headers={"content-type": "application/json"})
                      .json()["timing_ms"]["parse"] for _ in range(3)]
            out[name] = float(np.median(parses))
    out["speedup"] = out["list"] / out["base64"]
    return out


def load_test(server: Server, seconds: float, line_dimension: int) -> dict:
    bodies = [(REG, json.dumps(registration_body(1000, s)).encode()) for s in range(6)]
    bodies += [(ESS, json.dumps(essential_body(500, s)).encode()) for s in range(2)]
    bodies += [(SUB, json.dumps(subspace_body(2000, line_dimension, s)).encode()) for s in range(2)]
    rss: list[tuple[float, float]] = []
    start = time.monotonic()
    result = asyncio.run(_closed_loop(server.url, bodies, 16, seconds, max_requests=100_000,
                                      on_sample=lambda: rss.append((time.monotonic() - start, server.rss_mb()))))
    half = [m for t, m in rss if t >= seconds / 2]
    result.update({"rss_mb_first": rss[0][1], "rss_mb_last": rss[-1][1], "rss_mb_max": max(m for _, m in rss),
                   "rss_mb_second_half_range": (max(half) - min(half)) if half else float("nan"),
                   "rss_samples": rss})
    return result


# -------------------------------------------------------------------------------------------- report


def plot(latency: list[dict], path: Path) -> None:
    figure = Figure(figsize=(7, 4.5))
    axis = figure.subplots()
    for route in dict.fromkeys(row["route"] for row in latency):
        rows = [r for r in latency if r["route"] == route]
        n = [r["n"] for r in rows]
        line, = axis.plot(n, [r["p50_ms"] for r in rows], marker="o", label=f"{route} p50")
        axis.plot(n, [r["p95_ms"] for r in rows], linestyle="--", color=line.get_color(), alpha=0.6)
    axis.axhline(150, color="grey", linewidth=0.8, linestyle=":")
    axis.set(xscale="log", yscale="log", xlabel="N (correspondences / points per request)",
             ylabel="end-to-end latency, ms (dashed: p95)", title="hdconv service latency (loopback, 1 client)")
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def _targets(results: dict) -> list[tuple[str, str, bool]]:
    def p50(route: str, n: int) -> float:
        return next((r["p50_ms"] for r in results["latency"] if r["route"] == route and r["n"] == n), float("nan"))

    listed, encoded = p50(REG, 5000), p50(f"{REG} (base64)", 5000)
    ratio, network_only = results["throughput_ratio_16_procrustes"], results["throughput_ratio_16_none"]
    speedup = results["parse"]["speedup"]
    load = results["load"]
    bad = sum(c for status, c in load["statuses"].items() if int(status) >= 500 and int(status) != 503)
    flat = load["rss_mb_second_half_range"] < 0.05 * load["rss_mb_first"]
    return [
        ("registration/correspondences, N = 5,000: p50 <= 150 ms", f"{listed:.0f} ms (lists), {encoded:.0f} ms (base64)",
         min(listed, encoded) <= 150),
        ("16 clients x 1,000: batching on >= 1.5x off",
         f"{ratio:.2f}x (default estimator), {network_only:.2f}x (estimator none)", ratio >= 1.5),
        ("16 clients x 1,000: default estimator >= 0.5x estimator none (batching on, issue 16)",
         f"{results['estimator_ratio_16']['ratio']:.2f}x ({results['estimator_ratio_16']['default']['throughput_rps']:.1f}"
         f" / {results['estimator_ratio_16']['none']['throughput_rps']:.1f} req/s)",
         results["estimator_ratio_16"]["ratio"] >= 0.5),
        ("parse 50,000 x 6: base64 >= 10x faster than lists", f"{speedup:.1f}x", speedup >= 10),
        (f"{load['seconds']:.0f} s at 16 clients: no 5xx but deliberate 503s, memory flat",
         f"{bad} other 5xx; RSS {load['rss_mb_first']:.0f} -> {load['rss_mb_last']:.0f} MB", bad == 0 and flat),
    ]


def write_report(results: dict, out: Path) -> None:
    lines = ["# Inference service benchmark", "",
             f"Command: `{results['command']}`  ", f"Machine: {results['machine']}  ",
             (f"Load average at start / end: {results['load_start']} / {results['load_end']} "
              "(other jobs share the two cores; numbers are upper bounds)  "),
             f"Server settings: {results['settings']}", "", "Models:", ""]
    lines += [f"- {task}: {label}" for task, label in results["models"].items()]
    lines += ["", "## Targets (issue 4)", "", "| target | measured | met |", "|---|---|---|"]
    for target, measured, met in _targets(results):
        lines.append(f"| {target} | {measured} | {'yes' if met else 'no'} |")
    lines += ["", "Registration bodies are FPFH correspondences of synthetic scan pairs (the training distribution),",
              f"source: {results['registration_data']}. Latency and throughput are dominated by the sparse forward",
              "(`network` stage) and so by the served checkpoint's architecture (the hypercubic 3^6 kernel has 729",
              "offsets per layer and is several times slower than the cross kernel on this CPU); `estimate` grows",
              "when the network's inliers are too few for Procrustes and the RANSAC safeguard runs.", ""]
    lines += ["", "## Latency against N (one client; nested-list bodies unless marked base64)", "", "![latency](service_latency.png)", "",
              "| route | N | requests | p50 ms | p95 ms | server stages (median ms) |", "|---|---|---|---|---|---|"]
    for row in results["latency"]:
        stages = ", ".join(f"{k} {v:.0f}" for k, v in row["stages_ms"].items())
        lines.append(f"| {row['route']} | {row['n']} | {row['requests']} | {row['p50_ms']:.0f} | {row['p95_ms']:.0f} "
                     f"| {stages} |")
    for estimator, what in (("procrustes", "default estimator (Procrustes, RANSAC safeguard)"),
                            ("none", "estimator none: parse + network + response only, what batching acts on")):
        lines += ["", f"## Throughput, 1,000 correspondences per request, {what}", "",
                  "On and off are measured in alternating rounds, so background load drifts over both alike.", "",
                  "| clients | batching | requests | req/s | p50 ms | p95 ms | mean batch | statuses |",
                  "|---|---|---|---|---|---|---|---|"]
        for mode in ("on", "off"):
            for row in results[f"throughput_{estimator}"][mode]:
                lines.append(f"| {row['clients']} | {mode} | {row['requests']} | {row['throughput_rps']:.2f} | "
                             f"{row['p50_ms']:.0f} | {row['p95_ms']:.0f} | {row['mean_batch_size']:.1f} | "
                             f"{row['statuses']} |")
        lines += ["", f"Batching on / off at 16 clients: **{results[f'throughput_ratio_16_{estimator}']:.2f}x**"]
    lines += ["",
              "## Parse time, 50,000 x 6 floats", "",
              "| encoding | body bytes | in-process decode (pydantic-core) + validation, ms | server timing_ms.parse, ms |",
              "|---|---|---|---|"]
    parse, served = results["parse"], results["server_parse"]
    for name in ("list", "base64"):
        lines.append(f"| {name} | {parse[name]['body_bytes']:,} | {parse[name]['median_ms']:.1f} | {served[name]:.1f} |")
    lines += ["", f"base64 speed-up: **{parse['speedup']:.1f}x** in process, **{served['speedup']:.1f}x** as served", ""]
    load = results["load"]
    fivexx = {s: c for s, c in load["statuses"].items() if int(s) >= 500 and int(s) != 503}
    lines += [(f"## Bounded load: {load['seconds']:.0f} s at 16 clients (registration 1,000 / essential 500 / "
               "subspace 2,000, mixed)"), "",
              (f"- requests: {load['requests']}, statuses: {load['statuses']} (5xx other than 503: "
               f"{sum(fivexx.values())})"),
              f"- throughput {load['throughput_rps']:.2f} req/s, p50 {load['p50_ms']:.0f} ms, p95 {load['p95_ms']:.0f} ms",
              (f"- server RSS: first {load['rss_mb_first']:.0f} MB, last {load['rss_mb_last']:.0f} MB, max "
               f"{load['rss_mb_max']:.0f} MB; range over the second half {load['rss_mb_second_half_range']:.1f} MB"),
              ""]
    (out / "service.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    """``hdconv bench service [OPTIONS]``; returns the exit status."""
    parser = argparse.ArgumentParser(prog="hdconv bench service", description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    parser.add_argument("--out", type=Path, default=Path("docs") / "results")
    parser.add_argument("--threads", type=int, default=1, help="HDCONV_THREADS of the servers")
    parser.add_argument("--load-seconds", type=float, default=120.0)
    parser.add_argument("--quick", action="store_true", help="smaller sweeps and shorter runs (smoke test)")
    parser.add_argument("--estimator-only", action="store_true",
                        help="only the default-estimator vs estimator-none throughput at 16 clients (batching on)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of the estimator comparison")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    quick = args.quick
    results: dict = {"command": reproduce_command(["bench", "service", *(sys.argv[1:] if argv is None else argv)]),
                     "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
                     "load_start": " ".join(f"{x:.1f}" for x in os.getloadavg())}
    settings_on = {"threads": args.threads, "max_batch": 16, "batch_delay_ms": 5, "max_queue": 64}
    settings_off = {"threads": args.threads, "max_batch": 1, "batch_delay_ms": 0, "max_queue": 64}
    results["settings"] = f"batching on {settings_on}; off {settings_off}"
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        folder, results["models"] = prepare_checkpoints(args.checkpoints, work)
        line_dimension = min(json.loads(p.read_text())["dimension"] for p in folder.glob("*.json")
                             if json.loads(p.read_text())["task"] == "line")
        pairs = _correspondence_pairs()
        results["registration_data"] = (f"{len(pairs)} pairs, median {int(np.median([len(p.source) for p in pairs]))} "
                                        f"correspondences, median inlier ratio "
                                        f"{np.median([p.inlier_ratio for p in pairs]):.3f}")
        if args.estimator_only:
            server = Server(folder, work, **settings_on)
            try:
                print("throughput, default estimator vs none (alternating rounds)", flush=True)
                results["estimator_ratio_16"] = estimator_throughput(server.url, 16, 3.0 if quick else 6.0, args.rounds)
            finally:
                server.stop()
            results["load_end"] = " ".join(f"{x:.1f}" for x in os.getloadavg())
            (args.out / "service_estimator.json").write_text(json.dumps(results, indent=1, default=str))
            print(json.dumps(results["estimator_ratio_16"], indent=1))
            return 0
        print("parse comparison (in process)", flush=True)
        results["parse"] = parse_comparison(repeats=3 if quick else 5)
        server = Server(folder, work, **settings_on)
        try:
            cap, seconds = (5, 5.0) if quick else (15, 15.0)
            print("latency sweeps", flush=True)
            results["latency"] = (
                latency_sweep(server.url, REG, registration_body,
                              [100, 1000, 5000] if quick else [100, 500, 1000, 2000, 5000, 10000, 20000], cap, seconds)
                + latency_sweep(server.url, REG, registration_body_base64,
                                [1000, 5000] if quick else [1000, 5000, 20000], cap, seconds, label=f"{REG} (base64)")
                + latency_sweep(server.url, ESS, essential_body,
                                [100, 1000] if quick else [100, 500, 1000, 2000, 5000], cap, seconds)
                + latency_sweep(server.url, SUB, lambda n: subspace_body(n, line_dimension),
                                [1000, 5000] if quick else [1000, 2000, 5000, 10000, 20000], cap, seconds))
            results["server_parse"] = server_parse(server.url)
            print("bounded load", flush=True)
            results["load"] = load_test(server, 10.0 if quick else args.load_seconds, line_dimension)
            unbatched = Server(folder, work, **settings_off)
            try:
                print("throughput, batching on vs off (alternating rounds)", flush=True)
                for estimator in ("procrustes", "none"):
                    pairs = [throughput_pair(server.url, unbatched.url, c, 3.0 if quick else 6.0, 2 if quick else 5,
                                             estimator) for c in (1, 4, 16)]
                    results[f"throughput_{estimator}"] = {mode: [p[mode] for p in pairs] for mode in ("on", "off")}
                print("throughput, default estimator vs none (alternating rounds)", flush=True)
                results["estimator_ratio_16"] = estimator_throughput(server.url, 16, 3.0 if quick else 6.0,
                                                                     2 if quick else args.rounds)
            finally:
                unbatched.stop()
        finally:
            server.stop()
    for estimator in ("procrustes", "none"):
        runs = results[f"throughput_{estimator}"]
        results[f"throughput_ratio_16_{estimator}"] = runs["on"][-1]["throughput_rps"] / runs["off"][-1]["throughput_rps"]
    results["load_end"] = " ".join(f"{x:.1f}" for x in os.getloadavg())
    plot(results["latency"], args.out / "service_latency.png")
    (args.out / "service.json").write_text(json.dumps(results, indent=1, default=str))
    write_report(results, args.out)
    print((args.out / "service.md").read_text())
    return 0

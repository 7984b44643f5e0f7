"""End-to-end latency of ``/v1/essential/images`` on two 640x480 images (not in CI, not a test).

Starts a real ``python -m service.main`` on 127.0.0.1 (``hdcore.cli.bench_service.Server``) with only the
essential checkpoints of ``--checkpoints``, ``HDCONV_THREADS`` = ``--threads``, and posts the 640x480 real dev
pairs (``pairs2d``, PNG as stored) with each parameter set below: the service defaults, and the options given by
``--params`` (JSON objects). Reported per set: the client's median and p90 wall time over ``--requests`` calls
after one warm-up, and the server's median ``timing_ms`` per stage.

    python benchmarks/essential_images.py [--threads 2] [--requests 10] [--params '{"matcher": "nn", ...}' ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import httpx
import numpy as np

from hdcore.cli.bench_service import Server
from hdcore.data.essential import REAL_ROOT


def pairs_640x480() -> list[tuple[str, bytes, bytes, dict]]:
    """(name, PNG 1, PNG 2, params with K1 / K2 / dist) of every 640x480 real dev pair."""
    found = []
    for directory in sorted((REAL_ROOT / "pairs2d").iterdir()):
        meta_path = directory / "meta.json"
        if not meta_path.is_file():
            continue
        image = cv2.imread(str(directory / "image1.png"), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape[:2] != (480, 640):
            continue
        meta = json.loads(meta_path.read_text())
        params = {key: meta[key] for key in ("K1", "K2", "dist1", "dist2") if meta.get(key) is not None}
        found.append((directory.name, (directory / "image1.png").read_bytes(), (directory / "image2.png").read_bytes(),
                      params))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    parser.add_argument("--models", nargs="*", default=None, help="checkpoint names (default: every essential*)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--requests", type=int, default=10)
    parser.add_argument("--params", action="append", default=[], help="JSON object of extra params (repeatable)")
    args = parser.parse_args()
    pairs = pairs_640x480()
    if not pairs:
        raise SystemExit(f"no 640x480 pairs under {REAL_ROOT / 'pairs2d'}")
    work = Path(tempfile.mkdtemp(prefix="essential-images-"))
    names = args.models or [p.stem for p in args.checkpoints.glob("essential*.json")]
    for name in names:
        for suffix in (".json", ".safetensors"):
            shutil.copy(args.checkpoints / f"{name}{suffix}", work / f"{name}{suffix}")
    server = Server(work, work, threads=args.threads, estimator_threads=args.threads)
    try:
        for extra in [{}] + [json.loads(p) for p in args.params]:
            walls, stages, counts = [], {}, []
            with httpx.Client(base_url=server.url, timeout=120) as client:
                for index in range(args.requests + 1):
                    name, png1, png2, params = pairs[index % len(pairs)]
                    began = time.perf_counter()
                    response = client.post("/v1/essential/images", files={
                        "image1": ("1.png", png1, "image/png"), "image2": ("2.png", png2, "image/png"),
                        "params": (None, json.dumps({**params, **extra}))})
                    wall = time.perf_counter() - began
                    response.raise_for_status()
                    if index == 0:
                        continue  # warm-up
                    body = response.json()
                    walls.append(wall * 1e3)
                    counts.append(body["num_correspondences"])
                    for stage, value in body["timing_ms"].items():
                        stages.setdefault(stage, []).append(value)
            print(f"params {json.dumps(extra) or '{}'} (server defaults otherwise), threads={args.threads}, "
                  f"{len(walls)} requests: client wall median {statistics.median(walls):.0f} ms, "
                  f"p90 {np.percentile(walls, 90):.0f} ms; median {statistics.median(counts):.0f} matches; server "
                  + ", ".join(f"{k} {statistics.median(v):.0f}" for k, v in stages.items()) + " ms", flush=True)
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

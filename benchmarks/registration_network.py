"""Registration network latency (not in CI): ``Predictor.predict`` on 5,000 and 50,000 correspondences.

Inputs are FPFH correspondences of the synthetic test split (``data_cache/registration/test.npz``): the first
room pairs at voxel 0.05 m, shifted 50 m apart so that their scenes never share a voxel, concatenated and cut to
N. Voxelization is included (it is part of ``predict``); the median of ``--repeats`` calls after one warm-up.

    python benchmarks/registration_network.py [--checkpoints checkpoints] [--model registration] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.data.registration import load_pairs
from hdcore.pipelines.registration import correspondence_input

VOXEL = 0.05


def correspondences(n: int, pairs) -> tuple[np.ndarray, np.ndarray]:
    """The first ``n`` rows of the test pairs at voxel 0.05 m, each pair shifted 50 m further along x."""
    sources, targets, total = [], [], 0
    for index, pair in enumerate(p for p in pairs if p.voxel_size == VOXEL):
        shift = np.array([50.0 * index, 0.0, 0.0])
        sources.append(pair.source + shift)
        targets.append(pair.target + shift)
        total += len(pair.source)
        if total >= n:
            return np.concatenate(sources)[:n], np.concatenate(targets)[:n]
    raise SystemExit(f"the test split has only {total} correspondences at voxel {VOXEL} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    parser.add_argument("--model", default="registration")
    parser.add_argument("--test", default="data_cache/registration/test.npz")
    parser.add_argument("--sizes", type=int, nargs="*", default=[5000, 50000])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    predictor = load_checkpoint(args.checkpoints / f"{args.model}.json").predictor
    pairs = load_pairs(args.test)
    for n in args.sizes:
        item = correspondence_input(*correspondences(n, pairs), VOXEL)
        predictor.predict([item])
        times = []
        for _ in range(args.repeats):
            began = time.perf_counter()
            predictor.predict([item])
            times.append(time.perf_counter() - began)
        print(f"{args.model} threads={args.threads} N={n}: {statistics.median(times) * 1e3:.0f} ms", flush=True)


if __name__ == "__main__":
    main()

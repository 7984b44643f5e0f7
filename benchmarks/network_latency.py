"""Network latency (not in CI): ``Predictor.predict`` on N registration correspondences or N image matches.

Inputs are real samples of the synthetic test splits, with no two samples sharing a voxel:

- ``registration`` (default N = 5,000 and 50,000): FPFH correspondences of ``data_cache/registration/test.npz``,
  the room pairs at voxel 0.05 m, each pair shifted 50 m further along x.
- ``essential`` (default N = 2,000): SIFT matches of ``--data`` (default ``data_cache/essential/test.npz``; the
  nearest-neighbour split ``data_cache/essential_nn/test.npz`` for the 8,000-match regime) in normalized
  coordinates, each pair shifted 10 units further (the 4-D grid is 0.01), with the SIFT ratios for networks
  that take them.

The samples are concatenated and cut to N. Building the network input (the registration net's length-consistency
features, where its checkpoint takes them) and voxelization (part of ``predict``) are included. Reported: the
median of ``--repeats`` calls after one warm-up.

    python benchmarks/network_latency.py [--task registration|essential] [--model NAME] [--sizes N ...]
        [--threads 1]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.data import essential_io, registration_io
from hdcore.pipelines import essential, registration

VOXEL = 0.05  # registration: the room pairs' voxel size, metres
DEFAULTS = {"registration": ("registration", [5000, 50000]), "essential": ("essential-sc", [2000])}


def registration_items(sizes: list[int], features: dict | None = None) -> list:
    """Per N: a callable building the network input of the first N test correspondences at voxel 0.05 m (each
    pair shifted 50 m further along x) with the checkpoint's ``features``."""
    n = max(sizes)
    sources, targets, total = [], [], 0
    for index, pair in enumerate(p for p in registration_io.load_pairs("data_cache/registration/test.npz") if p.voxel_size == VOXEL):
        shift = np.array([50.0 * index, 0.0, 0.0])
        sources.append(pair.source + shift)
        targets.append(pair.target + shift)
        total += len(pair.source)
        if total >= n:
            source, target = np.concatenate(sources), np.concatenate(targets)
            return [functools.partial(registration.correspondence_input, source[:m], target[:m], VOXEL,
                                      features=features) for m in sizes]
    raise SystemExit(f"the test split has only {total} correspondences at voxel {VOXEL} m")


def essential_items(sizes: list[int], data: str = "data_cache/essential/test.npz", ratios: bool = False) -> list:
    """Per N: a callable building the network input of the first N test matches (normalized coordinates), each
    pair shifted 10 units further."""
    n = max(sizes)
    first, second, side, total = [], [], [], 0
    for index, pair in enumerate(essential_io.load_pairs(data)):
        first.append(pair.x1 + 10.0 * index)
        second.append(pair.x2 + 10.0 * index)
        side.append(np.clip(pair.ratios, 0, 1))
        total += len(pair.x1)
        if total >= n:
            x1, x2, r = np.concatenate(first), np.concatenate(second), np.concatenate(side)
            return [functools.partial(essential.correspondence_input, x1[:m], x2[:m], r[:m] if ratios else None)
                    for m in sizes]
    raise SystemExit(f"the test split has only {total} matches")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", choices=sorted(DEFAULTS), default="registration")
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    parser.add_argument("--model", default=None, help="checkpoint name (default: the task's served model)")
    parser.add_argument("--sizes", type=int, nargs="*", default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", default="data_cache/essential/test.npz", help="essential: matches npz")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model, sizes = DEFAULTS[args.task]
    model, sizes = args.model or model, args.sizes or sizes
    predictor = load_checkpoint(args.checkpoints / f"{model}.json").predictor
    if args.task == "registration":
        items = registration_items(sizes, predictor.input_features)
    else:
        items = essential_items(sizes, args.data, ratios=essential.takes_ratios(predictor))
    for n, build in zip(sizes, items, strict=False):
        predictor.predict([build()])
        times = []
        for _ in range(args.repeats):
            began = time.perf_counter()
            predictor.predict([build()])
            times.append(time.perf_counter() - began)
        print(f"{model} threads={args.threads} N={n}: {statistics.median(times) * 1e3:.0f} ms", flush=True)


if __name__ == "__main__":
    main()

"""``hdconv data registration | essential | sequence``: write the seeded synthetic data sets.

- ``registration --split train|test --pairs N --out DIR [--start I]``: FPFH correspondence pairs of synthetic scan
  pairs (``hdcore.data.registration``), written to ``DIR/<split>.npz``;
- ``essential --split train|test --pairs N [--out DIR] ...``: SIFT matches of rendered calibrated image pairs
  (``hdcore.data.essential``), written to ``DIR/<split>.npz`` (``DIR/<split>_<start>.npz`` for a chunk) with a
  ``_summary.json`` beside it;
- ``sequence --out DIR ...``: an orbiting image sequence with known poses (``hdcore.data.sequence``), written to
  ``DIR/images/`` and ``DIR/cameras.json``.

Each prints one line saying what it wrote (and the essential split's match statistics).
"""

from __future__ import annotations

import argparse
import json
import shlex
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import torch

from hdcore.data import essential_io, registration_io
from hdcore.data.essential import SPLITS, generate_pairs, summarize
from hdcore.data.registration import SPLIT_SEED_BASE, generate_split
from hdcore.data.scans import ScanConfig
from hdcore.data.sequence import render_sequence, write_sequence
from hdcore.data.textures import DEFAULT_BASE_SEED
from hdcore.geometry.matching import DEFAULT_CONTRAST_THRESHOLD, DEFAULT_MAX_FEATURES, DEFAULT_RATIO

__all__ = ["add_parser"]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


def _registration(args: argparse.Namespace) -> None:
    config = ScanConfig()
    start = time.perf_counter()
    pairs = generate_split(args.split, args.pairs, config=config, start=args.start, progress=True)
    seconds = time.perf_counter() - start
    path = registration_io.save_pairs(
        pairs,
        args.out / f"{args.split}.npz",
        metadata={
            "split": args.split,
            "seeds": [
                SPLIT_SEED_BASE[args.split] + args.start,
                SPLIT_SEED_BASE[args.split] + args.start + args.pairs,
            ],
            "config": asdict(config),
            "seconds": seconds,
            "command": f"hdconv data registration --split {args.split} --pairs {args.pairs} --out {args.out}"
                       f" --start {args.start}",
        },
    )
    counts = np.array([len(p.labels) for p in pairs])
    ratios = np.array([p.inlier_ratio for p in pairs])
    print(
        f"wrote {path}: {len(pairs)} pairs in {seconds:.0f} s; correspondences per pair median {np.median(counts):.0f}"
        f" (min {counts.min() if len(counts) else 0}, max {counts.max() if len(counts) else 0}); inlier ratio median"
        f" {np.median(ratios) if len(ratios) else 0:.3f}"
    )


def _essential_command(args: argparse.Namespace) -> str:
    """The full command line that reproduces this split (every option spelled out)."""
    words = ["hdconv", "data", "essential", "--split", args.split, "--pairs", str(args.pairs), "--out", str(args.out),
             "--seed", str(args.seed), "--start", str(args.start), "--max-features", str(args.max_features),
             "--ratio", str(args.ratio), "--contrast-threshold", str(args.contrast_threshold),
             "--hard-fraction", str(args.hard_fraction), "--wide-fraction", str(args.wide_fraction),
             "--threads", str(args.threads)]
    if args.matcher is not None:
        words += ["--matcher", args.matcher]
    if args.rootsift:
        words.append("--rootsift")
    return " ".join(shlex.quote(word) for word in words)


def _essential(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    started = time.perf_counter()
    pairs = generate_pairs(args.split, args.pairs, base_seed=args.seed, start=args.start,
                           max_features=args.max_features, ratio=args.ratio, progress=True, matcher=args.matcher,
                           contrast_threshold=args.contrast_threshold, hard_fraction=args.hard_fraction,
                           rootsift=args.rootsift, wide_fraction=args.wide_fraction)
    seconds = time.perf_counter() - started
    name = args.split if args.start == 0 else f"{args.split}_{args.start:05d}"
    config = {"split": args.split, "pairs": args.pairs, "seed": args.seed, "start": args.start,
              "max_features": args.max_features, "ratio": args.ratio, "matcher": args.matcher,
              "contrast_threshold": args.contrast_threshold, "hard_fraction": args.hard_fraction,
              "wide_fraction": args.wide_fraction, "rootsift": args.rootsift, "seconds": round(seconds, 1),
              "command": _essential_command(args)}
    path = essential_io.save_pairs(pairs, args.out / f"{name}.npz", config=config)
    summary = summarize(pairs)
    (args.out / f"{name}_summary.json").write_text(json.dumps({**config, "summary": summary}, indent=1))
    print(f"wrote {path} ({len(pairs)} pairs, {seconds:.0f} s)")
    print(json.dumps(summary["all"], indent=1))


def _sequence(args: argparse.Namespace) -> None:
    sequence = render_sequence(args.seed, args.frames, width=args.width, height=args.height, fov_deg=args.fov,
                               step_deg=args.step, wide_deg=args.wide_step, wide_every=args.wide_every)
    images = write_sequence(sequence, args.out)
    print(f"wrote {len(sequence.images)} frames to {images} and {args.out / 'cameras.json'}")


def add_parser(subparsers) -> None:
    """Adds ``data`` with its ``registration``, ``essential`` and ``sequence`` sub-commands to ``hdconv``."""
    data = subparsers.add_parser("data", help="write the seeded synthetic data sets (registration, essential, sequence)")
    tasks = data.add_subparsers(dest="dataset", required=True)

    registration = tasks.add_parser("registration", help="FPFH correspondences of synthetic scan pairs: DIR/<split>.npz")
    registration.add_argument("--split", choices=sorted(SPLIT_SEED_BASE), required=True)
    registration.add_argument("--pairs", type=int, required=True, help="number of pairs")
    registration.add_argument("--out", type=Path, required=True, help="output folder")
    registration.add_argument("--start", type=int, default=0, help="index of the first pair")
    registration.set_defaults(run=_registration)

    essential = tasks.add_parser("essential", help="SIFT matches of rendered image pairs: DIR/<split>.npz")
    essential.add_argument("--split", choices=sorted(SPLITS), required=True)
    essential.add_argument("--pairs", type=_positive_int, required=True, help="number of pairs (>= 1)")
    essential.add_argument("--out", type=Path, default=Path("data_cache/essential"), help="output folder")
    essential.add_argument("--seed", type=int, default=DEFAULT_BASE_SEED, help="root seed")
    essential.add_argument("--start", type=int, default=0, help="index of the first pair (chunked generation)")
    essential.add_argument("--max-features", type=int, default=DEFAULT_MAX_FEATURES)
    essential.add_argument("--ratio", type=float, default=DEFAULT_RATIO)
    essential.add_argument("--matcher", default=None, help="matching regime (hdcore.geometry.matching.MATCHERS); "
                           "default: the ratio test at --ratio")
    essential.add_argument("--contrast-threshold", type=float, default=DEFAULT_CONTRAST_THRESHOLD)
    essential.add_argument("--hard-fraction", type=_fraction, default=0.0, help="fraction of hard pairs, in [0, 1]")
    essential.add_argument("--wide-fraction", type=_fraction, default=0.0,
                           help="fraction of wide pairs (35-180 degrees around an orbiting scene), in [0, 1]")
    essential.add_argument("--rootsift", action="store_true", help="RootSIFT descriptors (L1-normalized, square root)")
    essential.add_argument("--threads", type=int, default=1, help="CPU threads for torch / OpenCV")
    essential.set_defaults(run=_essential)

    sequence = tasks.add_parser("sequence", help="an orbiting image sequence with known poses: DIR/images, cameras.json")
    sequence.add_argument("--out", type=Path, required=True, help="output folder")
    sequence.add_argument("--frames", type=int, default=24)
    sequence.add_argument("--seed", type=int, default=0)
    sequence.add_argument("--width", type=int, default=640)
    sequence.add_argument("--height", type=int, default=480)
    sequence.add_argument("--fov", type=float, default=60.0, help="horizontal field of view, degrees")
    sequence.add_argument("--step", type=float, default=5.0, help="azimuth step between frames, degrees")
    sequence.add_argument("--wide-step", type=float, default=25.0, help="azimuth step of a wide-baseline frame")
    sequence.add_argument("--wide-every", type=int, default=6, help="every N-th step is wide (0: none)")
    sequence.set_defaults(run=_sequence)

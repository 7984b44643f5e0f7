"""What the benchmark scripts share (run from the checkout: ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.inference import Predictor


def pairs_item(item: str, load_pairs: Callable[[str], list[Any]]) -> list[Any]:
    """The pairs of a ``PATH[:N]`` argument: all of PATH, its first N (N > 0) or its last -N (N < 0)."""
    path, sep, count = item.rpartition(":")
    if not sep:
        return load_pairs(item)
    pairs = load_pairs(path)
    n = int(count)
    return pairs[n:] if n < 0 else pairs[:n]


def model_and_pairs(parser: argparse.ArgumentParser,
                    load_pairs: Callable[[str], list[Any]]) -> tuple[argparse.Namespace, Predictor, list[Any]]:
    """Add ``--threads`` (torch CPU threads, default 1) and ``--out`` (default docs/results), parse, set the threads;
    returns (args, the ``--model`` checkpoint's predictor, the first ``--pairs`` pairs of ``--data``)."""
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="docs/results")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    return args, load_checkpoint(args.model).predictor, load_pairs(args.data)[: args.pairs]

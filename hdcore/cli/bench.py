"""``hdconv bench [engine|service] [OPTIONS]``: run a benchmark that ships with the package.

``engine`` (:mod:`hdcore.bench.engine`) measures the sparse engine and writes ``--out`` (JSON); ``service``
(:mod:`hdcore.cli.bench_service`) starts real servers on 127.0.0.1 and writes ``service.md`` + JSON under ``--out``.
The options after the benchmark's name are its own (``hdconv bench engine --help``).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
from pathlib import Path

import torch

from hdcore.bench.engine import engine_rows

from . import bench_service

__all__ = ["add_parser", "engine_main"]


def _engine_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hdconv bench engine",
                                     description="Engine benchmark: kernel-map build, convolution forward and "
                                                 "forward + backward")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default="docs/results/engine.json")
    parser.add_argument("--quick", action="store_true", help="one tenth of every N (smoke run)")
    return parser


def _print_row(row: dict) -> None:
    lookup = row.get("lookup")
    if lookup:
        print(f"  lookup of {lookup['queries']} queries: hash table {lookup['hash_table_s']*1e3:.1f} ms, "
              f"sort + searchsorted {lookup['sort_searchsorted_s']*1e3:.1f} ms", flush=True)
    ref = row.get("spconv")
    print(f"{row['case']:26s} N={row['n']:6d} pairs={row['pairs']:8d} kmap {row['kernel_map_s']*1e3:8.1f} ms  "
          f"fwd {row['forward_s']*1e3:8.1f} ms  fwd+bwd {row['forward_backward_s']*1e3:8.1f} ms  "
          f"{row['gflops']:6.2f} GFLOP/s (mm {row['torch_mm_gflops']:6.2f})"
          + (f"  spconv (cached pairs) fwd {ref['forward_cached_s']*1e3:.1f} ms ratio "
             f"{row['forward_ratio_vs_spconv']:.2f}, fwd+bwd {ref['forward_backward_cached_s']*1e3:.1f} ms ratio "
             f"{row['forward_backward_ratio_vs_spconv']:.2f}; with index build: fwd ratio "
             f"{row['forward_with_map_ratio_vs_spconv']:.2f}, fwd+bwd ratio "
             f"{row['forward_backward_with_map_ratio_vs_spconv']:.2f}" if ref else ""),
          flush=True)


def engine_main(argv: list[str]) -> None:
    """``hdconv bench engine [--repeats 5] [--threads 2] [--out docs/results/engine.json] [--quick]``."""
    args = _engine_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    results = []
    for row in engine_rows(args.repeats, args.quick):
        _print_row(row)
        results.append(row)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threads": args.threads, "repeats": args.repeats, "torch": torch.__version__,
                               "machine": platform.processor() or platform.machine(), "results": results},
                              indent=2) + "\n")
    print(f"wrote {out}")


def _bench(args: argparse.Namespace) -> None:
    if args.what == "engine":
        engine_main(args.rest)
    else:
        logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per benchmark request
        raise SystemExit(bench_service.main(args.rest))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench`` to the ``hdconv`` sub-commands."""
    parser = subparsers.add_parser("bench", help="run a benchmark of the package: engine (default) or service")
    parser.add_argument("what", nargs="?", default="engine", choices=["engine", "service"])
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="the benchmark's own options")
    parser.set_defaults(run=_bench)

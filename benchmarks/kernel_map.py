"""Kernel-map build time (not in CI, not a test): ``build_kernel_map`` on the coordinate sets a 4-D net sees.

The first N matches of the nearest-neighbour test split (as ``network_latency.py`` builds them) go through one
forward of ``--model``; every kernel map with more than one offset that the forward asks its coordinate cache for is
then rebuilt ``--repeats`` times, and the median time per map is printed with its pair count, beside the median time
of the build's coordinate-hash probes (the time it spends in ``CoordinateHashTable.lookup_keys``).

    python benchmarks/kernel_map.py [--model essential-mnn-sc-hybrid] [--size 8000] [--threads 1] [--repeats 21]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from pathlib import Path

import torch
from network_latency import essential_items

import hdcore.sparse.cache as coordinate_cache
from hdcore.checkpoints import load_checkpoint
from hdcore.pipelines import essential
from hdcore.sparse.keys import CoordinateHashTable
from hdcore.sparse.kmap import build_kernel_map


def _median_ms(call, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        call()
        times.append(time.perf_counter() - began)
    return statistics.median(times) * 1e3


def _timed_probes(build) -> tuple[float, int]:
    """(seconds, probes) spent in ``CoordinateHashTable.lookup_keys`` during one call of ``build``."""
    spent, probes = [0.0], [0]
    lookup = CoordinateHashTable.lookup_keys

    def timed(self, keys, rows=None):
        began = time.perf_counter()
        try:
            return lookup(self, keys, rows)
        finally:
            spent[0] += time.perf_counter() - began
            probes[0] += keys.numel()

    CoordinateHashTable.lookup_keys = timed
    try:
        build()
    finally:
        CoordinateHashTable.lookup_keys = lookup
    return spent[0], probes[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    parser.add_argument("--model", default="essential-mnn-sc-hybrid")
    parser.add_argument("--size", type=int, default=8000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--data", default="data_cache/essential_nn/test.npz")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    predictor = load_checkpoint(args.checkpoints / f"{args.model}.json").predictor
    build = essential_items([args.size], args.data, ratios=essential.takes_ratios(predictor))[0]
    asked = []
    original = coordinate_cache.build_kernel_map

    def recording(in_coordinates, out_coordinates, region, in_stride, **options):
        asked.append((in_coordinates, out_coordinates, region, in_stride, options))
        return original(in_coordinates, out_coordinates, region, in_stride, **options)

    coordinate_cache.build_kernel_map = recording
    try:
        predictor.predict([build()])
    finally:
        coordinate_cache.build_kernel_map = original
    for in_coordinates, out_coordinates, region, in_stride, options in asked:
        if region.volume == 1:
            continue
        kmap = build_kernel_map(in_coordinates, out_coordinates, region, in_stride, **options)
        rebuild = functools.partial(build_kernel_map, in_coordinates, out_coordinates, region, in_stride, **options)
        built = _median_ms(rebuild, args.repeats)
        probes = [_timed_probes(rebuild) for _ in range(args.repeats)]
        print(f"stride {in_stride} {region.shape} {region.volume} offsets: {kmap.num_in} points, "
              f"{kmap.num_pairs} pairs, build {built:.1f} ms, of which {probes[0][1]} hash probes "
              f"{statistics.median(p[0] for p in probes) * 1e3:.1f} ms", flush=True)


if __name__ == "__main__":
    main()

"""Engine benchmark (not in CI): kernel-map build, convolution forward and forward + backward.

Shapes from the engine issue: (D=3, N=100k, 3^3, C=32 and 64), (D=4, N=50k, 3^4, C=32), (D=6, N=20k, 3^6, C=32),
(D=32, N=10k and 100k, cross K=3, C=32). Reports GFLOP/s (2 * pairs * C_in * C_out per forward) beside torch.mm on
the same total work, and, where the PyPI package ``spconv`` imports (CPU build, a benchmark-only extra), the same
3-D and 4-D submanifold layers side by side as a time ratio (ours / spconv; <= 1 means ours is faster).

Like for like, both ways: ``forward_ratio_vs_spconv`` / ``forward_backward_ratio_vs_spconv`` compare our forward
(+ backward) on the cached kernel map with spconv's on cached index pairs (two SubM layers sharing an
``indice_key``: the second layer, timed alone, reuses the first one's pairs), as the median over rounds in which
the two run back to back (``interleaved_ratio``); the ``..._with_map_...`` ratios
compare our kernel-map build + forward (+ backward) with spconv's layer call on a fresh ``SparseConvTensor``, which
builds its pairs inside. spconv 2.3's CPU backward needs a one-line shim (see ``_spconv_cpu_backward``).

Data: 3-D points on the surfaces of random boxes and spheres (scan-like, ~9 neighbours per voxel); 4-D and 6-D points
on a random 2-D / 3-D affine manifold plus 30 % uniform outliers (correspondence-like); 32-D uniform points (the
line / plane detection domain at 64 cells per axis).

    hdconv bench engine [--repeats 5] [--threads 2] [--out docs/results/engine.json] [--quick]

:func:`engine_rows` measures and yields one row per case; ``hdcore.cli.bench`` prints them and writes the JSON.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator

import torch

from hdcore.nn import functional as F
from hdcore.sparse import KernelRegion, SparseTensor, build_kernel_map, unique_coordinates
from hdcore.sparse.keys import CoordinateHashTable, KeyEncoder

__all__ = ["engine_rows", "manifold_like", "scan_like", "uniform"]


def scan_like(n: int, generator: torch.Generator) -> torch.Tensor:
    """~n unique 3-D voxels densely covering the surfaces of random boxes and spheres (voxel units)."""
    points, total = [], 0
    while total < 1.2 * n:
        centre = torch.rand(3, generator=generator) * 300
        size = 10 + 30 * float(torch.rand(1, generator=generator))
        if torch.rand(1, generator=generator) < 0.5:
            samples = int(4 * 4 * 3.1416 * size**2)  # ~4 samples per voxel of surface area
            d = torch.randn(samples, 3, generator=generator)
            shape = centre + size * d / d.norm(dim=1, keepdim=True)
        else:
            samples = int(4 * 6 * (2 * size) ** 2)
            u = torch.rand(samples, 3, generator=generator) * 2 * size
            axis = torch.randint(0, 3, (samples,), generator=generator)
            u[torch.arange(samples), axis] = (torch.rand(samples, generator=generator) < 0.5).float() * 2 * size
            shape = centre + u
        points.append(shape)
        total += samples // 4
    grid = torch.floor(torch.cat(points)).long()
    return _unique_rows(grid, n, generator)


def manifold_like(n: int, dimension: int, rank: int, generator: torch.Generator, extent: int = 256) -> torch.Tensor:
    """~n unique voxels: 70 % on a random rank-``rank`` affine manifold in D, 30 % uniform outliers."""
    basis = torch.linalg.qr(torch.randn(dimension, rank, generator=generator))[0].t()
    inl = int(1.5 * 0.7 * n)
    on = extent / 2 + (torch.rand(inl, rank, generator=generator) - 0.5) * extent * 0.8 @ basis * 1.0
    off = torch.rand(int(1.5 * 0.3 * n), dimension, generator=generator) * extent
    return _unique_rows(torch.floor(torch.cat([on, off])).long(), n, generator)


def uniform(n: int, dimension: int, generator: torch.Generator, extent: int = 64) -> torch.Tensor:
    return _unique_rows(torch.randint(0, extent, (int(n * 1.01), dimension), generator=generator), n, generator)


def _unique_rows(grid: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    rows = torch.cat([torch.zeros(len(grid), 1, dtype=torch.long), grid], 1)
    unique = unique_coordinates(rows)[0]
    return unique[torch.randperm(len(unique), generator=generator)[:n]]


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def ours(coords: torch.Tensor, region: KernelRegion, channels: int, repeats: int) -> dict:
    features = torch.randn(len(coords), channels)
    weight = torch.randn(region.volume, channels, channels, requires_grad=True)
    build = timed(lambda: build_kernel_map(coords, coords, region, 1, same_coordinates=True), repeats)
    x = SparseTensor(features, coords)
    kmap = x.cache.kernel_map(1, 1, region)

    def forward():
        with torch.no_grad():
            F.conv(x, weight, region)

    def forward_backward():
        f = features.clone().requires_grad_(True)
        F.conv(SparseTensor(f, coords, cache=x.cache), weight, region).features.sum().backward()

    fwd = timed(forward, repeats)
    fwd_bwd = timed(forward_backward, repeats)
    flops = 2.0 * kmap.num_pairs * channels * channels
    a, b = torch.randn(kmap.num_pairs, channels), torch.randn(channels, channels)
    mm = timed(lambda: a @ b, repeats)
    return ({"kernel_map_s": build, "forward_s": fwd, "forward_backward_s": fwd_bwd, "pairs": kmap.num_pairs,
             "gflops": flops / fwd / 1e9, "torch_mm_gflops": flops / mm / 1e9},
            {"forward": forward, "forward_backward": forward_backward})


def interleaved_ratio(ours_fn, theirs_fn, repeats: int) -> float:
    """Median over rounds of (our time / their time), the two called back to back in every round.

    On this shared VM the speed drifts by up to 1.5x between seconds; timing each side in its own phase let the
    ratio of one case swing from 0.76 to 1.25 between two runs. Pairing the calls cancels the drift.
    """
    ours_fn()
    theirs_fn()
    ratios = []
    for _ in range(repeats):
        began = time.perf_counter()
        ours_fn()
        mid = time.perf_counter()
        theirs_fn()
        ratios.append((mid - began) / (time.perf_counter() - mid))
    return statistics.median(ratios)


def lookup_strategies(coords: torch.Tensor, region: KernelRegion, repeats: int) -> dict:
    """Time the N x K neighbour queries of one kernel map with our open-addressing table vs sort + searchsorted."""
    offsets = torch.cat([torch.zeros(region.volume, 1, dtype=torch.long), region.offsets()], 1)
    encoder = KeyEncoder.for_coordinates(coords, margin=offsets.abs().max(0).values)
    if not encoder.exact:
        return {}
    queries = (encoder.encode(coords)[None, :] + encoder.delta(offsets)[:, None]).reshape(-1)

    def hashed():
        CoordinateHashTable(coords, encoder).lookup_keys(queries)

    def sorted_search():
        keys, order = torch.sort(encoder.encode(coords))
        position = torch.searchsorted(keys, queries).clamp(max=len(keys) - 1)
        torch.where(keys[position] == queries, order[position], -1)

    return {"queries": queries.numel(), "hash_table_s": timed(hashed, repeats),
            "sort_searchsorted_s": timed(sorted_search, repeats)}


def _spconv_cpu_backward(spconv_ops) -> None:
    """Let spconv 2.3's backward run on CPU tensors.

    Its backward asks ``torch.cuda.current_stream()`` for a stream id even for CPU tensors, which raises on a CPU
    build of torch; the CPU kernels ignore the id, so 0 is passed instead (the gradients then equal ours to
    float rounding, checked on a 5k-voxel scan).
    """
    from spconv.pytorch import cppcore

    cppcore.get_current_stream = lambda: 0
    spconv_ops.get_current_stream = lambda: 0


def spconv_layer(coords: torch.Tensor, dimension: int, channels: int, repeats: int) -> dict | None:
    try:
        import spconv.pytorch as spconv
        import spconv.pytorch.ops as spconv_ops
    except Exception:  # noqa: BLE001 - the extra is optional
        return None
    layer = {3: getattr(spconv, "SubMConv3d", None), 4: getattr(spconv, "SubMConv4d", None)}.get(dimension)
    if layer is None:
        return None
    _spconv_cpu_backward(spconv_ops)
    spatial = coords[:, 1:] - coords[:, 1:].min(0).values
    indices = torch.cat([coords[:, :1], spatial], 1).int()
    shape = (spatial.max(0).values + 1).tolist()
    conv = layer(channels, channels, 3, bias=False, indice_key="bench")
    features = torch.randn(len(coords), channels)

    def fresh(backward: bool) -> float:
        def call():
            if backward:
                f = features.clone().requires_grad_(True)
                conv(spconv.SparseConvTensor(f, indices, shape, 1)).features.sum().backward()
            else:
                with torch.no_grad():
                    conv(spconv.SparseConvTensor(features, indices, shape, 1))
        return timed(call, repeats)

    # A layer on a fresh tensor builds the index pairs. The output of a first layer carries them under the shared
    # indice_key, so the second layer called on it runs on cached pairs, as our forward does on a cached map.
    # (Timing two layers minus one measured the same thing but varied 2x between runs.)
    second = layer(channels, channels, 3, bias=False, indice_key="bench")

    def cached(backward: bool):
        with torch.set_grad_enabled(backward):
            first = conv(spconv.SparseConvTensor(features, indices, shape, 1))
        if not backward:
            def call():
                with torch.no_grad():
                    second(first)
            return call
        leaf = first.replace_feature(first.features.detach().requires_grad_(True))  # backward of `second` only
        return lambda: second(leaf).features.sum().backward()

    calls = {"forward": cached(False), "forward_backward": cached(True)}
    result = {"forward_s": fresh(False), "forward_backward_s": fresh(True),
              "forward_cached_s": timed(calls["forward"], repeats),
              "forward_backward_cached_s": timed(calls["forward_backward"], repeats)}
    return result, calls


def engine_rows(repeats: int = 5, quick: bool = False) -> Iterator[dict]:
    """Measure every case of the module docstring; yield one result row per case as it finishes.

    Args:
        repeats: timed calls per measurement (the median is kept).
        quick: one tenth of every N (a smoke run).
    Returns:
        rows ``{"case", "n", "pairs", "kernel_map_s", "forward_s", "forward_backward_s", "gflops",
        "torch_mm_gflops", ...}`` (seconds), with ``"lookup"`` for D = 3 and 6 and ``"spconv"`` plus the
        ``..._ratio_vs_spconv`` entries where spconv imports.
    """
    g = torch.Generator().manual_seed(0)
    scale = 0.1 if quick else 1.0
    cases = [
        ("D=3 N=100k cube3 C=32", lambda n: scan_like(n, g), 100_000, KernelRegion.cube(3, 3), 32),
        ("D=3 N=100k cube3 C=64", lambda n: scan_like(n, g), 100_000, KernelRegion.cube(3, 3), 64),
        ("D=4 N=50k cube3 C=32", lambda n: manifold_like(n, 4, 2, g), 50_000, KernelRegion.cube(4, 3), 32),
        ("D=6 N=20k cube3 C=32", lambda n: manifold_like(n, 6, 3, g, extent=64), 20_000, KernelRegion.cube(6, 3), 32),
        ("D=32 N=10k cross3 C=32", lambda n: uniform(n, 32, g), 10_000, KernelRegion.cross(32, 3), 32),
        ("D=32 N=100k cross3 C=32", lambda n: uniform(n, 32, g), 100_000, KernelRegion.cross(32, 3), 32),
    ]
    for name, make, n, region, channels in cases:
        coords = make(int(n * scale))
        numbers, our_calls = ours(coords, region, channels, repeats)
        row = {"case": name, "n": len(coords), **numbers}
        if region.dimension in (3, 6):
            row["lookup"] = lookup_strategies(coords, region, repeats)
        measured = spconv_layer(coords, region.dimension, channels, repeats)
        if measured is not None:
            ref, their_calls = measured
            row["spconv"] = ref
            # Cached-map ratios from back-to-back calls (interleaved_ratio); the ratios with the map / index
            # build are of medians timed apart and carry the machine's drift.
            row["forward_ratio_vs_spconv"] = interleaved_ratio(our_calls["forward"], their_calls["forward"],
                                                               repeats)
            row["forward_with_map_ratio_vs_spconv"] = (row["kernel_map_s"] + row["forward_s"]) / ref["forward_s"]
            row["forward_backward_ratio_vs_spconv"] = interleaved_ratio(
                our_calls["forward_backward"], their_calls["forward_backward"], repeats)
            row["forward_backward_with_map_ratio_vs_spconv"] = (
                (row["kernel_map_s"] + row["forward_backward_s"]) / ref["forward_backward_s"])
        yield row

"""Independent references for the engine tests: brute-force neighbour search and naive sparse convolution."""

from __future__ import annotations

import itertools

import torch
from torch import Tensor


def random_coordinates(n: int, dimension: int, extent: int, batch_size: int = 1, seed: int = 0,
                       low: int = 0) -> Tensor:
    """Up to n unique int64 rows [M, 1 + D]: batch index in [0, B), spatial in [low, low + extent)."""
    g = torch.Generator().manual_seed(seed)
    spatial = torch.randint(low, low + extent, (n, dimension), generator=g)
    batch = torch.randint(0, batch_size, (n, 1), generator=g)
    rows = sorted(set(map(tuple, torch.cat([batch, spatial], 1).tolist())))
    return torch.tensor(rows, dtype=torch.int64).reshape(-1, dimension + 1)


def brute_force_pairs(in_coords: Tensor, out_coords: Tensor, offsets: Tensor, scale: int) -> list[set]:
    """For every offset k: the set of (in_row, out_row) with in = out + offset_k * scale (batch column equal)."""
    where = {tuple(r): i for i, r in enumerate(in_coords.tolist())}
    result = []
    for o in offsets.tolist():
        pairs = set()
        for j, u in enumerate(out_coords.tolist()):
            v = (u[0],) + tuple(a + b * scale for a, b in zip(u[1:], o, strict=False))
            if v in where:
                pairs.add((where[v], j))
        result.append(pairs)
    return result


def naive_conv(features: Tensor, in_coords: Tensor, out_coords: Tensor, weight: Tensor, offsets: Tensor,
               scale: int) -> Tensor:
    """y_u = sum_k W_k x_{u + o_k * scale}, by explicit loops over outputs and offsets."""
    pairs = brute_force_pairs(in_coords, out_coords, offsets, scale)
    out = features.new_zeros(out_coords.shape[0], weight.shape[2])
    for k, ps in enumerate(pairs):
        for i, j in ps:
            out[j] += features[i] @ weight[k]
    return out


def dense_weight(weight: Tensor, offsets: Tensor, size: int, transposed: bool = False) -> Tensor:
    """[K, C_in, C_out] sparse weight -> dense conv weight [C_out, C_in, size...] (or [C_in, C_out, ...])."""
    dimension = offsets.shape[1]
    lo = -(size // 2) if size % 2 else 0
    shape = (weight.shape[2], weight.shape[1]) if not transposed else (weight.shape[1], weight.shape[2])
    dense = weight.new_zeros(*shape, *([size] * dimension))
    for k, o in enumerate(offsets.tolist()):
        index = tuple(a - lo for a in o)
        dense[(slice(None), slice(None)) + index] = weight[k].t() if not transposed else weight[k]
    return dense


def all_offsets(dimension: int, size: int) -> list[tuple[int, ...]]:
    axis = range(-(size // 2), size // 2 + 1) if size % 2 else range(size)
    return list(itertools.product(axis, repeat=dimension))

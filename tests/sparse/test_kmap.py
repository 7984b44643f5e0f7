from __future__ import annotations

import importlib

import pytest
import torch

import hdcore.sparse.keys as keys
from hdcore.sparse.cache import strided_coordinates
from hdcore.sparse.kernels import KernelRegion
from hdcore.sparse.keys import unique_coordinates
from hdcore.sparse.kmap import build_kernel_map

from .reference import brute_force_pairs, random_coordinates


def _pairs(kmap, k):
    i, o = kmap.pairs(k)
    return set(zip(i.tolist(), o.tolist(), strict=False))


CASES = [
    (KernelRegion.cube(4, 3), 300, 4),
    (KernelRegion.cube(6, 3), 300, 3),
    (KernelRegion.cube(4, 2), 300, 4),
    (KernelRegion.cross(16, 3), 300, 2),
    (KernelRegion.cross(32, 3), 300, 2),
    (KernelRegion.cross(32, 3, dilation=2), 300, 3),
    (KernelRegion.cube(4, 3, dilation=2), 300, 5),
]


class TestBuildKernelMap:
    @pytest.mark.parametrize("region,n,extent", CASES)
    def test_submanifold_matches_brute_force(self, region, n, extent):
        coords = random_coordinates(n, region.dimension, extent, batch_size=2, seed=region.volume)
        kmap = build_kernel_map(coords, coords, region, 1, same_coordinates=True)
        expected = brute_force_pairs(coords, coords, region.offsets(), region.dilation)
        for k in range(region.volume):
            assert _pairs(kmap, k) == expected[k]

    @pytest.mark.parametrize("region,n,extent", CASES[:5])
    def test_strided_matches_brute_force(self, region, n, extent):
        # Input at tensor stride 2, output at stride 4: offsets are scaled by the input stride.
        coords = unique_coordinates(strided_coordinates(random_coordinates(n, region.dimension, 4 * extent, seed=7), 2))[0]
        out = unique_coordinates(strided_coordinates(coords, 4))[0]
        kmap = build_kernel_map(coords, out, region, 2)
        expected = brute_force_pairs(coords, out, region.offsets(), 2 * region.dilation)
        for k in range(region.volume):
            assert _pairs(kmap, k) == expected[k]

    @pytest.mark.parametrize("region", [KernelRegion.cube(4, 1), KernelRegion.cross(16, 1)])
    def test_one_offset_maps_match_brute_force(self, region):
        # Submanifold: the identity (built without a hash); strided: every fine row to its coarse row.
        coords = random_coordinates(200, region.dimension, 4, batch_size=2, seed=3)
        kmap = build_kernel_map(coords, coords, region, 1, same_coordinates=True)
        assert _pairs(kmap, 0) == brute_force_pairs(coords, coords, region.offsets(), 1)[0]
        assert kmap.identity == (True,) and (kmap.num_in, kmap.num_out) == (len(coords), len(coords))
        fine = unique_coordinates(strided_coordinates(coords, 2))[0]
        coarse = unique_coordinates(strided_coordinates(fine, 4))[0]
        strided = build_kernel_map(fine, coarse, region, 2)
        assert _pairs(strided, 0) == brute_force_pairs(fine, coarse, region.offsets(), 2)[0]
        assert strided.identity == (False,)

    def test_batch_items_never_pair(self):
        coords = random_coordinates(400, 3, 3, batch_size=3, seed=1)
        kmap = build_kernel_map(coords, coords, KernelRegion.cube(3, 3), 1, same_coordinates=True)
        assert (coords[kmap.in_index, 0] == coords[kmap.out_index, 0]).all()

    def test_forced_collisions_d32(self, monkeypatch):
        monkeypatch.setattr(keys, "hash_multipliers", lambda columns, device="cpu": torch.ones(columns, dtype=torch.int64))
        region = KernelRegion.cross(32, 3)
        base = random_coordinates(60, 32, 5, seed=9)
        g = torch.Generator().manual_seed(10)
        steps = region.offsets()[torch.randint(0, region.volume, (180,), generator=g)]
        neighbours = base.repeat(3, 1)
        neighbours[:, 1:] += steps
        coords = unique_coordinates(torch.cat([base, neighbours]))[0]
        assert not keys.KeyEncoder.for_coordinates(coords).exact
        kmap = build_kernel_map(coords, coords, region, 1, same_coordinates=True)
        expected = brute_force_pairs(coords, coords, region.offsets(), 1)
        for k in range(region.volume):
            assert _pairs(kmap, k) == expected[k]

    def test_transpose_swaps(self):
        coords = random_coordinates(100, 3, 6)
        out = unique_coordinates(strided_coordinates(coords, 2))[0]
        kmap = build_kernel_map(coords, out, KernelRegion.cube(3, 2), 1)
        t = kmap.transpose()
        assert t.num_in == kmap.num_out and t.num_out == kmap.num_in
        torch.testing.assert_close(t.in_index, kmap.out_index)

    def test_transpose_is_built_once(self):
        coords = random_coordinates(100, 3, 6)
        kmap = build_kernel_map(coords, coords, KernelRegion.cube(3, 3), 1, same_coordinates=True)
        assert kmap.transpose() is kmap.transpose()
        assert kmap.transpose().transpose() is kmap

    @pytest.mark.parametrize("rows_per_point", [1, 4])
    def test_reductions_list_every_real_pair_once_sorted_by_output(self, monkeypatch, rows_per_point):
        kmap_module = importlib.import_module("hdcore.sparse.kmap")

        monkeypatch.setattr(kmap_module, "_GROUP_ROWS_PER_POINT", rows_per_point)
        coords = random_coordinates(400, 4, 7, seed=2)  # alone and padded buckets both occur
        kmap = build_kernel_map(coords, coords, KernelRegion.cube(4, 3), 1, same_coordinates=True)
        assert any(b.padding.numel() for b in kmap.buckets)
        seen = []
        assert kmap.reductions[0].first == 0 and kmap.reductions[-1].stop == len(kmap.buckets)
        for group, following in zip(kmap.reductions, kmap.reductions[1:] + (None,), strict=False):
            members = kmap.buckets[group.first:group.stop]
            assert following is None or following.first == group.stop
            slot_in = torch.cat([b.in_rows for b in members])
            slot_out = torch.cat([b.out_rows for b in members])
            assert group.slots == slot_out.numel()
            padding, base = [], 0
            for b in members:
                padding += (b.padding + base).tolist()
                base += b.out_rows.numel()
            assert not set(padding) & set(group.order.tolist())
            rows = slot_out[group.order]
            assert (rows[1:] >= rows[:-1]).all()
            counts = torch.bincount(rows, minlength=kmap.num_out)
            torch.testing.assert_close(group.starts, torch.cumsum(counts, 0) - counts)
            seen += list(zip(slot_in[group.order].tolist(), rows.tolist(), strict=False))
        real = [(int(i), int(o)) for k in range(kmap.volume) if not kmap.identity[k] for i, o in zip(*kmap.pairs(k), strict=False)]
        assert sorted(seen) == sorted(real)
        for group in kmap.reductions:
            members = kmap.buckets[group.first:group.stop]
            assert torch.equal(group.in_rows, torch.cat([b.in_rows for b in members]))
            assert torch.equal(group.offsets, torch.cat([b.offsets for b in members]))

    @pytest.mark.parametrize("seed", [3, 4])
    def test_padded_buckets_keep_pair_counts_close(self, seed):
        # A padded bmm wastes the rows between a slab's pair count and the bucket's height: counts stay within
        # 1/2 of the height, and within 1/8 of it from _TIGHT_ROWS rows (where a GEMM call costs less than that).
        # A thin 2-D slab of a 4-D grid beside a sparse cloud: in-plane offsets have many pairs, the rest few.
        kmap_module = importlib.import_module("hdcore.sparse.kmap")
        g = torch.Generator().manual_seed(seed)
        plane = torch.cartesian_prod(torch.arange(40), torch.arange(40))
        thickness = torch.randint(0, 3, (len(plane), 2), generator=g) * (torch.rand(len(plane), 1, generator=g) < 0.5)
        slab = torch.cat([torch.zeros(len(plane), 1, dtype=torch.int64), plane, thickness], 1)
        sparse = random_coordinates(300, 4, 30, seed=seed)
        sparse[:, 1:] += 60
        coords, _, _ = unique_coordinates(torch.cat([slab, sparse]))
        kmap = build_kernel_map(coords, coords, KernelRegion.cube(4, 3), 1, same_coordinates=True)
        heights = []
        for b in kmap.buckets:
            counts = [hi - lo for lo, hi in (kmap.bounds[k:k + 2] for k in b.offsets.tolist())]
            assert max(counts) == b.rows and sum(counts) == b.in_rows.numel() - b.padding.numel()
            slack = b.rows // 2 if b.rows < kmap_module._TIGHT_ROWS else b.rows // 8
            assert min(counts) >= b.rows - slack
            heights.append(b.rows)
        assert min(heights) < kmap_module._TIGHT_ROWS <= max(heights)

    def test_empty_and_single(self):
        region = KernelRegion.cube(3, 3)
        empty = torch.zeros(0, 4, dtype=torch.int64)
        assert build_kernel_map(empty, empty, region, 1, same_coordinates=True).num_pairs == 0
        single = torch.tensor([[0, 5, 5, 5]])
        kmap = build_kernel_map(single, single, region, 1, same_coordinates=True)
        assert kmap.num_pairs == 1 and kmap.identity[region.volume // 2]


class TestSplitCubePairs:
    """The A/B axis-split construction of cube maps against brute force, on sparse and dense sets."""

    @pytest.mark.parametrize("dimension,size,dilation,extent", [
        (4, 3, 1, 4), (6, 3, 1, 3), (6, 3, 1, 12), (5, 3, 2, 5), (4, 2, 1, 4), (2, 5, 1, 7), (3, 3, 1, 5),
    ])
    def test_matches_brute_force(self, dimension, size, dilation, extent):
        from hdcore.sparse.kmap import _split_cube_pairs

        region = KernelRegion.cube(dimension, size, dilation)
        coords = random_coordinates(250, dimension, extent, batch_size=2, seed=dimension * size + extent)
        out = unique_coordinates(strided_coordinates(coords, 2))[0] if size == 2 else coords
        pairs_in, pairs_out, k = _split_cube_pairs(coords, out, region, force=True)
        expected = brute_force_pairs(coords, out, region.offsets(), dilation)
        got = [set() for _ in range(region.volume)]
        for i, o, kk in zip(pairs_in.tolist(), pairs_out.tolist(), k.tolist(), strict=False):
            got[kk].add((i, o))
        assert got == expected

    def test_sparse_6d_uses_split_path_and_matches_direct(self, monkeypatch):
        import hdcore.sparse.kmap as kmap_module

        region = KernelRegion.cube(6, 3)
        # Correspondence-like: x on a grid, x' = x + small noise, plus outliers: sparse in 6-D.
        g = torch.Generator().manual_seed(3)
        x = torch.randint(0, 30, (800, 3), generator=g)
        x_prime = x + torch.randint(-1, 2, (800, 3), generator=g)
        outliers = torch.randint(0, 30, (400, 6), generator=g)
        rows = torch.cat([torch.cat([x, x_prime], 1), outliers])
        coords = unique_coordinates(torch.cat([torch.zeros(len(rows), 1, dtype=torch.int64), rows], 1))[0]
        calls = []
        real = kmap_module._split_cube_pairs
        monkeypatch.setattr(kmap_module, "_split_cube_pairs", lambda *a: calls.append(1) or real(*a))
        split_map = build_kernel_map(coords, coords, region, 1, same_coordinates=True)
        assert calls and split_map.num_pairs > len(coords)
        monkeypatch.setattr(kmap_module, "_split_cube_pairs", lambda *a: None)
        direct_map = build_kernel_map(coords, coords, region, 1, same_coordinates=True)
        for k in range(region.volume):
            assert _pairs(split_map, k) == _pairs(direct_map, k)

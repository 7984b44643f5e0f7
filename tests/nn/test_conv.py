from __future__ import annotations

import importlib

import pytest
import torch
import torch.nn.functional as TF
from hypothesis import given, settings
from hypothesis import strategies as st

from hdcore.nn import Conv, ConvTranspose
from hdcore.nn import functional as F
from hdcore.sparse import KernelRegion, SparseTensor, collate, split

from ..conftest import assert_close
from ..sparse.reference import dense_weight, naive_conv, random_coordinates

DENSE = {2: (TF.conv2d, TF.conv_transpose2d), 3: (TF.conv3d, TF.conv_transpose3d)}


def _sparse(coords, channels, dtype=torch.float64, device="cpu", seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(coords.shape[0], channels, generator=g, dtype=dtype)
    return SparseTensor(feats.to(device), coords.to(device))


def _dense(x: SparseTensor, extent: int) -> torch.Tensor:
    d = x.dimension
    grid = x.features.new_zeros(1, x.features.shape[1], *([extent] * d))
    index = (0, slice(None)) + tuple(x.coordinates[:, 1 + j] // x.stride for j in range(d))
    grid[index] = x.features.t()
    return grid


def _at(grid: torch.Tensor, coords: torch.Tensor, stride: int) -> torch.Tensor:
    d = coords.shape[1] - 1
    return grid[(0, slice(None)) + tuple(coords[:, 1 + j] // stride for j in range(d))].t()


class TestConvMatchesDense:
    @pytest.mark.parametrize("dimension", [2, 3])
    @pytest.mark.parametrize("size,dilation", [(3, 1), (5, 1), (3, 2)])
    @pytest.mark.parametrize("c_in,c_out", [(1, 1), (3, 5), (8, 4)])
    def test_submanifold_matches_masked_dense(self, device, dimension, size, dilation, c_in, c_out):
        extent = 9
        coords = random_coordinates(60 if dimension == 2 else 150, dimension, extent, seed=size + c_in)
        x = _sparse(coords, c_in, device=device)
        region = KernelRegion.cube(dimension, size, dilation)
        weight = torch.randn(region.volume, c_in, c_out, dtype=torch.float64, device=device)
        y = F.conv(x, weight, region)
        conv = DENSE[dimension][0]
        ref = conv(_dense(x, extent), dense_weight(weight, region.offsets(), size), padding=dilation * (size // 2),
                   dilation=dilation)
        assert_close(y.features, _at(ref, coords.to(device), 1))
        assert y.coordinates is x.coordinates

    @pytest.mark.parametrize("dimension", [2, 3])
    @pytest.mark.parametrize("size", [2, 3])
    def test_strided_matches_dense(self, device, dimension, size):
        extent = 12
        coords = random_coordinates(50 if dimension == 2 else 200, dimension, extent, seed=size)
        x = _sparse(coords, 3, device=device)
        region = KernelRegion.cube(dimension, size)
        weight = torch.randn(region.volume, 3, 4, dtype=torch.float64, device=device)
        y = F.conv(x, weight, region, stride=2)
        ref = DENSE[dimension][0](_dense(x, extent), dense_weight(weight, region.offsets(), size), stride=2,
                                  padding=size // 2 if size % 2 else 0)
        assert y.stride == 2
        assert ((y.coordinates[:, 1:] % 2) == 0).all()
        assert_close(y.features, _at(ref, y.coordinates, 2))

    @pytest.mark.parametrize("dimension", [2, 3])
    def test_transposed_matches_dense(self, device, dimension):
        extent = 12
        coords = random_coordinates(50 if dimension == 2 else 200, dimension, extent, seed=3)
        x = _sparse(coords, 2, device=device)
        region = KernelRegion.cube(dimension, 2)
        down = F.conv(x, torch.randn(region.volume, 2, 3, dtype=torch.float64, device=device), region, stride=2)
        weight = torch.randn(region.volume, 3, 4, dtype=torch.float64, device=device)
        up = F.conv_transpose(down, weight, region, stride=2)
        ref = DENSE[dimension][1](_dense(down, extent // 2), dense_weight(weight, region.offsets(), 2, transposed=True),
                                  stride=2)
        assert up.coordinates is x.coordinates and up.stride == 1
        assert_close(up.features, _at(ref, coords.to(device), 1))


    @pytest.mark.parametrize("chunk_rows,rows_per_point", [(16384, 4), (500, 1), (1 << 30, 4)])
    def test_large_offsets_match_dense_with_gradients(self, device, monkeypatch, chunk_rows, rows_per_point):
        # ~5.6k of 24^3 voxels: offsets with > 2048 pairs run alone (the path dense 3-D scans take) and the rest share
        # one padded bmm; the forward and both gradients must equal dense conv3d's autograd. The second case gathers
        # in many row chunks and sums the products in many reduction groups; the third gathers every group at once
        # (the path of small maps).
        conv_module = importlib.import_module("hdcore.nn.functional.conv")  # the package re-exports conv()
        kmap_module = importlib.import_module("hdcore.sparse.kmap")

        monkeypatch.setattr(conv_module, "_CHUNK_ROWS", chunk_rows)
        monkeypatch.setattr(kmap_module, "_GROUP_ROWS_PER_POINT", rows_per_point)
        extent, c_in, c_out = 24, 3, 2
        coords = random_coordinates(7000, 3, extent, seed=11)
        x = _sparse(coords, c_in, device=device)
        region = KernelRegion.cube(3, 3)
        kmap = x.cache.kernel_map(1, 1, region)
        alone = [b.offsets.numel() == 1 and b.padding.numel() == 0 for b in kmap.buckets]
        assert any(alone) and not all(alone)
        weight = torch.randn(region.volume, c_in, c_out, dtype=torch.float64, device=device, requires_grad=True)
        feats = x.features.clone().requires_grad_(True)
        y = F.conv(SparseTensor(feats, x.coordinates, cache=x.cache), weight, region)
        upstream = torch.randn_like(y.features)
        (y.features * upstream).sum().backward()

        dense_in = _dense(x, extent).requires_grad_(True)
        dense_w = dense_weight(weight.detach(), region.offsets(), 3).requires_grad_(True)
        ref = TF.conv3d(dense_in, dense_w, padding=1)
        mask = torch.zeros_like(ref)
        mask[(0, slice(None)) + tuple(coords[:, 1 + j].to(device) for j in range(3))] = upstream.t()
        (ref * mask).sum().backward()
        assert_close(y.features, _at(ref, coords.to(device), 1))
        assert_close(feats.grad, _at(dense_in.grad, coords.to(device), 1))
        assert_close(dense_weight(weight.grad, region.offsets(), 3), dense_w.grad)
        assert (len(kmap.reductions) > 2) == (rows_per_point == 1)

    def test_reused_scratch_leaves_earlier_outputs_intact(self, device):
        # Products live in a per-thread buffer reused by every call; outputs must not alias it.
        coords = random_coordinates(300, 3, 10, seed=5)
        region = KernelRegion.cube(3, 3)
        small, large = _sparse(coords, 2, device=device), _sparse(coords, 7, device=device, seed=1)
        w_small = torch.randn(region.volume, 2, 3, dtype=torch.float64, device=device)
        w_large = torch.randn(region.volume, 7, 9, dtype=torch.float64, device=device)
        first = F.conv(small, w_small, region).features.clone()
        kept = F.conv(small, w_small, region).features
        F.conv(large, w_large, region)
        assert_close(kept, first)
        assert_close(F.conv(small, w_small, region).features, first)


HIGH_D = [
    (4, KernelRegion.cube(4, 3), 4),
    (6, KernelRegion.cube(6, 3), 3),
    (16, KernelRegion.cross(16, 3), 2),
    (32, KernelRegion.cross(32, 3), 2),
    (32, KernelRegion.cross(32, 5, dilation=2), 3),
]


class TestConvMatchesBruteForce:
    @pytest.mark.parametrize("dimension,region,extent", HIGH_D)
    @pytest.mark.parametrize("channels", [(1, 2), (4, 3)])
    def test_submanifold(self, dimension, region, extent, channels):
        coords = random_coordinates(200, dimension, extent, batch_size=2, seed=dimension)
        x = _sparse(coords, channels[0])
        weight = torch.randn(region.volume, *channels, dtype=torch.float64)
        y = F.conv(x, weight, region)
        assert_close(y.features, naive_conv(x.features, coords, coords, weight, region.offsets(), region.dilation))

    @staticmethod
    def _strided(n, dimension, region, extent, seed):
        """A random input [n, 2 channels], weights [K, 2, 3] and its stride-2 convolution."""
        coords = random_coordinates(n, dimension, 2 * extent, seed=seed)
        x = _sparse(coords, 2)
        weight = torch.randn(region.volume, 2, 3, dtype=torch.float64)
        return coords, x, weight, F.conv(x, weight, region, stride=2)

    @pytest.mark.parametrize("dimension,region,extent", HIGH_D[:4])
    def test_strided(self, dimension, region, extent):
        coords, x, weight, y = self._strided(200, dimension, region, extent, seed=dimension + 1)
        assert_close(y.features, naive_conv(x.features, coords, y.coordinates, weight, region.offsets(), 1))

    @pytest.mark.parametrize("dimension,region,extent", HIGH_D[:4])
    def test_transposed_is_adjoint_of_strided(self, dimension, region, extent):
        # <conv(x; W), z> == <x, conv_transpose(z; W^T)> when conv_transpose uses the transposed weights.
        _, x, weight, y = self._strided(150, dimension, region, extent, seed=dimension + 2)
        z = y.replace(torch.randn_like(y.features))
        back = F.conv_transpose(z, weight.transpose(1, 2), region, stride=2)
        torch.testing.assert_close((y.features * z.features).sum(), (x.features * back.features).sum())

    @settings(max_examples=25, deadline=None)
    @given(dimension=st.integers(1, 7), size=st.sampled_from([2, 3]), cross=st.booleans(),
           n=st.integers(1, 60), extent=st.integers(2, 6), seed=st.integers(0, 1000), stride=st.sampled_from([1, 2]))
    def test_hypothesis_cases(self, dimension, size, cross, n, extent, seed, stride):
        region = KernelRegion("cross" if cross else "cube", dimension, size)
        coords = random_coordinates(n, dimension, extent, batch_size=2, seed=seed)
        x = _sparse(coords, 2, seed=seed)
        weight = torch.randn(region.volume, 2, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
        y = F.conv(x, weight, region, stride=stride)
        assert_close(y.features, naive_conv(x.features, coords, y.coordinates, weight, region.offsets(), 1))


class TestConvProperties:
    @pytest.mark.parametrize("stride", [1, 2])
    @pytest.mark.parametrize("region", [KernelRegion.cube(3, 3), KernelRegion.cross(8, 3)])
    def test_gradcheck(self, stride, region):
        coords = random_coordinates(30, region.dimension, 3, batch_size=2)
        x = _sparse(coords, 2)
        weight = torch.randn(region.volume, 2, 3, dtype=torch.float64, requires_grad=True)
        features = x.features.clone().requires_grad_(True)
        def fn(f, w):
            return F.conv(SparseTensor(f, x.coordinates, cache=x.cache), w, region, stride=stride).features
        assert torch.autograd.gradcheck(fn, (features, weight))

    def test_gradcheck_transposed(self):
        region = KernelRegion.cube(3, 2)
        x = _sparse(random_coordinates(30, 3, 4), 2)
        down = F.conv(x, torch.randn(region.volume, 2, 2, dtype=torch.float64), region, stride=2)
        weight = torch.randn(region.volume, 2, 3, dtype=torch.float64, requires_grad=True)
        features = down.features.detach().clone().requires_grad_(True)
        def fn(f, w):
            return F.conv_transpose(down.replace(f), w, region, stride=2).features
        assert torch.autograd.gradcheck(fn, (features, weight))

    def test_batch_items_do_not_interact(self):
        a = random_coordinates(80, 4, 4, seed=1)[:, 1:]
        b = random_coordinates(80, 4, 4, seed=2)[:, 1:]
        fa, fb = torch.randn(len(a), 3, dtype=torch.float64), torch.randn(len(b), 3, dtype=torch.float64)
        conv = Conv(3, 5, 3, dimension=4).double()
        both = split(collate([a, b], [fa, fb]), conv(collate([a, b], [fa, fb])).features)
        alone = conv(collate([a], [fa])).features
        assert_close(both[0], alone)

    def test_kernel_map_is_cached_and_reused(self):
        x = _sparse(random_coordinates(100, 3, 5), 2)
        conv = Conv(2, 2, 3, dimension=3).double()
        conv(conv(x))
        assert len(x.cache.kernel_maps) == 1

    def test_empty_and_single_point(self):
        conv = Conv(2, 3, 3, dimension=5)
        empty = SparseTensor(torch.zeros(0, 2), torch.zeros(0, 6, dtype=torch.int64))
        assert conv(empty).features.shape == (0, 3)
        single = SparseTensor(torch.ones(1, 2), torch.tensor([[0, 1, 2, 3, 4, 5]]))
        y = conv(single)
        assert_close(y.features, torch.ones(1, 2) @ conv.weight[conv.region.volume // 2] + conv.bias)

    def test_1x1_is_matmul(self):
        x = _sparse(random_coordinates(50, 6, 4), 3)
        conv = Conv(3, 4, 1, dimension=6, bias=False).double()
        assert_close(conv(x).features, x.features @ conv.weight[0])

    def test_wrong_weight_shape(self):
        x = _sparse(random_coordinates(10, 3, 4), 3)
        with pytest.raises(ValueError, match="weight"):
            F.conv(x, torch.randn(27, 2, 4, dtype=torch.float64), KernelRegion.cube(3, 3))

    def test_wrong_dimension(self):
        x = _sparse(random_coordinates(10, 3, 4), 3)
        with pytest.raises(ValueError, match="region"):
            F.conv(x, torch.randn(9, 3, 4, dtype=torch.float64), KernelRegion.cube(2, 3))

    def test_transpose_needs_finer_set(self):
        x = _sparse(random_coordinates(10, 3, 4), 3)
        with pytest.raises(ValueError, match="stride"):
            ConvTranspose(3, 3, 2, dimension=3, stride=2).double()(x)


def test_scratch_allocated_in_inference_mode_serves_training():
    # The per-thread products buffer outlives the call that allocated it: one first allocated under
    # torch.inference_mode (the Predictor) must still be writable by a later autograd forward and backward.
    conv_module = importlib.import_module("hdcore.nn.functional.conv")
    conv_module._scratch.buffers.clear()
    coords = random_coordinates(200, 3, 8, seed=9)
    region = KernelRegion.cube(3, 3)
    x = _sparse(coords, 3, dtype=torch.float32)
    weight = torch.randn(region.volume, 3, 4, requires_grad=True)
    with torch.inference_mode():
        expected = F.conv(x, weight, region).features.clone()
    y = F.conv(x, weight, region)
    y.features.sum().backward()
    assert_close(y.features.detach(), expected)
    assert weight.grad is not None and torch.isfinite(weight.grad).all()

from __future__ import annotations

import pytest
import torch

from hdcore.nn import functional as F
from hdcore.sparse import SparseTensor

from ..conftest import assert_close
from ..sparse.reference import random_coordinates


def _naive_pool(x: SparseTensor, stride: int, mode: str):
    cells: dict[tuple, list[int]] = {}
    for i, row in enumerate(x.coordinates.tolist()):
        key = (row[0],) + tuple((a // (x.stride * stride)) * x.stride * stride for a in row[1:])
        cells.setdefault(key, []).append(i)
    out = {}
    for key, rows in cells.items():
        f = x.features[rows]
        out[key] = f.sum(0) if mode == "sum" else f.mean(0) if mode == "avg" else f.max(0).values
    return out


def _x(dimension=4, n=200, extent=6, batch_size=2, low=-3, channels=3, seed=0):
    coords = random_coordinates(n, dimension, extent, batch_size=batch_size, seed=seed, low=low)
    g = torch.Generator().manual_seed(seed)
    return SparseTensor(torch.randn(coords.shape[0], channels, generator=g, dtype=torch.float64), coords)


class TestPool:
    @pytest.mark.parametrize("mode", ["sum", "avg", "max"])
    @pytest.mark.parametrize("dimension,stride", [(2, 2), (4, 2), (6, 3), (32, 2)])
    def test_matches_naive_loop_with_negative_coordinates(self, mode, dimension, stride):
        x = _x(dimension=dimension)
        y = F.pool(x, stride, mode)
        expected = _naive_pool(x, stride, mode)
        assert y.stride == stride and len(y) == len(expected)
        for row, f in zip(y.coordinates.tolist(), y.features, strict=False):
            assert_close(f, expected[tuple(row)])

    def test_chained_pooling_equals_direct(self):
        x = _x(dimension=3, extent=16)
        twice = F.pool(F.pool(x, 2), 2)
        assert_close(twice.features, F.pool(x, 4).features)
        assert twice.coordinates is F.pool(x, 4).coordinates

    @pytest.mark.parametrize("mode", ["sum", "avg", "max"])
    def test_gradcheck(self, mode):
        x = _x(dimension=3, n=40, extent=4)
        f = x.features.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda v: F.pool(x.replace(v), 2, mode).features, (f,))

    def test_invalid_mode(self):
        with pytest.raises(ValueError, match="mode"):
            F.pool(_x(), 2, "median")


class TestUnpool:
    def test_copies_coarse_rows_to_fine_rows(self):
        x = _x(dimension=5)
        coarse = F.pool(x, 2)
        back = F.unpool(coarse.replace(torch.arange(len(coarse), dtype=torch.float64)[:, None]), 2)
        assert back.coordinates is x.coordinates
        floored = x.coordinates.clone()
        floored[:, 1:] = (floored[:, 1:] // 2) * 2
        assert (coarse.coordinates[back.features[:, 0].long()] == floored).all()

    def test_is_adjoint_of_sum_pool(self):
        x = _x(dimension=4)
        coarse = F.pool(x, 2)
        z = torch.randn_like(coarse.features)
        torch.testing.assert_close((coarse.features * z).sum(), (x.features * F.unpool(coarse.replace(z), 2).features).sum())

    def test_gradcheck(self):
        x = _x(dimension=3, n=40, extent=4)
        coarse = F.pool(x, 2)
        f = coarse.features.detach().clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda v: F.unpool(coarse.replace(v), 2).features, (f,))


class TestGlobalPool:
    @pytest.mark.parametrize("mode", ["sum", "avg", "max"])
    def test_per_item(self, mode):
        x = _x(batch_size=3)
        y = F.global_pool(x, mode)
        for b in range(3):
            f = x.features[x.batch_index == b]
            expected = f.sum(0) if mode == "sum" else f.mean(0) if mode == "avg" else f.max(0).values
            assert_close(y[b], expected)

    def test_gradcheck(self):
        x = _x(n=30)
        f = x.features.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda v: F.global_pool(x.replace(v), "avg"), (f,))

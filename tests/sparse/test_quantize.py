from __future__ import annotations

import math

import pytest
import torch

from hdcore.sparse import SparseTensor, voxelize


class TestVoxelize:
    @pytest.mark.parametrize("dimension", [3, 6, 32])
    def test_duplicates_merge_and_map_back(self, dimension):
        g = torch.Generator().manual_seed(0)
        points = torch.rand(300, dimension, generator=g, dtype=torch.float64) * 2 - 1
        points = torch.cat([points, points[:50] + 1e-6])  # duplicates in the same voxel: normal input
        v = voxelize(points, 0.25)
        expected = torch.floor(points / 0.25).long()
        torch.testing.assert_close(v.coordinates[v.inverse][:, 1:], expected)
        assert len(set(map(tuple, v.coordinates.tolist()))) == v.coordinates.shape[0]
        assert int(v.counts.sum()) == points.shape[0]
        torch.testing.assert_close(v.coordinates[:, 1:], expected[v.first_index])

    def test_average(self):
        points = torch.tensor([[0.1, 0.1], [0.2, 0.2], [1.5, 1.5]])
        v = voxelize(points, 1.0)
        avg = v.average(torch.tensor([[1.0], [3.0], [5.0]]))
        assert sorted(avg[:, 0].tolist()) == [2.0, 5.0]

    def test_batch_index_keeps_items_apart(self):
        points = torch.zeros(2, 3)
        v = voxelize(points, 1.0, batch_index=torch.tensor([0, 1]))
        assert v.coordinates.shape[0] == 2

    @pytest.mark.parametrize("voxel_size", [0.0, -1.0, math.nan, math.inf])
    def test_bad_voxel_size(self, voxel_size):
        with pytest.raises(ValueError, match="voxel_size"):
            voxelize(torch.zeros(3, 3), voxel_size)

    def test_non_finite_points(self):
        with pytest.raises(ValueError, match="finite"):
            voxelize(torch.tensor([[0.0, math.nan]]), 1.0)

    def test_empty(self):
        v = voxelize(torch.zeros(0, 4), 1.0)
        assert v.coordinates.shape == (0, 5) and v.inverse.numel() == 0


class TestSparseTensor:
    def test_rejects_duplicate_rows(self):
        with pytest.raises(ValueError, match="unique"):
            SparseTensor(torch.zeros(2, 1), torch.tensor([[0, 1, 1], [0, 1, 1]]))

    def test_rejects_float_coordinates(self):
        with pytest.raises(ValueError, match="int64"):
            SparseTensor(torch.zeros(1, 1), torch.zeros(1, 3))

    def test_rejects_mismatched_rows(self):
        with pytest.raises(ValueError, match="features"):
            SparseTensor(torch.zeros(2, 1), torch.zeros(1, 3, dtype=torch.int64))

    def test_rejects_foreign_cache(self):
        a = SparseTensor(torch.zeros(1, 1), torch.zeros(1, 3, dtype=torch.int64))
        with pytest.raises(ValueError, match="cache"):
            SparseTensor(torch.zeros(1, 1), torch.ones(1, 3, dtype=torch.int64), cache=a.cache)

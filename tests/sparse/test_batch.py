from __future__ import annotations

import pytest
import torch

import hdcore.sparse.tensor as tensor_module
from hdcore.sparse import SparseTensor, batch_offsets, collate, split, unique_coordinates, voxelize


def voxelized_items(dimension: int, sizes: list[int], seed: int = 0) -> list[torch.Tensor]:
    """Spatial voxel coordinates [N_b, D] of random points, as inference feeds collate (duplicates merged)."""
    g = torch.Generator().manual_seed(seed)
    return [voxelize(torch.rand(n, dimension, generator=g, dtype=torch.float64) * 6, 1.0).coordinates[:, 1:]
            for n in sizes]


def split_reference(x: SparseTensor, values: torch.Tensor) -> list[torch.Tensor]:
    """Brute force: the rows of item b, in row order."""
    return [values[x.batch_index == b] for b in range(x.batch_size)]


class TestCollate:
    @pytest.mark.parametrize("dimension", [3, 6, 32])
    def test_rows_are_unique_and_match_the_checked_constructor(self, dimension):
        # collate skips the uniqueness pass: voxelized items give unique batched rows, the same tensor that the
        # checking constructor accepts.
        items = voxelized_items(dimension, [400, 0, 50, 400])
        feats = [torch.randn(len(c), 2, dtype=torch.float64) for c in items]
        x = collate(items, feats)
        assert unique_coordinates(x.coordinates)[0].shape[0] == len(x)
        checked = SparseTensor(x.features, x.coordinates, batch_size=len(items))
        assert checked.batch_size == x.batch_size == 4
        assert x.cache.item_rows == tuple(len(c) for c in items)
        torch.testing.assert_close(x.coordinates[:, 1:], torch.cat(items))
        torch.testing.assert_close(x.batch_index, torch.cat([torch.full((len(c),), b) for b, c in enumerate(items)]))

    def test_builds_the_cache_without_a_second_deduplication(self, monkeypatch):
        def forbidden(*args, **kwargs):
            raise AssertionError("collate de-duplicated rows that voxelize already made unique")

        monkeypatch.setattr(tensor_module, "unique_coordinates", forbidden)
        items = voxelized_items(6, [100, 80])
        x = collate(items, [torch.ones(len(c), 1) for c in items])
        assert len(x) == sum(len(c) for c in items) and x.cache.coordinates[1] is x.coordinates

    def test_mismatched_dimensions(self):
        with pytest.raises(ValueError, match="dimension"):
            collate([torch.zeros(1, 2, dtype=torch.int64), torch.zeros(1, 3, dtype=torch.int64)],
                    [torch.zeros(1, 1), torch.zeros(1, 1)])

    def test_features_rows_per_item(self):
        # Totals agree (3 = 3) but the items do not line up.
        with pytest.raises(ValueError, match=r"features\[0\]"):
            collate([torch.zeros(1, 2, dtype=torch.int64), torch.ones(2, 2, dtype=torch.int64)],
                    [torch.zeros(2, 1), torch.zeros(1, 1)])

    def test_no_items(self):
        with pytest.raises(ValueError, match="at least one"):
            collate([], [])


class TestSplit:
    def test_round_trip_with_empty_item(self):
        items = [torch.tensor([[0, 0], [1, 1]]), torch.zeros(0, 2, dtype=torch.int64), torch.tensor([[5, 5]])]
        feats = [torch.ones(2, 1), torch.zeros(0, 1), 2 * torch.ones(1, 1)]
        x = collate(items, feats)
        assert x.batch_size == 3
        parts = split(x)
        assert [p.shape[0] for p in parts] == [2, 0, 1]
        torch.testing.assert_close(parts[2], feats[2])

    @pytest.mark.parametrize("dimension", [3, 32])
    def test_matches_brute_force_on_derived_tensors(self, dimension):
        items = voxelized_items(dimension, [300, 10, 0, 200], seed=1)
        x = collate(items, [torch.randn(len(c), 3, dtype=torch.float64) for c in items])
        same_rows = x.replace(x.features[:, :2])  # e.g. a submanifold convolution: the recorded rows apply
        coarse_rows, _ = x.cache.coarsen(1, 2)  # a strided output: rows sorted by key, not recorded
        coarse = SparseTensor(torch.randn(len(coarse_rows), 2, dtype=torch.float64), coarse_rows, 2, x.cache)
        for t in (x, same_rows, coarse):
            values = torch.randn(len(t), 2, dtype=torch.float64)
            for got, want in zip(split(t, values), split_reference(t, values), strict=True):
                torch.testing.assert_close(got, want)
            torch.testing.assert_close(split(t), split_reference(t, t.features))

    def test_collate_output_splits_without_sorting(self, monkeypatch):
        items = voxelized_items(4, [50, 0, 30])
        x = collate(items, [torch.randn(len(c), 2) for c in items])

        def forbidden(*args, **kwargs):
            raise AssertionError("split re-sorted the rows collate grouped")

        monkeypatch.setattr(torch, "argsort", forbidden)
        parts = split(x)
        assert [len(p) for p in parts] == [len(c) for c in items]

    def test_rows_not_grouped_by_item(self):
        x = SparseTensor(torch.arange(4.0)[:, None], torch.tensor([[1, 0], [0, 0], [1, 1], [0, 5]]))
        parts = split(x)
        torch.testing.assert_close(parts[0], torch.tensor([[1.0], [3.0]]))
        torch.testing.assert_close(parts[1], torch.tensor([[0.0], [2.0]]))
        torch.testing.assert_close(batch_offsets(x), torch.tensor([0, 2, 4]))

    def test_batch_offsets_of_collate(self):
        items = [torch.tensor([[0, 0, 0], [1, 1, 1]]), torch.zeros(0, 3, dtype=torch.int64), torch.zeros(1, 3, dtype=torch.int64)]
        x = collate(items, [torch.zeros(2, 1), torch.zeros(0, 1), torch.zeros(1, 1)])
        torch.testing.assert_close(batch_offsets(x), torch.tensor([0, 2, 2, 3]))

    def test_wrong_row_count(self):
        x = collate([torch.zeros(1, 2, dtype=torch.int64)], [torch.zeros(1, 1)])
        with pytest.raises(ValueError, match="N = 1"):
            split(x, torch.zeros(2))

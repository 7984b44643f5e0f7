from __future__ import annotations

import pytest
import torch

import hdcore.sparse.keys as keys
from hdcore.sparse.keys import CoordinateHashTable, KeyEncoder, unique_coordinates

from .reference import random_coordinates


def _rows(coords: torch.Tensor) -> list[tuple]:
    return [tuple(r) for r in coords.tolist()]


class TestKeyEncoder:
    def test_packed_when_extent_fits(self):
        coords = random_coordinates(500, 6, 64)
        assert KeyEncoder.for_coordinates(coords).exact

    def test_hashed_for_d32_with_64_cells(self):
        coords = random_coordinates(500, 32, 64)
        assert not KeyEncoder.for_coordinates(coords).exact

    @pytest.mark.parametrize("dimension", [3, 32])
    def test_linear_in_offsets(self, dimension):
        coords = random_coordinates(200, dimension, 64, low=-32)
        offset = torch.zeros(1, dimension + 1, dtype=torch.int64)
        offset[0, 1:] = torch.arange(dimension) % 3 - 1
        enc = KeyEncoder.for_coordinates(coords, margin=torch.ones(dimension + 1, dtype=torch.int64))
        torch.testing.assert_close(enc.encode(coords + offset), enc.encode(coords) + enc.delta(offset))

    def test_packed_keys_distinct(self):
        coords = random_coordinates(2000, 4, 16, batch_size=3)
        enc = KeyEncoder.for_coordinates(coords)
        assert torch.unique(enc.encode(coords)).numel() == coords.shape[0]


class TestUniqueCoordinates:
    @pytest.mark.parametrize("dimension", [2, 6, 32])
    def test_matches_torch_unique(self, dimension):
        base = random_coordinates(300, dimension, 6)
        coords = torch.cat([base, base[:20], base[5:10]])
        coords = coords[torch.randperm(coords.shape[0], generator=torch.Generator().manual_seed(1))]
        unique, inverse, first = unique_coordinates(coords)
        assert sorted(_rows(unique)) == sorted(set(_rows(coords)))
        torch.testing.assert_close(unique[inverse], coords)
        torch.testing.assert_close(coords[first], unique)
        for m, f in enumerate(first.tolist()):
            assert (coords[:f] == unique[m]).all(1).sum() == 0  # first occurrence

    def test_empty(self):
        unique, inverse, first = unique_coordinates(torch.zeros(0, 5, dtype=torch.int64))
        assert unique.shape == (0, 5) and inverse.numel() == 0 and first.numel() == 0

    def test_forced_hash_collisions_stay_exact(self, monkeypatch):
        # All-ones multipliers make the hash the coordinate sum: thousands of distinct rows collide.
        monkeypatch.setattr(keys, "hash_multipliers", lambda columns, device="cpu": torch.ones(columns, dtype=torch.int64))
        coords = random_coordinates(400, 32, 64)
        coords = torch.cat([coords, coords[:37]])
        unique, inverse, _ = unique_coordinates(coords)
        assert unique.shape[0] == 400
        torch.testing.assert_close(unique[inverse], coords)


class TestCoordinateHashTable:
    @pytest.mark.parametrize("dimension", [3, 16, 32])
    def test_lookup_matches_dict(self, dimension):
        table_rows = random_coordinates(500, dimension, 5, batch_size=2, seed=2)
        queries = random_coordinates(500, dimension, 5, batch_size=2, seed=3)
        table = CoordinateHashTable(table_rows, KeyEncoder.for_coordinates(table_rows, queries))
        where = {r: i for i, r in enumerate(_rows(table_rows))}
        expected = torch.tensor([where.get(r, -1) for r in _rows(queries)])
        torch.testing.assert_close(table.lookup(queries), expected)

    def test_queries_outside_the_box_miss(self):
        rows = random_coordinates(50, 3, 4)
        table = CoordinateHashTable(rows, KeyEncoder.for_coordinates(rows))
        far = rows + torch.tensor([0, 100, 0, 0])
        assert (table.lookup(far) == -1).all()
        torch.testing.assert_close(table.lookup(rows), torch.arange(rows.shape[0]))

    def test_forced_collisions_lookup_exact(self, monkeypatch):
        monkeypatch.setattr(keys, "hash_multipliers", lambda columns, device="cpu": torch.ones(columns, dtype=torch.int64))
        rows = random_coordinates(300, 32, 5, seed=4)
        queries = torch.cat([rows, random_coordinates(300, 32, 5, seed=5)])
        encoder = KeyEncoder.for_coordinates(rows, queries)
        assert not encoder.exact
        table = CoordinateHashTable(rows, encoder)
        where = {r: i for i, r in enumerate(_rows(rows))}
        expected = torch.tensor([where.get(r, -1) for r in _rows(queries)])
        torch.testing.assert_close(table.lookup(queries), expected)

    @pytest.mark.parametrize("dimension", [3, 32])
    def test_a_row_whose_key_is_the_empty_marker_is_still_found(self, dimension, monkeypatch):
        # Probes read only slot keys, with a marker key for empty slots; a row whose key equals the marker (a
        # 2^-64 event for hashed keys) must switch the table to reading slot_item. One probe chain for all keys,
        # with the marker row first in it, so that every other lookup has to probe past that row's slot.
        monkeypatch.setattr(CoordinateHashTable, "_slot", lambda self, k: torch.zeros_like(k))
        rows = random_coordinates(40, dimension, 5, seed=6)
        queries = torch.cat([rows, random_coordinates(40, dimension, 5, seed=7)])
        encoder = KeyEncoder.for_coordinates(rows, queries)
        first = int(CoordinateHashTable(rows, encoder).slot_item[0])
        monkeypatch.setattr(keys, "_EMPTY_KEY", int(encoder.encode(rows[first:first + 1])[0]))
        table = CoordinateHashTable(rows, encoder)
        assert int(table.slot_item[0]) == first and not table._sentinel
        where = {r: i for i, r in enumerate(_rows(rows))}
        expected = torch.tensor([where.get(r, -1) for r in _rows(queries)])
        torch.testing.assert_close(table.lookup(queries), expected)

    def test_empty_table(self):
        rows = torch.zeros(0, 4, dtype=torch.int64)
        table = CoordinateHashTable(rows, KeyEncoder.for_coordinates(rows))
        assert (table.lookup(torch.zeros(3, 4, dtype=torch.int64)) == -1).all()

    def test_hashed_lookup_requires_rows(self):
        rows = random_coordinates(10, 32, 64)
        table = CoordinateHashTable(rows, KeyEncoder.for_coordinates(rows))
        with pytest.raises(ValueError, match="rows"):
            table.lookup_keys(table.keys)

"""Integer coordinates -> int64 keys, and an open-addressing hash table over them.

Two encodings, both *linear* in the coordinates, so that the key of ``c + o`` is ``key(c) + delta(o)`` and a
kernel map needs one key per point and one per offset, never one per (point, offset) coordinate row:

* **packed** (exact): mixed-radix ``sum_j (c_j - lo_j) * radix_j`` over a bounding box padded by the largest
  offset, used whenever the box has fewer than 2^62 cells (e.g. D = 6 with 64 cells per axis);
* **hashed**: ``sum_j c_j * M_j`` wrapping modulo 2^64 with fixed random odd multipliers, used beyond (D = 32).
  Hashed keys can collide, so every hit is verified against the stored coordinates and de-duplication falls back
  to an exact lexicographic ``torch.unique(dim=0)`` when a collision is detected.

Everything is pure tensor code (no Python loops over points), so it runs unchanged on CUDA tensors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["KeyEncoder", "CoordinateHashTable", "hash_multipliers", "unique_coordinates"]

_MAX_PACKED_CELLS = 1 << 62
# Fibonacci hashing constant 0x9E3779B97F4A7C15 as a signed int64.
_FIB = 0x9E3779B97F4A7C15 - (1 << 64)
_EMPTY_KEY = -(1 << 63)  # slot_key of an empty slot


def hash_multipliers(columns: int, device: torch.device | str = "cpu") -> Tensor:
    """Fixed odd int64 multipliers [columns] of the linear coordinate hash (seeded, identical on every run)."""
    generator = torch.Generator().manual_seed(0x5EED + columns)
    high = torch.randint(0, 1 << 31, (columns,), generator=generator, dtype=torch.int64)
    low = torch.randint(0, 1 << 31, (columns,), generator=generator, dtype=torch.int64)
    # (high << 33) may exceed int64: the wrap-around is what we want, these are just 64 random bits, made odd.
    return ((high << 33) ^ (low << 1) ^ 1).to(device)


@dataclass(frozen=True)
class KeyEncoder:
    """Linear map from integer coordinate rows [*, W] to int64 keys.

    Attributes:
        exact: True for the packed encoding (distinct in-box rows have distinct keys).
        origin: int64 [W], subtracted before packing (zeros for the hashed encoding).
        multipliers: int64 [W], radix products (packed) or random odd multipliers (hashed).
    """

    exact: bool
    origin: Tensor
    multipliers: Tensor

    @classmethod
    def for_coordinates(cls, *coordinate_sets: Tensor, margin: Tensor | None = None) -> KeyEncoder:
        """Choose the encoding for rows drawn from the given sets, each shifted by at most ``margin``.

        Args:
            coordinate_sets: int64 [N_i, W] coordinate rows (same W).
            margin: int64 [W] largest absolute offset that will be added to a row before encoding.
        """
        width = coordinate_sets[0].shape[1]
        device = coordinate_sets[0].device
        nonempty = [c for c in coordinate_sets if c.shape[0] > 0]
        if margin is None:
            margin = torch.zeros(width, dtype=torch.int64, device=device)
        if not nonempty:
            return cls(True, torch.zeros(width, dtype=torch.int64, device=device),
                       torch.ones(width, dtype=torch.int64, device=device))
        # one aminmax pass per set: a third of the time of separate min and max column reductions on [N, W]
        # int64 rows (43 vs 129 us at N = 16,000, W = 5, 2 threads), and this runs for every kernel map built
        bounds = [torch.aminmax(c, dim=0) for c in nonempty]
        lo = torch.stack([b.min for b in bounds]).min(0).values - margin
        hi = torch.stack([b.max for b in bounds]).max(0).values + margin
        extents = (hi - lo + 1).tolist()
        cells = 1
        for e in extents:
            cells *= int(e)
        if cells < _MAX_PACKED_CELLS:
            radix = [1] * width
            for j in range(width - 2, -1, -1):
                radix[j] = radix[j + 1] * int(extents[j + 1])
            return cls(True, lo, torch.tensor(radix, dtype=torch.int64, device=device))
        return cls(False, torch.zeros(width, dtype=torch.int64, device=device),
                   hash_multipliers(width, device))

    def encode(self, coordinates: Tensor) -> Tensor:
        """Keys int64 [N] of int64 rows [N, W] (rows must lie in the box the encoder was built for)."""
        return ((coordinates - self.origin) * self.multipliers).sum(1)

    def delta(self, offsets: Tensor) -> Tensor:
        """Key increments int64 [K] of offset rows [K, W]: encode(c + o) == encode(c) + delta(o)."""
        return (offsets * self.multipliers).sum(1)


# Slots a table may take beyond 4 per row (1 MB of int64 keys): see CoordinateHashTable.__init__.
_SMALL_TABLE_SLOTS = 1 << 17


class CoordinateHashTable:
    """Open-addressing (linear probing) table from coordinate rows to their row index.

    Built and queried with vectorized rounds of scatter / gather, so its cost is O(N) tensor work on any device.

    Args:
        coordinates: int64 [N, W] *unique* rows.
        encoder: the KeyEncoder used for these rows and for every query.
    """

    def __init__(self, coordinates: Tensor, encoder: KeyEncoder) -> None:
        self.coordinates = coordinates
        self.encoder = encoder
        n = coordinates.shape[0]
        # Load factor <= 1/4: a miss (the common case in high D) then ends after ~1.4 probes on average. The lookup
        # runs one vectorized round per probe of its longest chain, so small tables get up to 16 slots per row
        # (at most _SMALL_TABLE_SLOTS): at 1,900 rows and 75,000 queries 4 rounds instead of 10, init + lookup 3.3
        # against 4.3 ms; at 200,000 rows the larger table costs more in cache misses than it saves in rounds.
        capacity = min(16 * max(n, 1), max(4 * max(n, 1), _SMALL_TABLE_SLOTS))
        self.bits = max(4, int(capacity - 1).bit_length())
        size = 1 << self.bits
        self.mask = size - 1
        device = coordinates.device
        self.keys = encoder.encode(coordinates) if n else torch.zeros(0, dtype=torch.int64, device=device)
        self.slot_item = torch.full((size,), -1, dtype=torch.int64, device=device)
        # Empty slots hold a key no row has, so a probe reads one array: equal is a hit, _EMPTY_KEY ends the
        # probe, anything else probes on. Packed keys are >= 0; a hashed key equal to it is a 2^-64 event, and
        # then the table keeps reading slot_item to tell empty slots apart (_sentinel False).
        self._sentinel = not bool((self.keys == _EMPTY_KEY).any()) if n else True
        self.slot_key = torch.full((size,), _EMPTY_KEY, dtype=torch.int64, device=device)
        pending = torch.arange(n, device=device)
        slots = self._slot(self.keys)
        while pending.numel():
            s = slots.index_select(0, pending)
            free = self.slot_item.index_select(0, s) < 0
            candidates, candidate_slots = pending[free], s[free]
            # Several candidates may claim one slot; exactly one write survives and the others probe on.
            self.slot_item.index_copy_(0, candidate_slots, candidates)
            won = self.slot_item.index_select(0, candidate_slots) == candidates
            self.slot_key[candidate_slots[won]] = self.keys[candidates[won]]
            pending = torch.cat([pending[~free], candidates[~won]])
            slots[pending] = (slots[pending] + 1) & self.mask

    def _slot(self, keys: Tensor) -> Tensor:
        return ((keys * _FIB) >> (64 - self.bits)) & self.mask

    def lookup_keys(self, keys: Tensor, rows: Callable[[Tensor], Tensor] | None = None) -> Tensor:
        """Row index int64 [Q] of each query key, -1 where absent.

        Args:
            keys: int64 [Q] query keys from ``self.encoder``.
            rows: for a hashed encoder, ``rows(query_positions) -> int64 [q, W]`` returns the query coordinates of
                the given query positions, so that key matches are verified against the stored coordinates.
        """
        result = torch.full_like(keys, -1)
        if self.coordinates.shape[0] == 0 or keys.numel() == 0:
            return result
        verify_rows = None if self.encoder.exact else rows
        if not self.encoder.exact and verify_rows is None:
            raise ValueError("rows is required to verify lookups of a hashed encoder")
        active: Tensor | None = None  # None: every query (saves an index copy in the first, largest round)
        slots = self._slot(keys)
        # index_select / index_copy_ rather than ``t[i]`` / ``t[i] = v``: on CPU the advanced-indexing kernels
        # measured 3-4x slower on these 1-D int64 gathers (torch 2.13; 660 against 160 us for 150,000 queries).
        while True:
            stored = self.slot_key.index_select(0, slots)
            match = stored == (keys if active is None else keys.index_select(0, active))
            if self._sentinel:
                occupied = stored != _EMPTY_KEY
            else:
                occupied = self.slot_item.index_select(0, slots) >= 0
                match &= occupied
            hit = match.nonzero().squeeze(1)
            items = self.slot_item.index_select(0, slots.index_select(0, hit))
            if verify_rows is not None:
                same = (self.coordinates.index_select(0, items)
                        == verify_rows(hit if active is None else active.index_select(0, hit))).all(1)
                match[hit[~same]] = False
                hit, items = hit[same], items[same]
            result.index_copy_(0, hit if active is None else active.index_select(0, hit), items)
            go_on = (occupied & ~match).nonzero().squeeze(1)
            if go_on.numel() == 0:
                return result
            active = go_on if active is None else active.index_select(0, go_on)
            slots = (slots.index_select(0, go_on) + 1) & self.mask

    def lookup(self, queries: Tensor) -> Tensor:
        """Row index int64 [Q] of each query row int64 [Q, W], -1 where absent (rows may lie anywhere)."""
        if not self.encoder.exact:
            return self.lookup_keys(self.encoder.encode(queries), rows=lambda positions: queries[positions])
        if self.coordinates.shape[0] == 0:
            return torch.full((queries.shape[0],), -1, dtype=torch.int64, device=queries.device)
        # Packed keys are exact only inside the encoder's box; rows outside it are misses.
        radix = self.encoder.multipliers
        extent = torch.empty_like(radix)
        extent[1:] = radix[:-1] // radix[1:]
        extent[0] = torch.iinfo(torch.int64).max
        shifted = queries - self.encoder.origin
        inside = ((shifted >= 0) & (shifted < extent)).all(1)
        result = torch.full((queries.shape[0],), -1, dtype=torch.int64, device=queries.device)
        result[inside] = self.lookup_keys((shifted[inside] * radix).sum(1))
        return result


def unique_coordinates(coordinates: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Exact unique rows of an int64 [N, W] tensor.

    Returns:
        unique: int64 [M, W] unique rows, in a deterministic order (sorted by key).
        inverse: int64 [N], ``unique[inverse] == coordinates``.
        first_index: int64 [M], the first input row of each unique row.
    """
    n = coordinates.shape[0]
    device = coordinates.device
    if n == 0:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return coordinates.reshape(0, coordinates.shape[1]), empty, empty
    encoder = KeyEncoder.for_coordinates(coordinates)
    keys = encoder.encode(coordinates)
    _, inverse = torch.unique(keys, sorted=True, return_inverse=True)
    m = int(inverse.max()) + 1
    first_index = torch.full((m,), n, dtype=torch.int64, device=device)
    first_index.scatter_reduce_(0, inverse, torch.arange(n, device=device), reduce="amin")
    unique = coordinates[first_index]
    if not encoder.exact and not bool((unique[inverse] == coordinates).all()):
        # A genuine 64-bit hash collision: fall back to the exact lexicographic sort.
        unique, inverse = torch.unique(coordinates, dim=0, return_inverse=True)
        m = unique.shape[0]
        first_index = torch.full((m,), n, dtype=torch.int64, device=device)
        first_index.scatter_reduce_(0, inverse, torch.arange(n, device=device), reduce="amin")
    return unique, inverse, first_index

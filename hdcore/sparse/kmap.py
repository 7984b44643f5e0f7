"""Kernel maps: for every kernel offset, the (input row, output row) pairs it connects.

For output coordinate u at tensor stride s_out and offset i of the region, the input row is the one at
``u + i * s_in * dilation`` (MinkowskiEngine's definition, seed paper Eq. 2). Pairs are stored flat, grouped by
offset, so a convolution is one gather-GEMM-scatter per offset and memory is O(N * K) integers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import torch
from torch import Tensor

from .kernels import KernelRegion, axis_offsets
from .keys import CoordinateHashTable, KeyEncoder, unique_coordinates

__all__ = ["KernelMap", "build_kernel_map"]

# Queries per chunk when building a map: bounds the transient int64 memory to ~100 MB.
_QUERY_CHUNK = 1 << 22


@dataclass(frozen=True)
class KernelMap:
    """Pairs (in_index[p], out_index[p]) grouped by offset: offset k owns p in [bounds[k], bounds[k + 1]).

    Attributes:
        in_index: int64 [P] input rows.
        out_index: int64 [P] output rows.
        bounds: K + 1 Python ints (kept on the host so loops never synchronize with a device).
        num_in: number of input rows N.
        num_out: number of output rows M.
        identity: K bools; True where offset k maps row r to row r for every row (the submanifold centre), so a
            convolution can use a plain matmul without gather or scatter.
    """

    in_index: Tensor
    out_index: Tensor
    bounds: tuple[int, ...]
    num_in: int
    num_out: int
    identity: tuple[bool, ...]
    buckets: tuple[Bucket, ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.buckets:
            object.__setattr__(self, "buckets", _plan_buckets(self.in_index, self.out_index, self.bounds,
                                                              self.identity))

    @property
    def volume(self) -> int:
        """Number of kernel offsets K."""
        return len(self.bounds) - 1

    def pairs(self, k: int) -> tuple[Tensor, Tensor]:
        """(in_index, out_index) of offset k, each int64 [P_k]."""
        lo, hi = self.bounds[k], self.bounds[k + 1]
        return self.in_index[lo:hi], self.out_index[lo:hi]

    def transpose(self) -> KernelMap:
        """The same pairs with inputs and outputs swapped (the map of the transposed convolution).

        Built once per map and kept, so the backward pass and transposed convolutions reuse its reduction plan;
        the transpose of the transpose is this map.
        """
        return self._transposed

    @cached_property
    def _transposed(self) -> KernelMap:
        t = KernelMap(self.out_index, self.in_index, self.bounds, self.num_out, self.num_in, self.identity,
                      tuple(b.transpose() for b in self.buckets))
        t.__dict__["_transposed"] = self  # cached_property storage; the dataclass is frozen, not slotted
        return t

    @cached_property
    def reductions(self) -> tuple[Reduction, ...]:
        """How the buckets' products are summed into output rows: consecutive bucket groups, built on first use."""
        return _plan_reductions(self.buckets, self.num_in, self.num_out)

    @property
    def num_pairs(self) -> int:
        return self.bounds[-1]


# Offsets with at least this many pairs run alone (no padding): the per-call overhead of a GEMM of this height is
# already small next to its gather and scatter. Smaller offsets (high D, 3^6 cubes) share a padded bmm.
_ALONE_PAIRS = 2048
# Slabs of at least this many rows share a bucket only with pair counts within 1/8 of each other (else 1/2): there
# the padding's wasted multiply-adds cost more than another bmm call (a 4-D net's forward on 2,000 matches: 6 %
# faster than 1/2 everywhere, one thread, calls alternated in one process).
_TIGHT_ROWS = 64


@dataclass(frozen=True)
class Bucket:
    """Non-identity offsets that run as one GEMM: alone, or padded to one [m, rows, C] batch for ``bmm``.

    One batched GEMM per bucket replaces one small GEMM per offset (a 3^6 kernel has 729 offsets); offsets in a
    padded bucket have pair counts within 2x of each other (within 1/8 from ``_TIGHT_ROWS`` rows), so padding
    stays below half of the batch. Slab j holds offset ``offsets[j]``'s pairs in rows [j * rows, j * rows +
    count_j), then padding.

    Attributes:
        offsets: int64 [m] offset (weight row) of each slab.
        in_rows: int64 [m * rows] input row of every slot; padding slots point at row 0 (any valid row: their
            products are zeroed before the scatter).
        out_rows: int64 [m * rows] output row of every slot, padded the same way.
        padding: int64 [m * rows - P_b] positions of the padding slots (empty for a bucket of one offset).
        rows: slab height (the largest pair count in the bucket).
    """

    offsets: Tensor
    in_rows: Tensor
    out_rows: Tensor
    padding: Tensor
    rows: int

    def transpose(self) -> Bucket:
        """The same slots with input and output rows swapped (for the transposed map)."""
        return Bucket(self.offsets, self.out_rows, self.in_rows, self.padding, self.rows)


# A reduction group holds at most this many product rows per input / output row, so the products buffer of a
# layer stays O(N * C) floats (a bucket larger than that forms a group of its own, as it always ran alone).
_GROUP_ROWS_PER_POINT = 4


@dataclass(frozen=True)
class Reduction:
    """Sum of one group of consecutive buckets' products into output rows, as one ``embedding_bag``.

    The group's products are laid out bucket after bucket, slot by slot (padding included), in a buffer of
    ``slots`` rows; output row r is the sum of buffer rows ``order[starts[r]:starts[r + 1]]`` (an empty bag is 0).
    A sum over pre-sorted segments needs neither atomics nor the sort that ``index_add_`` does on every call.

    Attributes:
        first, stop: the group is ``buckets[first:stop]``.
        slots: buffer rows of the group.
        order: int64 [P_g] buffer rows of the group's real pairs, sorted by output row (padding never listed).
        starts: int64 [M] where each output row's segment starts in ``order``.
        in_rows: int64 [slots] input row of every buffer row (the members' ``in_rows``, bucket after bucket), so
            the whole group is gathered at once.
        offsets: int64 [S] weight row of every slab of the group (the members' ``offsets``, bucket after bucket).
    """

    first: int
    stop: int
    slots: int
    order: Tensor
    starts: Tensor
    in_rows: Tensor
    offsets: Tensor


def _plan_reductions(buckets: tuple[Bucket, ...], num_in: int, num_out: int) -> tuple[Reduction, ...]:
    budget = _GROUP_ROWS_PER_POINT * max(num_in, num_out, 1)
    groups, first = [], 0
    while first < len(buckets):
        stop, slots = first + 1, buckets[first].out_rows.numel()
        while stop < len(buckets) and slots + buckets[stop].out_rows.numel() <= budget:
            slots += buckets[stop].out_rows.numel()
            stop += 1
        members = buckets[first:stop]
        out_rows = torch.cat([b.out_rows for b in members])
        valid = torch.ones(slots, dtype=torch.bool, device=out_rows.device)
        base = 0
        for b in members:
            valid[base + b.padding] = False
            base += b.out_rows.numel()
        slot = valid.nonzero().squeeze(1)
        rows = out_rows.index_select(0, slot)
        sort = torch.argsort(rows, stable=True)
        counts = torch.bincount(rows, minlength=num_out)
        groups.append(Reduction(first, stop, slots, slot.index_select(0, sort), torch.cumsum(counts, 0) - counts,
                                torch.cat([b.in_rows for b in members]), torch.cat([b.offsets for b in members])))
        first = stop
    return tuple(groups)


def _plan_buckets(in_index: Tensor, out_index: Tensor, bounds: tuple[int, ...],
                  identity: tuple[bool, ...]) -> tuple[Bucket, ...]:
    device = in_index.device
    sizes = [(bounds[k + 1] - bounds[k], k) for k in range(len(bounds) - 1)
             if bounds[k + 1] > bounds[k] and not identity[k]]
    sizes.sort(reverse=True)
    empty = torch.zeros(0, dtype=torch.int64, device=device)
    buckets, start = [], 0
    while start < len(sizes):
        rows = sizes[start][0]
        stop = start + 1
        if rows < _ALONE_PAIRS:
            slack = rows // 2 if rows < _TIGHT_ROWS else rows // 8
            while stop < len(sizes) and sizes[stop][0] + slack >= rows:
                stop += 1
        group = sizes[start:stop]
        offsets = torch.tensor([k for _, k in group], dtype=torch.int64, device=device)
        if len(group) == 1:
            lo, hi = bounds[group[0][1]], bounds[group[0][1] + 1]
            buckets.append(Bucket(offsets, in_index[lo:hi], out_index[lo:hi], empty, rows))
        else:
            counts = torch.tensor([c for c, _ in group], dtype=torch.int64, device=device)
            firsts = torch.tensor([bounds[k] for _, k in group], dtype=torch.int64, device=device)
            # Slot j * rows + i holds pair firsts[j] + i for i < counts[j]; later slots of the slab are padding.
            within = torch.arange(rows, device=device)
            valid = within[None, :] < counts[:, None]
            pairs = torch.where(valid, firsts[:, None] + within[None, :], 0).reshape(-1)
            valid = valid.reshape(-1)
            buckets.append(Bucket(offsets, torch.where(valid, in_index.index_select(0, pairs), 0),
                                  torch.where(valid, out_index.index_select(0, pairs), 0),
                                  (~valid).nonzero().squeeze(1), rows))
        start = stop
    return tuple(buckets)


def build_kernel_map(
    in_coordinates: Tensor,
    out_coordinates: Tensor,
    region: KernelRegion,
    in_stride: int,
    *,
    same_coordinates: bool = False,
) -> KernelMap:
    """Kernel map between two coordinate sets.

    Args:
        in_coordinates: int64 [N, 1 + D] unique input coordinates (batch index first), multiples of ``in_stride``.
        out_coordinates: int64 [M, 1 + D] unique output coordinates.
        region: kernel offsets; scaled by ``in_stride * region.dilation``.
        in_stride: tensor stride of the input set.
        same_coordinates: True when ``out_coordinates`` is ``in_coordinates`` (submanifold): the centre offset
            becomes an identity and, for symmetric regions, offset -o is derived from offset o by swapping.

    Returns:
        The KernelMap; batch indices never mix because offsets leave column 0 unchanged.
    """
    device = in_coordinates.device
    scale = in_stride * region.dilation
    offsets = region.offsets(device) * scale
    offsets = torch.cat([torch.zeros(offsets.shape[0], 1, dtype=torch.int64, device=device), offsets], 1)
    volume = offsets.shape[0]
    if same_coordinates and volume == 1 and not bool(offsets.any()):
        # A 1-offset submanifold map (the U-Nets' 1x1 projections): the identity, without a coordinate hash. Half of
        # a 4-D U-Net's kernel maps are these; the hash and the cube split cost ~2 ms each at 8,000 points.
        rows = torch.arange(out_coordinates.shape[0], device=device)
        return KernelMap(rows, rows, (0, rows.numel()), in_coordinates.shape[0], rows.numel(), (True,))

    # Work in units of the input stride: denser packed keys, identical neighbourhoods.
    unit_in = in_coordinates.clone()
    unit_in[:, 1:] //= in_stride
    unit_out = out_coordinates.clone()
    unit_out[:, 1:] //= in_stride
    unit_offsets = offsets.clone()
    unit_offsets[:, 1:] //= in_stride
    margin = unit_offsets.abs().max(0).values
    encoder = KeyEncoder.for_coordinates(unit_in, unit_out, margin=margin)
    table = CoordinateHashTable(unit_in, encoder)
    out_keys = encoder.encode(unit_out)
    deltas = encoder.delta(unit_offsets)

    num_out = out_coordinates.shape[0]
    zero_row = region.zero_index()
    mirror = region.mirror_index() if (same_coordinates and region.symmetric) else None
    centre_is_identity = same_coordinates and zero_row >= 0
    ins: list[Tensor | None] = [None] * volume
    outs: list[Tensor | None] = [None] * volume
    # Offsets to query: all, or for a symmetric submanifold map only those before their mirror.
    todo = [k for k in range(volume) if not (mirror is not None and mirror[k] < k)]
    if centre_is_identity:
        todo.remove(zero_row)
        rows = torch.arange(num_out, device=device)
        ins[zero_row], outs[zero_row] = rows, rows
    split = _split_cube_pairs(unit_in, unit_out, region) if region.shape == "cube" else None
    if split is not None:
        # Every pair at once, grouped by offset with one stable sort. Pairs arrive ordered by output row, so the
        # submanifold centre group is exactly (r, r) for r = 0 .. M-1, as the identity flag promises.
        pair_in, pair_out, pair_k = split
        order = torch.argsort(pair_k, stable=True)
        counts = torch.bincount(pair_k, minlength=volume).tolist()
        bounds = [0]
        for c in counts:
            bounds.append(bounds[-1] + c)
        identity = tuple(centre_is_identity and k == zero_row for k in range(volume))
        return KernelMap(pair_in.index_select(0, order), pair_out.index_select(0, order), tuple(bounds),
                         in_coordinates.shape[0], num_out, identity)
    per_chunk = max(1, _QUERY_CHUNK // max(num_out, 1))
    for start in range(0, len(todo), per_chunk):
        ks = todo[start:start + per_chunk]
        k_tensor = torch.tensor(ks, dtype=torch.int64, device=device)
        query_keys = (out_keys[None, :] + deltas[k_tensor][:, None]).reshape(-1)
        query_rows: Callable[[Tensor], Tensor] | None = None
        if not encoder.exact:
            def query_rows(positions: Tensor, ks: Tensor = k_tensor) -> Tensor:
                return unit_out[positions % num_out] + unit_offsets[ks[positions // num_out]]
        found = table.lookup_keys(query_keys, rows=query_rows)
        # One nonzero over the chunk instead of one per offset: hits come in query order, so grouped by offset
        # with output rows ascending, and the split views are each offset's pairs in the order a per-offset pass
        # gives.
        hits = (found >= 0).nonzero().squeeze(1)
        counts = torch.bincount(hits // num_out, minlength=len(ks)).tolist()
        for k, found_in, hit in zip(ks, torch.split(found.index_select(0, hits), counts),
                                    torch.split(hits % num_out, counts), strict=True):
            ins[k], outs[k] = found_in, hit
    if mirror is not None:
        for k in range(volume):
            if ins[k] is None:
                ins[k], outs[k] = outs[mirror[k]], ins[mirror[k]]
    pair_ins = [t for t in ins if t is not None]
    pair_outs = [t for t in outs if t is not None]
    assert len(pair_ins) == len(pair_outs) == volume, "every offset is queried or mirrored"
    counts = [int(t.numel()) for t in pair_ins]
    bounds = [0]
    for c in counts:
        bounds.append(bounds[-1] + c)
    empty = torch.zeros(0, dtype=torch.int64, device=device)
    identity = tuple(centre_is_identity and k == zero_row for k in range(volume))
    return KernelMap(
        in_index=torch.cat(pair_ins) if volume else empty,
        out_index=torch.cat(pair_outs) if volume else empty,
        bounds=tuple(bounds),
        num_in=in_coordinates.shape[0],
        num_out=num_out,
        identity=identity,
    )


# The split path runs when its estimated candidates are at most this share of the direct path's queries: its
# expansion and member checks cost more per candidate than a hash probe (a 4-D net's stride-1 map on 2,000
# sparse matches, at a share of 0.44: 3.4 ms split, 2.7 ms direct; 6-D cubes sit near 0.15).
_SPLIT_SHARE = 0.4


def _split_cube_pairs(unit_in: Tensor, unit_out: Tensor, region: KernelRegion, *,
                      force: bool = False) -> tuple[Tensor, Tensor, Tensor] | None:
    """All (in, out, offset) pairs of a cube kernel by splitting the axes into two halves A and B.

    Output u's neighbours in a K^D cube are the inputs whose A-part lies in u's K^|A| cube *and* whose B-part lies
    in u's K^|B| cube. Bucketing the inputs by their exact A-part turns K^D hash queries per point into K^|A|
    queries plus a check of the (few) bucket members: 27 instead of 729 queries for 3^6. Sparse correspondence
    data (each source voxel matched once) has buckets of about one point. Exact for any input; returns None when
    the estimated candidate count makes the direct path cheaper.

    Args:
        unit_in, unit_out: int64 [N | M, 1 + D] coordinates in units of the input stride.
        region: a cube region; offsets are scaled by its dilation.
        force: skip the cost estimate (tests compare both paths on any density).
    Returns:
        (in_index, out_index, offset_index) int64 [P] each, unordered; or None.
    """
    dimension, size, dilation = region.dimension, region.size, region.dilation
    a_dims = dimension // 2
    if (dimension < 4 and not force) or unit_in.shape[0] == 0 or unit_out.shape[0] == 0:
        # At D <= 3 the A-part is one axis: buckets hold whole slices of a scan and the direct path always wins
        # (its 13 symmetric queries per point in 3-D); skipping saves the bucket pass on every 3-D map.
        return None
    if a_dims == 0:
        return None
    columns = 1 + a_dims  # the batch column travels with A, so buckets never mix items
    buckets, bucket_of_input, _ = unique_coordinates(unit_in[:, :columns])
    n, m = unit_in.shape[0], unit_out.shape[0]
    volume_a = size**a_dims
    estimated = m * volume_a * (1 + n / buckets.shape[0])
    direct = m * region.volume / (2 if region.symmetric else 1)
    if not force and (estimated > _SPLIT_SHARE * direct or estimated > 4 * _QUERY_CHUNK):
        return None
    device = unit_in.device
    axis = torch.tensor(axis_offsets(size), dtype=torch.int64, device=device)
    grids = torch.meshgrid(*([axis] * a_dims), indexing="ij")  # lexicographic, first axis most significant
    offsets_a = torch.cat([torch.zeros(volume_a, 1, dtype=torch.int64, device=device),
                           torch.stack([g.reshape(-1) for g in grids], 1) * dilation], 1)
    encoder = KeyEncoder.for_coordinates(buckets, unit_out[:, :columns], margin=offsets_a.abs().max(0).values)
    table = CoordinateHashTable(buckets, encoder)
    out_a = unit_out[:, :columns]
    rows = None
    if not encoder.exact:
        def rows(positions: Tensor) -> Tensor:
            return out_a[positions // volume_a] + offsets_a[positions % volume_a]
    keys = (encoder.encode(out_a)[:, None] + encoder.delta(offsets_a)[None, :]).reshape(-1)
    found = table.lookup_keys(keys, rows=rows)
    hits = (found >= 0).nonzero().squeeze(1)
    out_rows, k_a, bucket = hits // volume_a, hits % volume_a, found[hits]
    # Expand every (output, bucket) hit into the bucket's members.
    members_order = torch.argsort(bucket_of_input, stable=True)
    counts = torch.bincount(bucket_of_input, minlength=buckets.shape[0])
    starts = torch.cumsum(counts, 0) - counts
    per_hit = counts[bucket]
    total = int(per_hit.sum())
    first = torch.repeat_interleave(torch.cumsum(per_hit, 0) - per_hit, per_hit)
    within = torch.arange(total, device=device) - first
    in_rows = members_order[torch.repeat_interleave(starts[bucket], per_hit) + within]
    out_rows = torch.repeat_interleave(out_rows, per_hit)
    k_a = torch.repeat_interleave(k_a, per_hit)
    # Keep the members whose B-part is a kernel offset of the output's B-part; index it in the region's order.
    delta = unit_in[in_rows, columns:] - unit_out[out_rows, columns:]
    step = delta - int(axis[0]) * dilation
    inside = ((step >= 0) & (step < size * dilation)).all(1)
    if dilation > 1:
        inside &= ((step % dilation) == 0).all(1)
    step = step[inside] // dilation
    radix = size ** torch.arange(dimension - a_dims - 1, -1, -1, device=device)
    k = k_a[inside] * size ** (dimension - a_dims) + (step * radix).sum(1)
    return in_rows[inside], out_rows[inside], k

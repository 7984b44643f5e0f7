"""Seeded synthetic line and plane data (seed paper, Sec. 5.1; spec: ``shared/DESIGN.md``).

This module implements exactly the "Synthetic subspace data" specification of DESIGN.md:

- domain: the cube ``[-1, 1]^D``; outliers are uniform in the cube;
- line: origin ``c`` uniform in ``[-0.5, 0.5]^D``, direction ``v`` uniform on the unit sphere; inliers
  ``c + s v + n`` with ``s`` uniform over the chord of the line inside the cube, ``n ~ N(0, 0.01^2 I)``;
- plane: origin as above, two directions uniform on the sphere, orthonormalized; inliers
  ``c + s1 v1 + s2 v2 + n`` with ``(s1, s2)`` uniform over the part of the plane inside the cube
  (rejection sampling), same noise;
- counts per sample: :data:`SUBSPACE_COUNTS` (the paper's inlier ratios).

Beside the spec's placement of the origin (``placement="spec"``), :data:`PLACEMENTS` holds placements that do not
share its position statistics (under the spec, inliers lie nearer the cube's centre than outliers do): ``"wide"``
draws the origin uniform in the whole cube ``[-1, 1]^D``, ``"corner"`` draws each ``|c_i|`` uniform in
``[0.5, 1]`` with a random sign per axis, so the subspace passes through a corner region. The placement-shifted
test set (:func:`shifted_placement`, seed :data:`SHIFTED_TEST_SEED`) alternates the two.

Noise is added after sampling the in-cube part, so a noisy inlier may lie up to a few hundredths outside
the cube; the noise-free inlier points always lie inside it.

Every sample is a pure function of ``(kind, dimension, seed)``: :func:`generate_sample` draws from a
``numpy.random.Generator`` in a fixed order, and :class:`SubspaceDataset` derives sample ``i`` of a
stream from ``numpy.random.default_rng([seed, i])``, so that a stream can be resumed at any index and
split over DataLoader workers and DDP ranks without two of them producing the same sample.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch.utils.data
from scipy.optimize import linprog

from hdcore.tasks import SUBSPACE_COUNTS, SUBSPACE_RANK

__all__ = [
    "NOISE_STD",
    "ORIGIN_HALF_WIDTH",
    "PLACEMENTS",
    "SHIFTED_TEST_SEED",
    "SUBSPACE_COUNTS",
    "SUBSPACE_RANK",
    "TEST_SEED",
    "SubspaceDataset",
    "SubspaceSample",
    "generate_sample",
    "line_chord",
    "shifted_placement",
]

NOISE_STD = 0.01  # standard deviation of the inlier noise per coordinate (domain units)
ORIGIN_HALF_WIDTH = 0.5  # the origin is uniform in [-0.5, 0.5]^D
# Seed of the test sets (hdcore.eval.subspace): sample i of a test set is drawn from default_rng([TEST_SEED, i]).
# SubspaceDataset refuses it, so that no training stream can see a test sample.
TEST_SEED = 20_200_614
# Seed of the placement-shifted test sets (sample i from default_rng([SHIFTED_TEST_SEED, i]), placement
# shifted_placement(i)); reserved like TEST_SEED.
SHIFTED_TEST_SEED = 20_200_615
# Where the subspace's origin is drawn: the spec's [-0.5, 0.5]^D, the whole cube, or a corner region.
PLACEMENTS = ("spec", "wide", "corner")
CORNER_MIN = 0.5  # "corner": |c_i| uniform in [CORNER_MIN, 1]


def shifted_placement(index: int) -> str:
    """Placement of sample ``index`` of a placement-shifted test set: "wide" for even, "corner" for odd."""
    return "wide" if index % 2 == 0 else "corner"


def _draw_origin(rng: np.random.Generator, dimension: int, placement: str) -> np.ndarray:
    """The subspace origin float64 [D] for ``placement`` (one of :data:`PLACEMENTS`)."""
    if placement == "spec":  # the spec's draw, unchanged, so spec samples stay what they were
        return rng.uniform(-ORIGIN_HALF_WIDTH, ORIGIN_HALF_WIDTH, size=dimension)
    if placement == "wide":
        return rng.uniform(-1.0, 1.0, size=dimension)
    if placement == "corner":
        magnitude = rng.uniform(CORNER_MIN, 1.0, size=dimension)
        return np.where(rng.random(dimension) < 0.5, -magnitude, magnitude)
    raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")

# (inliers, total points) per sample, DESIGN.md "Counts per sample".


@dataclass(frozen=True, eq=False)
class SubspaceSample:
    """One synthetic line or plane detection sample.

    Attributes:
        kind: ``"line"`` or ``"plane"``.
        points: float32 [N, D], inliers and outliers shuffled together, in the cube (inliers up to noise).
        labels: bool [N], True for the inliers, in the order of ``points``.
        origin: float64 [D], the subspace origin ``c``.
        basis: float64 [k, D], orthonormal rows spanning the subspace (k = 1 line, 2 plane).
        clean_inliers: float64 [M, D], the noise-free inlier points, row j matching the j-th True row of
            ``labels`` (so ``points[labels] - clean_inliers`` is the noise).
    """

    kind: str
    points: np.ndarray
    labels: np.ndarray
    origin: np.ndarray
    basis: np.ndarray
    clean_inliers: np.ndarray

    @property
    def dimension(self) -> int:
        """The ambient dimension D."""
        return int(self.points.shape[1])

    @property
    def rank(self) -> int:
        """The subspace dimension k (1 for a line, 2 for a plane)."""
        return int(self.basis.shape[0])


def _check_kind_dimension(kind: str, dimension: int) -> None:
    if kind not in SUBSPACE_RANK:
        raise ValueError(f"kind must be one of {sorted(SUBSPACE_RANK)}, got {kind!r}")
    if isinstance(dimension, bool) or not isinstance(dimension, int | np.integer):
        raise ValueError(f"dimension must be an integer, got {dimension!r}")  # noqa: TRY004 (a 400)
    if dimension <= SUBSPACE_RANK[kind]:
        raise ValueError(f"dimension must be > {SUBSPACE_RANK[kind]} for a {kind}, got {dimension}")


def _resolve_counts(
    kind: str, dimension: int, num_inliers: int | None, num_points: int | None
) -> tuple[int, int]:
    """(inliers, total) from the counts table, with optional overrides, validated."""
    table = SUBSPACE_COUNTS[kind].get(int(dimension))
    if table is None and (num_inliers is None or num_points is None):
        raise ValueError(
            f"dimension {dimension} is not in the counts table {sorted(SUBSPACE_COUNTS[kind])}; "
            "pass num_inliers and num_points"
        )
    inliers = table[0] if num_inliers is None else num_inliers
    total = table[1] if num_points is None else num_points
    if isinstance(inliers, bool) or not isinstance(inliers, int | np.integer) or inliers < 1:
        raise ValueError(f"num_inliers must be a positive integer, got {inliers!r}")
    if isinstance(total, bool) or not isinstance(total, int | np.integer) or total < inliers:
        raise ValueError(f"num_points must be an integer >= num_inliers ({inliers}), got {total!r}")
    return int(inliers), int(total)


def _unit_directions(rng: np.random.Generator, count: int, dimension: int) -> np.ndarray:
    """count directions uniform on the unit sphere S^(D-1): normalized standard normal vectors."""
    directions = rng.standard_normal((count, dimension))
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def line_chord(origin: np.ndarray, direction: np.ndarray) -> tuple[float, float]:
    """The parameter interval of the line ``origin + s * direction`` inside the cube ``[-1, 1]^D``.

    Args:
        origin: float [D], inside the cube.
        direction: float [D], nonzero.

    Returns:
        ``(s_min, s_max)``: the line is in the cube exactly for ``s_min <= s <= s_max``.
    """
    origin = np.asarray(origin, dtype=np.float64)
    direction = np.asarray(direction, dtype=np.float64)
    if origin.ndim != 1 or direction.shape != origin.shape:
        raise ValueError(f"origin and direction must both be [D], got {origin.shape} and {direction.shape}")
    if np.any(np.abs(origin) > 1):
        raise ValueError("origin must lie inside the cube [-1, 1]^D")
    moving = direction != 0  # an axis the line does not move along constrains nothing (|c_i| <= 1)
    if not np.any(moving):
        raise ValueError("direction must be nonzero")
    bounds = np.stack([(-1 - origin[moving]) / direction[moving], (1 - origin[moving]) / direction[moving]])
    return float(bounds.min(axis=0).max()), float(bounds.max(axis=0).min())


def _plane_box(origin: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Tight bounding box [[lo1, lo2], [hi1, hi2]] of {s : |origin + s @ basis| <= 1} (four 2-variable LPs).

    A tight box keeps the rejection-sampling acceptance rate near pi/4-ish in every D, where a box from
    norms alone (|s| <= sqrt(D) + |c|) would accept a vanishing fraction at D = 32.
    """
    a_ub = np.concatenate([basis.T, -basis.T])  # [2D, 2]
    b_ub = np.concatenate([1 - origin, 1 + origin])
    box = np.empty((2, 2))
    for axis in range(2):
        for side, sign in ((0, 1.0), (1, -1.0)):  # minimize s_axis, then maximize it
            cost = np.zeros(2)
            cost[axis] = sign
            result = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 2, method="highs")
            if result.status != 0:  # cannot happen for an origin inside the cube: the region holds s = 0
                raise RuntimeError(f"plane bounding box LP failed: {result.message}")
            box[side, axis] = result.x[axis]
    return box


def _sample_plane_parameters(
    rng: np.random.Generator, origin: np.ndarray, basis: np.ndarray, count: int
) -> np.ndarray:
    """count points (s1, s2) uniform over the in-cube part of the plane (rejection from its bounding box)."""
    box = _plane_box(origin, basis)
    accepted: list[np.ndarray] = []
    total = 0
    batch = max(2 * count, 256)
    while total < count:
        candidates = rng.uniform(box[0], box[1], size=(batch, 2))
        inside = np.all(np.abs(origin + candidates @ basis) <= 1, axis=1)
        accepted.append(candidates[inside])
        total += int(inside.sum())
    # The first `count` accepted draws of an i.i.d. uniform stream are i.i.d. uniform over the region.
    return np.concatenate(accepted)[:count]


def generate_sample(
    kind: str,
    dimension: int,
    rng: np.random.Generator | int,
    *,
    num_inliers: int | None = None,
    num_points: int | None = None,
    placement: str = "spec",
) -> SubspaceSample:
    """Draw one line or plane sample following DESIGN.md's synthetic subspace specification.

    Draw order (fixed, so a seed pins the sample): origin, direction(s), subspace parameters, noise,
    outliers, shuffle.

    Args:
        kind: ``"line"`` (k = 1) or ``"plane"`` (k = 2).
        dimension: ambient dimension D > k; the counts table covers D in {4, 8, 16, 24, 32}.
        rng: a ``numpy.random.Generator`` (advanced in place) or an integer seed.
        num_inliers: override of the table's inlier count (smaller training or test samples); required,
            with ``num_points``, for a D the table does not list.
        num_points: override of the table's total point count (inliers + outliers), >= num_inliers.
        placement: where the origin is drawn (:data:`PLACEMENTS`): ``"spec"`` (DESIGN.md), ``"wide"`` (the
            whole cube) or ``"corner"`` (a corner region); everything else follows the spec.

    Returns:
        A :class:`SubspaceSample` with float32 points [N, D] (shuffled) and bool labels [N].

    Raises:
        ValueError: unknown kind or placement, bad dimension or counts.
    """
    _check_kind_dimension(kind, dimension)
    rank = SUBSPACE_RANK[kind]
    inliers, total = _resolve_counts(kind, dimension, num_inliers, num_points)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)

    origin = _draw_origin(rng, dimension, placement)
    directions = _unit_directions(rng, rank, dimension)
    if rank == 1:
        basis = directions
        s_min, s_max = line_chord(origin, basis[0])
        parameters = rng.uniform(s_min, s_max, size=(inliers, 1))
    else:
        # Orthonormalize the two directions (Gram-Schmidt through QR): the plane they span is unchanged.
        q, _ = np.linalg.qr(directions.T)
        basis = np.ascontiguousarray(q.T)
        parameters = _sample_plane_parameters(rng, origin, basis, inliers)
    clean = origin + parameters @ basis
    noisy = clean + rng.normal(0.0, NOISE_STD, size=clean.shape)
    outliers = rng.uniform(-1.0, 1.0, size=(total - inliers, dimension))

    points = np.concatenate([noisy, outliers]).astype(np.float32)
    labels = np.zeros(total, dtype=bool)
    labels[:inliers] = True
    order = rng.permutation(total)
    points, labels = points[order], labels[order]
    # Keep clean_inliers aligned with points[labels]: the shuffled inlier rows came from rows order[labels]
    # of the unshuffled stack, whose first `inliers` rows are exactly `clean`.
    clean = clean[order[labels]]
    return SubspaceSample(
        kind=kind, points=points, labels=labels, origin=origin, basis=basis, clean_inliers=clean
    )


class SubspaceDataset(torch.utils.data.IterableDataset):
    """An endless, seeded stream of :class:`SubspaceSample` for training.

    Sample ``i`` of the stream is ``generate_sample(kind, dimension, numpy.random.default_rng([seed, i]))``,
    independent of which process draws it. Iterating yields indices ``start, start + 1, ...`` restricted to
    this process's shard: with ``world_size`` DDP ranks and ``W`` DataLoader workers, shard
    ``rank * W + worker_id`` of ``world_size * W`` takes the indices congruent to it. Iterating again
    restarts from ``start`` (an epoch of an infinite stream is defined by the caller's step count).

    Samples are dataclasses, not tensors: use ``DataLoader(dataset, batch_size=B, collate_fn=list)``.

    Args:
        kind: ``"line"`` or ``"plane"``.
        dimension: ambient dimension D.
        seed: stream seed, a non-negative integer other than :data:`TEST_SEED` (reserved for testing).
        start: index of the first sample (resume a stream after ``start`` samples).
        rank: this process's DDP rank, ``0 <= rank < world_size``.
        world_size: number of DDP processes sharing the stream.
        num_inliers: optional override of the table's inlier count (see :func:`generate_sample`).
        num_points: optional override of the table's total count.
        placement: the origin's placement, one of :data:`PLACEMENTS`, or ``"mixed"``: sample ``i`` takes
            ``PLACEMENTS[i % 3]`` (spec, whole cube, corner region in turn), so a net trained on it cannot rely
            on the spec's position statistics.
    """

    def __init__(
        self,
        kind: str,
        dimension: int,
        seed: int,
        *,
        start: int = 0,
        rank: int = 0,
        world_size: int = 1,
        num_inliers: int | None = None,
        num_points: int | None = None,
        placement: str = "spec",
    ) -> None:
        super().__init__()
        _check_kind_dimension(kind, dimension)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if seed in (TEST_SEED, SHIFTED_TEST_SEED):
            raise ValueError(f"seed {seed} is reserved for the test sets (TEST_SEED, SHIFTED_TEST_SEED); "
                             "train on another")
        if placement not in (*PLACEMENTS, "mixed"):
            raise ValueError(f"placement must be one of {(*PLACEMENTS, 'mixed')}, got {placement!r}")
        if start < 0:
            raise ValueError(f"start must be >= 0, got {start}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(
                f"rank must be in [0, world_size) with world_size >= 1, got {rank}, {world_size}"
            )
        self.kind = kind
        self.dimension = int(dimension)
        self.seed = int(seed)
        self.start = int(start)
        self.rank = int(rank)
        self.world_size = int(world_size)
        self.num_inliers = num_inliers
        self.num_points = num_points
        self.placement = placement
        _resolve_counts(kind, dimension, num_inliers, num_points)  # fail here, not later in a worker

    def sample(self, index: int) -> SubspaceSample:
        """Sample ``index`` of the stream (a pure function of seed and index)."""
        if index < 0:
            raise ValueError(f"index must be >= 0, got {index}")
        return generate_sample(
            self.kind,
            self.dimension,
            np.random.default_rng([self.seed, int(index)]),
            num_inliers=self.num_inliers,
            num_points=self.num_points,
            placement=PLACEMENTS[index % len(PLACEMENTS)] if self.placement == "mixed" else self.placement,
        )

    def __iter__(self) -> Iterator[SubspaceSample]:
        worker = torch.utils.data.get_worker_info()
        workers, worker_id = (1, 0) if worker is None else (worker.num_workers, worker.id)
        shards = self.world_size * workers
        shard = self.rank * workers + worker_id
        index = self.start + (shard - self.start) % shards  # first index >= start in this shard
        while True:
            yield self.sample(index)
            index += shards

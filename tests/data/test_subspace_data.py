"""hdcore.data.subspace: the generator follows DESIGN.md's synthetic subspace specification exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch.utils.data
from scipy import stats

from hdcore.data.subspace import (
    NOISE_STD,
    PLACEMENTS,
    SHIFTED_TEST_SEED,
    SUBSPACE_COUNTS,
    TEST_SEED,
    SubspaceDataset,
    generate_sample,
    line_chord,
)

# DESIGN.md "Counts per sample", copied by hand (an independent reference for the module's table).
DESIGN_COUNTS = {
    ("line", 4): (1_559, 10_000),
    ("line", 8): (554, 10_000),
    ("line", 16): (275, 10_000),
    ("line", 24): (40, 10_000),
    ("line", 32): (7, 10_000),
    ("plane", 4): (5_992, 20_000),
    ("plane", 8): (1_614, 20_000),
    ("plane", 16): (68, 20_000),
    ("plane", 24): (10, 100_000),
    ("plane", 32): (5, 100_000),
}
CASES = sorted(DESIGN_COUNTS)


def _dense_chord(origin: np.ndarray, direction: np.ndarray) -> tuple[float, float]:
    """Brute force: the extreme s of a grid whose point lies in the cube, coarse (1e-3) then fine (1e-6)."""

    def inside(s: np.ndarray) -> np.ndarray:
        return np.all(np.abs(origin[None, :] + s[:, None] * direction[None, :]) <= 1, axis=1)

    reach = 2 * np.sqrt(origin.size)  # |s| = |p - c| <= 1.5 sqrt(D) for p in the cube
    coarse = np.arange(-reach, reach, 1e-3)
    ends = coarse[inside(coarse)][[0, -1]]
    low_grid = np.arange(ends[0] - 1e-3, ends[0], 1e-6)
    high_grid = np.arange(ends[1], ends[1] + 1e-3, 1e-6)
    return float(low_grid[inside(low_grid)].min()), float(high_grid[inside(high_grid)].max())


def _in_plane_reference(origin: np.ndarray, basis: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Independent reference: rejection from a box surely holding the region (|s| <= |p - c| <= 2 sqrt(D))."""
    rng = np.random.default_rng(seed)
    reach = 2 * np.sqrt(origin.size)
    accepted = []
    while sum(len(a) for a in accepted) < count:
        s = rng.uniform(-reach, reach, size=(200_000, 2))
        accepted.append(s[np.all(np.abs(origin + s @ basis) <= 1, axis=1)])
    return np.concatenate(accepted)[:count]


class TestGenerateSample:
    def test_module_table_equals_design_table(self):
        table = {(kind, d): counts for kind, per_d in SUBSPACE_COUNTS.items() for d, counts in per_d.items()}
        assert table == DESIGN_COUNTS

    @pytest.mark.parametrize("kind,dimension", CASES)
    def test_counts_shapes_and_dtypes_follow_the_table(self, kind, dimension):
        inliers, total = DESIGN_COUNTS[kind, dimension]
        k = 1 if kind == "line" else 2
        sample = generate_sample(kind, dimension, 0)
        assert sample.points.shape == (total, dimension)
        assert sample.points.dtype == np.float32
        assert sample.labels.shape == (total,)
        assert sample.labels.dtype == bool
        assert int(sample.labels.sum()) == inliers
        assert sample.clean_inliers.shape == (inliers, dimension)
        assert sample.origin.shape == (dimension,)
        assert sample.basis.shape == (k, dimension)
        assert (sample.kind, sample.dimension, sample.rank) == (kind, dimension, k)

    @pytest.mark.parametrize("kind,dimension", CASES)
    def test_basis_rows_are_orthonormal(self, kind, dimension):
        basis = generate_sample(kind, dimension, 1).basis
        np.testing.assert_allclose(basis @ basis.T, np.eye(basis.shape[0]), atol=1e-12)

    @pytest.mark.parametrize("kind,dimension", CASES)
    def test_clean_inliers_lie_on_the_subspace_inside_the_cube(self, kind, dimension):
        sample = generate_sample(kind, dimension, 2)
        offset = sample.clean_inliers - sample.origin
        residual = offset - (offset @ sample.basis.T) @ sample.basis
        np.testing.assert_allclose(residual, 0, atol=1e-12)
        assert np.abs(sample.clean_inliers).max() <= 1.0

    @pytest.mark.parametrize("kind,dimension", CASES)
    def test_outliers_lie_in_the_cube_and_origin_in_the_half_cube(self, kind, dimension):
        sample = generate_sample(kind, dimension, 3)
        assert np.abs(sample.points[~sample.labels]).max() <= 1.0
        assert np.abs(sample.origin).max() <= 0.5

    def test_outliers_are_uniform_in_the_cube(self):
        sample = generate_sample("plane", 4, 4)
        outliers = sample.points[~sample.labels].astype(np.float64)
        for axis in range(4):
            assert stats.kstest(outliers[:, axis], stats.uniform(loc=-1, scale=2).cdf).pvalue > 1e-3

    def test_origins_are_uniform_in_the_half_cube(self):
        origins = np.stack(
            [generate_sample("line", 8, seed, num_inliers=2, num_points=2).origin for seed in range(200)]
        )
        assert stats.kstest(origins.ravel(), stats.uniform(loc=-0.5, scale=1).cdf).pvalue > 1e-3

    def test_wide_origins_are_uniform_in_the_cube(self):
        origins = np.stack([generate_sample("line", 8, seed, num_inliers=2, num_points=2, placement="wide").origin
                            for seed in range(200)])
        assert stats.kstest(origins.ravel(), stats.uniform(loc=-1, scale=2).cdf).pvalue > 1e-3

    def test_corner_origins_have_magnitudes_uniform_in_the_corner_range_and_both_signs(self):
        origins = np.stack([generate_sample("plane", 8, seed, num_inliers=3, num_points=3, placement="corner").origin
                            for seed in range(200)])
        assert stats.kstest(np.abs(origins).ravel(), stats.uniform(loc=0.5, scale=0.5).cdf).pvalue > 1e-3
        assert abs(np.mean(origins > 0) - 0.5) < 0.05  # 1600 signs, std 0.0125

    @pytest.mark.parametrize("placement", ["wide", "corner"])
    def test_shifted_placements_keep_the_spec_inliers_and_outliers(self, placement):
        sample = generate_sample("line", 16, 5, placement=placement)
        assert sample.labels.sum() == 275 and np.all(np.abs(sample.clean_inliers) <= 1 + 1e-9)
        centred = sample.clean_inliers - sample.origin
        np.testing.assert_allclose(centred - (centred @ sample.basis.T) @ sample.basis, 0, atol=1e-9)

    def test_spec_placement_is_the_default_draw(self):
        a, b = generate_sample("plane", 8, 3), generate_sample("plane", 8, 3, placement="spec")
        np.testing.assert_array_equal(a.points, b.points)
        with pytest.raises(ValueError, match="placement"):
            generate_sample("plane", 8, 3, placement="edge")

    def test_directions_are_uniform_on_the_sphere(self):
        # For v uniform on S^(D-1), v_1^2 ~ Beta(1/2, (D-1)/2).
        first = np.array(
            [generate_sample("line", 8, seed, num_inliers=2, num_points=2).basis[0, 0] for seed in range(300)]
        )
        assert stats.kstest(first**2, stats.beta(0.5, 3.5).cdf).pvalue > 1e-3

    @pytest.mark.parametrize("kind,dimension", [("line", 4), ("plane", 4), ("plane", 8)])
    def test_inlier_noise_is_isotropic_gaussian_of_std_0_01(self, kind, dimension):
        sample = generate_sample(kind, dimension, 5)
        noise = sample.points[sample.labels].astype(np.float64) - sample.clean_inliers
        assert NOISE_STD == 0.01
        np.testing.assert_allclose(noise.std(axis=0), 0.01, rtol=0.08)
        np.testing.assert_allclose(noise.mean(axis=0), 0.0, atol=0.01 * 5 / np.sqrt(len(noise)))
        assert stats.kstest(noise.ravel(), stats.norm(scale=0.01).cdf).pvalue > 1e-3

    def test_noisy_inliers_mean_squared_distance_to_the_subspace_is_d_minus_k_sigma2(self):
        sample = generate_sample("plane", 8, 6)
        offset = sample.points[sample.labels].astype(np.float64) - sample.origin
        residual = offset - (offset @ sample.basis.T) @ sample.basis
        np.testing.assert_allclose(np.mean(np.sum(residual**2, axis=1)), (8 - 2) * 1e-4, rtol=0.05)

    def test_line_parameters_cover_the_chord_uniformly(self):
        sample = generate_sample("line", 4, 7)
        direction = sample.basis[0]
        s = (sample.clean_inliers - sample.origin) @ direction
        low, high = _dense_chord(sample.origin, direction)
        length = high - low
        assert low - 1e-4 <= s.min() <= low + 10 * length / len(s)
        assert high - 10 * length / len(s) <= s.max() <= high + 1e-4
        assert stats.kstest(s, stats.uniform(loc=low, scale=length).cdf).pvalue > 1e-3

    @pytest.mark.parametrize("dimension", [4, 8])
    def test_plane_parameters_are_uniform_over_the_in_cube_region(self, dimension):
        sample = generate_sample("plane", dimension, 8)
        s = (sample.clean_inliers - sample.origin) @ sample.basis.T
        reference = _in_plane_reference(sample.origin, sample.basis, 20_000, seed=99)
        for axis in range(2):
            assert stats.ks_2samp(s[:, axis], reference[:, axis]).pvalue > 1e-3
        angle, reference_angle = np.arctan2(s[:, 1], s[:, 0]), np.arctan2(reference[:, 1], reference[:, 0])
        assert stats.ks_2samp(angle, reference_angle).pvalue > 1e-3

    def test_plane_inliers_reach_the_cube_boundary(self):
        sample = generate_sample("plane", 4, 9)
        assert np.abs(sample.clean_inliers).max(axis=1).max() > 0.99

    def test_points_are_shuffled(self):
        sample = generate_sample("line", 4, 10)
        positions = np.flatnonzero(sample.labels)
        assert positions.min() < 100 and positions.max() > 9_900

    def test_same_seed_same_sample_and_generator_equals_seed(self):
        a = generate_sample("plane", 16, 11)
        b = generate_sample("plane", 16, np.random.default_rng(11))
        for field in ("points", "labels", "origin", "basis", "clean_inliers"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))

    def test_different_seeds_give_different_samples(self):
        a, b = generate_sample("line", 8, 12), generate_sample("line", 8, 13)
        assert not np.array_equal(a.origin, b.origin)

    def test_count_overrides(self):
        sample = generate_sample("line", 6, 0, num_inliers=30, num_points=100)
        assert sample.points.shape == (100, 6) and int(sample.labels.sum()) == 30

    @pytest.mark.parametrize(
        "kwargs,match",
        [
            ({"kind": "circle", "dimension": 4}, "kind"),
            ({"kind": "line", "dimension": 1}, "dimension"),
            ({"kind": "plane", "dimension": 2}, "dimension"),
            ({"kind": "line", "dimension": 5}, "num_inliers and num_points"),
            ({"kind": "line", "dimension": 4, "num_inliers": 0}, "num_inliers"),
            ({"kind": "line", "dimension": 4, "num_inliers": 10, "num_points": 5}, "num_points"),
        ],
    )
    def test_bad_arguments_raise(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            generate_sample(rng=0, **kwargs)


class TestLineChord:
    @pytest.mark.parametrize("dimension", [2, 4, 16, 32])
    def test_matches_a_dense_scan(self, dimension):
        rng = np.random.default_rng(dimension)
        origin = rng.uniform(-0.5, 0.5, dimension)
        direction = rng.standard_normal(dimension)
        direction /= np.linalg.norm(direction)
        np.testing.assert_allclose(line_chord(origin, direction), _dense_chord(origin, direction), atol=2e-6)

    def test_endpoints_lie_on_the_cube_boundary(self):
        origin, direction = np.array([0.2, -0.1, 0.4]), np.array([0.6, 0.0, 0.8])
        low, high = line_chord(origin, direction)
        np.testing.assert_allclose(np.abs(origin + low * direction).max(), 1.0)
        np.testing.assert_allclose(np.abs(origin + high * direction).max(), 1.0)
        np.testing.assert_allclose((low, high), (-1.75, 0.75))  # closed form: axis 2 binds both ends

    def test_zero_direction_raises(self):
        with pytest.raises(ValueError, match="direction"):
            line_chord(np.zeros(3), np.zeros(3))


class TestSubspaceDataset:
    def test_mixed_placement_cycles_through_the_placements(self):
        dataset = SubspaceDataset("line", 8, 3, placement="mixed", num_inliers=2, num_points=2)
        for i in range(6):
            expected = generate_sample("line", 8, np.random.default_rng([3, i]), num_inliers=2, num_points=2,
                                       placement=PLACEMENTS[i % 3])
            np.testing.assert_array_equal(dataset.sample(i).origin, expected.origin)

    def test_sample_i_is_generate_sample_with_seed_and_index(self):
        dataset = SubspaceDataset("line", 8, seed=5)
        expected = generate_sample("line", 8, np.random.default_rng([5, 3]))
        np.testing.assert_array_equal(dataset.sample(3).points, expected.points)

    def test_iteration_starts_at_start_and_restarts(self):
        dataset = SubspaceDataset("plane", 4, seed=1, start=2, num_inliers=5, num_points=20)
        first = [s.points for _, s in zip(range(3), dataset, strict=False)]
        again = [s.points for _, s in zip(range(3), dataset, strict=False)]
        for i, points in enumerate(first):
            np.testing.assert_array_equal(points, dataset.sample(2 + i).points)
            np.testing.assert_array_equal(points, again[i])

    def test_ranks_take_disjoint_interleaved_shards(self):
        shards = [
            SubspaceDataset("line", 4, seed=2, start=1, rank=r, world_size=2, num_inliers=3, num_points=9)
            for r in range(2)
        ]
        reference = SubspaceDataset("line", 4, seed=2, num_inliers=3, num_points=9)
        rank0 = [s.origin for _, s in zip(range(2), shards[0], strict=False)]
        rank1 = [s.origin for _, s in zip(range(2), shards[1], strict=False)]
        for got, index in zip(rank0 + rank1, (2, 4, 1, 3), strict=False):
            np.testing.assert_array_equal(got, reference.sample(index).origin)

    def test_dataloader_workers_reproduce_the_single_process_stream(self):
        dataset = SubspaceDataset("line", 4, seed=3, num_inliers=3, num_points=9)
        loader = torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=2)
        got = [s.origin for _, s in zip(range(4), loader, strict=False)]
        for index, origin in enumerate(got):
            np.testing.assert_array_equal(origin, dataset.sample(index).origin)

    @pytest.mark.parametrize(
        "kwargs,match",
        [
            ({"seed": -1}, "seed"),
            ({"seed": TEST_SEED}, "reserved"),
            ({"seed": SHIFTED_TEST_SEED}, "reserved"),
            ({"seed": 0, "placement": "edge"}, "placement"),
            ({"seed": 0, "start": -1}, "start"),
            ({"seed": 0, "rank": 2, "world_size": 2}, "rank"),
            ({"seed": 0, "kind": "cube"}, "kind"),
        ],
    )
    def test_bad_arguments_raise(self, kwargs, match):
        arguments = {"kind": "line", "dimension": 4} | kwargs
        with pytest.raises(ValueError, match=match):
            SubspaceDataset(**arguments)

"""hdcore.geometry.rigid: weighted and robust Procrustes against known transforms and a brute-force optimum."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from hdcore.geometry.errors import rotation_error_deg, translation_error
from hdcore.geometry.rigid import (
    apply_transform,
    invert_transform,
    make_transform,
    random_rotation,
    random_transform,
    robust_procrustes,
    robust_procrustes_batch,
    weighted_procrustes,
)


def _cost(R: np.ndarray, source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> float:
    """Weighted least-squares cost at rotation R with its optimal translation."""
    w = weights / weights.sum()
    t = w @ target - R @ (w @ source)
    return float(w @ np.sum((source @ R.T + t - target) ** 2, axis=1))


class TestWeightedProcrustes:
    def test_recovers_a_known_transform_exactly_without_noise(self):
        rng = np.random.default_rng(0)
        T = random_transform(rng, translation_range=5.0)
        source = rng.normal(size=(50, 3))
        np.testing.assert_allclose(weighted_procrustes(source, apply_transform(T, source)), T, atol=1e-10)

    def test_zero_weight_outliers_do_not_move_the_estimate(self):
        rng = np.random.default_rng(1)
        T = random_transform(rng, translation_range=2.0)
        source = rng.normal(size=(200, 3))
        target = apply_transform(T, source)
        target[40:] = rng.uniform(-10, 10, size=(160, 3))  # 80 % outliers
        weights = np.r_[rng.uniform(0.2, 1.0, 40), np.zeros(160)]
        np.testing.assert_allclose(weighted_procrustes(source, target, weights), T, atol=1e-10)

    def test_integer_weights_equal_repeated_rows(self):
        rng = np.random.default_rng(2)
        source, target = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
        counts = rng.integers(1, 4, size=20)
        repeated = weighted_procrustes(np.repeat(source, counts, axis=0), np.repeat(target, counts, axis=0))
        np.testing.assert_allclose(
            weighted_procrustes(source, target, counts.astype(float)), repeated, atol=1e-10
        )

    def test_mirrored_target_gives_the_best_proper_rotation_not_a_reflection(self):
        rng = np.random.default_rng(3)
        source = rng.normal(size=(30, 3)) * [3.0, 2.0, 0.5]
        target = source * [1.0, 1.0, -1.0]  # a reflection: the unconstrained optimum has det -1
        weights = rng.uniform(0.5, 1.0, 30)
        T = weighted_procrustes(source, target, weights)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-10)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # Independent reference: local optimization over rotation vectors from many random starts.
        best = min(
            minimize(
                lambda r: _cost(Rotation.from_rotvec(r).as_matrix(), source, target, weights),
                Rotation.random(random_state=seed).as_rotvec(),
                method="Nelder-Mead",
                options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000},
            ).fun
            for seed in range(8)
        )
        assert _cost(R, source, target, weights) <= best + 1e-8

    def test_noisy_data_match_the_brute_force_optimum(self):
        rng = np.random.default_rng(4)
        T = random_transform(rng)
        source = rng.normal(size=(40, 3))
        target = apply_transform(T, source) + rng.normal(scale=0.05, size=(40, 3))
        weights = rng.uniform(0.1, 1.0, 40)
        R = weighted_procrustes(source, target, weights)[:3, :3]
        result = minimize(
            lambda r: _cost(Rotation.from_rotvec(r).as_matrix(), source, target, weights),
            Rotation.from_matrix(T[:3, :3]).as_rotvec(),
            method="Nelder-Mead",
            options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000},
        )
        assert _cost(R, source, target, weights) <= result.fun + 1e-10

    @pytest.mark.parametrize(
        ("kwargs", "name"),
        [
            ({"source": np.zeros((5, 2))}, "source"),
            ({"target": np.zeros((4, 3))}, "same shape"),
            ({"weights": -np.ones(5)}, "non-negative"),
            ({"weights": np.zeros(5)}, "positive sum"),
            ({"weights": np.ones(4)}, "weights"),
            ({"source": np.full((5, 3), np.nan)}, "source"),
        ],
    )
    def test_bad_input_raises_naming_the_argument(self, kwargs, name):
        arguments = {"source": np.ones((5, 3)), "target": np.ones((5, 3)), "weights": np.ones(5), **kwargs}
        with pytest.raises(ValueError, match=name):
            weighted_procrustes(**arguments)


def _contaminated(seed: int, n: int, outlier_fraction: float, noise: float = 0.005):
    """n correspondences of a known transform; a fraction of targets replaced by uniform points (outliers)."""
    rng = np.random.default_rng(seed)
    T = random_transform(rng, 2.0)
    source = rng.uniform(-1, 1, (n, 3))
    target = apply_transform(T, source) + rng.normal(0, noise, (n, 3))
    outlier = rng.random(n) < outlier_fraction
    target[outlier] = rng.uniform(-3, 3, (outlier.sum(), 3))
    return T, source, target, outlier


class TestRobustProcrustes:
    @pytest.mark.parametrize("seed", range(5))
    def test_recovers_the_transform_where_least_squares_fails(self, seed):
        T, source, target, outlier = _contaminated(seed, 1000, 0.8)
        estimate, inlier = robust_procrustes(source, target, np.ones(len(source)), 0.03)
        assert rotation_error_deg(estimate[:3, :3], T[:3, :3]) < 0.5
        assert translation_error(estimate[:3, 3], T[:3, 3]) < 0.01
        np.testing.assert_array_equal(inlier, ~outlier)
        plain = weighted_procrustes(source, target)
        assert rotation_error_deg(plain[:3, :3], T[:3, :3]) > 5  # the outliers do break least squares

    def test_prior_weights_steer_it_through_more_outliers(self):
        T, source, target, outlier = _contaminated(7, 2000, 0.95)
        prior = np.where(outlier, 0.05, 0.9)  # a filter that ranks inliers higher, as the network does
        estimate, _ = robust_procrustes(source, target, prior, 0.03)
        assert rotation_error_deg(estimate[:3, :3], T[:3, :3]) < 0.5

    def test_outlier_free_input_gives_weighted_procrustes(self):
        _, source, target, _ = _contaminated(3, 200, 0.0)
        weights = np.random.default_rng(0).uniform(0.1, 1, 200)
        estimate, inlier = robust_procrustes(source, target, weights, 0.1)
        np.testing.assert_allclose(estimate, weighted_procrustes(source, target, weights), atol=1e-12)
        assert inlier.all()

    @pytest.mark.parametrize(
        "kwargs,name",
        [({"inlier_distance": 0.0}, "inlier_distance"), ({"inlier_distance": np.nan}, "inlier_distance"),
         ({"mu_factor": 1.0}, "mu_factor"), ({"max_iterations": 0}, "max_iterations"),
         ({"weights": -np.ones(10)}, "weights"), ({"weights": np.zeros(10)}, "weights")],
    )
    def test_bad_input_raises_naming_the_argument(self, kwargs, name):
        _, source, target, _ = _contaminated(0, 10, 0.0)
        arguments = {"source": source, "target": target, "weights": np.ones(10), "inlier_distance": 0.05, **kwargs}
        with pytest.raises(ValueError, match=name):
            robust_procrustes(**arguments)


class TestApplyTransform:
    def test_matches_homogeneous_multiplication(self):
        rng = np.random.default_rng(5)
        T, points = random_transform(rng), rng.normal(size=(7, 3))
        homogeneous = np.c_[points, np.ones(7)] @ T.T
        np.testing.assert_allclose(apply_transform(T, points), homogeneous[:, :3], atol=1e-12)

    def test_bad_points_raise_naming_them(self):
        with pytest.raises(ValueError, match="points"):
            apply_transform(np.eye(4), np.zeros((3, 4)))


class TestInvertTransform:
    def test_matches_the_matrix_inverse(self):
        T = random_transform(np.random.default_rng(6), translation_range=3.0)
        np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)


class TestMakeTransform:
    def test_stacks_rotation_and_translation(self):
        T = make_transform(np.eye(3) * 2, [1, 2, 3])
        np.testing.assert_array_equal(T, [[2, 0, 0, 1], [0, 2, 0, 2], [0, 0, 2, 3], [0, 0, 0, 1]])

    def test_bad_translation_raises_naming_it(self):
        with pytest.raises(ValueError, match="t must"):
            make_transform(np.eye(3), [1, 2])


class TestRandomRotation:
    def test_is_a_proper_rotation_and_deterministic_per_seed(self):
        R = random_rotation(7)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_array_equal(R, random_rotation(7))
        assert not np.allclose(R, random_rotation(8))

    def test_is_haar_uniform_mean_matrix_vanishes(self):
        rng = np.random.default_rng(9)
        mean = np.mean([random_rotation(rng) for _ in range(4000)], axis=0)
        # E[R] = 0 under the Haar measure; each entry has standard deviation 1/sqrt(3 * 4000) ~ 0.009.
        assert np.abs(mean).max() < 0.05


class TestRandomTransform:
    def test_translation_stays_in_range(self):
        rng = np.random.default_rng(10)
        assert all(
            np.abs(random_transform(rng, translation_range=0.5)[:3, 3]).max() <= 0.5 for _ in range(50)
        )

    def test_negative_range_raises_naming_it(self):
        with pytest.raises(ValueError, match="translation_range"):
            random_transform(0, translation_range=-1.0)


class TestRobustProcrustesBatch:
    def test_batch_equals_every_item_alone(self):
        # Different sizes, outlier fractions and distances: padding and per-item schedules must not leak.
        items = [_contaminated(20 + b, n, f) for b, (n, f) in enumerate([(50, 0.0), (400, 0.8), (1200, 0.6),
                                                                          (7, 0.0), (900, 0.9)])]
        rng = np.random.default_rng(3)
        weights = [rng.uniform(0.1, 1.0, len(s)) for _, s, _, _ in items]
        distances = [0.03, 0.03, 0.05, 0.02, 0.04]
        batch = robust_procrustes_batch([s for _, s, _, _ in items], [t for _, _, t, _ in items], weights, distances)
        for (_, s, t, _), w, c, (T_batch, inlier_batch) in zip(items, weights, distances, batch, strict=True):
            T_alone, inlier_alone = robust_procrustes(s, t, w, c)
            np.testing.assert_allclose(T_batch, T_alone, atol=1e-9)
            np.testing.assert_array_equal(inlier_batch, inlier_alone)

    def test_recovers_every_known_transform_through_outliers(self):
        items = [_contaminated(40 + b, 800, 0.75) for b in range(4)]
        batch = robust_procrustes_batch([s for _, s, _, _ in items], [t for _, _, t, _ in items],
                                        [np.ones(800)] * 4, [0.03] * 4)
        for (T, _, _, outlier), (estimate, inlier) in zip(items, batch, strict=True):
            assert rotation_error_deg(estimate[:3, :3], T[:3, :3]) < 0.5
            assert translation_error(estimate[:3, 3], T[:3, 3]) < 0.01
            np.testing.assert_array_equal(inlier, ~outlier)

    def test_empty_batch_and_bad_items(self):
        assert robust_procrustes_batch([], [], [], []) == []
        with pytest.raises(ValueError, match="same length"):
            robust_procrustes_batch([np.zeros((3, 3))], [], [np.ones(3)], [0.1])
        with pytest.raises(ValueError, match="weights"):
            robust_procrustes_batch([np.eye(3)], [np.eye(3)], [np.zeros(3)], [0.1])
        with pytest.raises(ValueError, match="inlier_distance"):
            robust_procrustes_batch([np.eye(3)], [np.eye(3)], [np.ones(3)], [0.0])

"""hdcore.geometry.consistency: pairwise length-consistency counts against a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.consistency import length_consistency_counts
from hdcore.geometry.rigid import apply_transform, random_transform


def _brute_force(source, target, tau, min_distance):
    """Every pair i != j, float64, no blocking or matmul form."""
    dx = np.linalg.norm(source[:, None] - source[None], axis=2)
    dy = np.linalg.norm(target[:, None] - target[None], axis=2)
    agree = (np.abs(dx - dy) < tau) & (dx >= min_distance)
    np.fill_diagonal(agree, False)
    return agree.sum(1)


def _correspondences(seed, count=400, inliers=120):
    rng = np.random.default_rng(seed)
    source = rng.uniform(-3.0, 3.0, (count, 3)) + 40.0  # far from the origin: the centring must not matter
    T = random_transform(rng, translation_range=5.0)
    target = apply_transform(T, source) + rng.normal(0, 0.005, (count, 3))
    target[inliers:] = rng.uniform(-3.0, 3.0, (count - inliers, 3))
    return source, target


@pytest.mark.parametrize(("tau", "min_distance"), [(0.1, None), (0.05, 0.3), (0.2, 0.0)])
def test_counts_equal_the_brute_force_count_over_all_pairs(tau, min_distance):
    source, target = _correspondences(0)
    expected = _brute_force(source, target, tau, tau if min_distance is None else min_distance)
    counts = length_consistency_counts(source, target, tau, min_distance=min_distance)
    # Float32 distances may flip a pair lying within ~1e-5 m of the tolerance; such pairs are rare.
    assert counts.dtype == np.float32
    assert np.abs(counts - expected).max() <= 1
    assert np.mean(counts != expected) < 0.01


def test_true_matches_agree_with_each_other_and_false_ones_by_chance():
    source, target = _correspondences(1)
    counts = length_consistency_counts(source, target, 0.05)
    assert counts[:120].min() > 100  # each inlier agrees with (almost) every other inlier at least min_distance away
    assert np.median(counts[120:]) < 20


def test_counts_are_invariant_to_a_rigid_motion_of_either_cloud():
    source, target = _correspondences(2)
    T = random_transform(np.random.default_rng(3), translation_range=10.0)
    before = length_consistency_counts(source, target, 0.1)
    after = length_consistency_counts(apply_transform(T, source), target, 0.1)
    assert np.abs(before - after).max() <= 1


def test_subsampled_references_estimate_the_full_count():
    source, target = _correspondences(4, count=2000, inliers=600)
    full = length_consistency_counts(source, target, 0.05, max_references=10_000)
    estimate = length_consistency_counts(source, target, 0.05, max_references=500)
    # 500 of 2000 references: the inliers' counts (~600) are estimated to within a few per cent on average.
    np.testing.assert_allclose(estimate[:600].mean(), full[:600].mean(), rtol=0.05)
    assert estimate[600:].mean() < 0.1 * estimate[:600].mean()


def test_fewer_than_two_rows_give_zeros():
    assert length_consistency_counts(np.zeros((1, 3)), np.zeros((1, 3)), 0.1).tolist() == [0.0]
    assert length_consistency_counts(np.zeros((0, 3)), np.zeros((0, 3)), 0.1).shape == (0,)


@pytest.mark.parametrize(("kwargs", "name"), [({"tau": 0.0}, "tau"), ({"tau": float("nan")}, "tau"),
                                              ({"tau": 0.1, "min_distance": -1.0}, "min_distance"),
                                              ({"tau": 0.1, "max_references": 0}, "max_references")])
def test_bad_arguments_raise_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        length_consistency_counts(np.zeros((4, 3)), np.zeros((4, 3)), **kwargs)

"""hdcore.geometry.consistency: pairwise length consistency against a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.consistency import length_consistency
from hdcore.geometry.rigid import apply_transform, random_transform


def _compatibility(source, target, tau, min_distance):
    """Every pair i != j, float64, no blocking or matmul form."""
    dx = np.linalg.norm(source[:, None] - source[None], axis=2)
    dy = np.linalg.norm(target[:, None] - target[None], axis=2)
    agree = (np.abs(dx - dy) < tau) & (dx >= min_distance)
    np.fill_diagonal(agree, False)
    return agree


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
    expected = _compatibility(source, target, tau, tau if min_distance is None else min_distance).sum(1)
    counts, spectral = length_consistency(source, target, tau, min_distance=min_distance)
    # Float32 distances may flip a pair lying within ~1e-5 m of the tolerance; such pairs are rare.
    assert counts.dtype == np.float32 and spectral is None
    assert np.abs(counts - expected).max() <= 1
    assert np.mean(counts != expected) < 0.01


def test_spectral_score_is_the_power_iteration_of_the_compatibility_matrix():
    source, target = _correspondences(5, count=300, inliers=60)
    C = _compatibility(source, target, 0.05, 0.05).astype(np.float64)
    s = C.sum(1)
    for _ in range(3):
        s = C @ (s / s.max())
    _, spectral = length_consistency(source, target, 0.05, spectral_iterations=3)
    assert spectral.dtype == np.float32 and spectral.max() == pytest.approx(1.0)
    np.testing.assert_allclose(spectral, s / s.max(), atol=1e-3)


@pytest.mark.parametrize("count", [300, 2500])  # kept blocks, and (with a tiny cache) recomputed blocks
def test_spectral_score_separates_true_matches_from_chance_agreement(count, monkeypatch):
    if count > 1000:
        monkeypatch.setattr("hdcore.geometry.consistency._KEEP_ENTRIES", 1)
    source, target = _correspondences(6, count=count, inliers=count // 5)
    counts, spectral = length_consistency(source, target, 0.05, spectral_iterations=3)
    inliers = count // 5
    assert spectral[:inliers].min() > 0.5 > spectral[inliers:].max()
    assert counts[:inliers].min() > counts[inliers:].max()


def test_true_matches_agree_with_each_other_and_false_ones_by_chance():
    source, target = _correspondences(1)
    counts, _ = length_consistency(source, target, 0.05)
    assert counts[:120].min() > 100  # each inlier agrees with (almost) every other inlier at least min_distance away
    assert np.median(counts[120:]) < 20


def test_scores_are_invariant_to_a_rigid_motion_of_either_cloud():
    source, target = _correspondences(2)
    T = random_transform(np.random.default_rng(3), translation_range=10.0)
    before = length_consistency(source, target, 0.1, spectral_iterations=2)
    after = length_consistency(apply_transform(T, source), target, 0.1, spectral_iterations=2)
    assert np.abs(before[0] - after[0]).max() <= 1
    np.testing.assert_allclose(before[1], after[1], atol=0.02)


def test_subsampled_references_estimate_the_full_count():
    source, target = _correspondences(4, count=2000, inliers=600)
    full, _ = length_consistency(source, target, 0.05, max_references=10_000)
    estimate, _ = length_consistency(source, target, 0.05, max_references=500)
    # 500 of 2000 references: the inliers' counts (~600) are estimated to within a few per cent on average.
    np.testing.assert_allclose(estimate[:600].mean(), full[:600].mean(), rtol=0.05)
    assert estimate[600:].mean() < 0.1 * estimate[:600].mean()


def test_fewer_than_two_rows_give_zeros():
    counts, spectral = length_consistency(np.zeros((1, 3)), np.zeros((1, 3)), 0.1, spectral_iterations=3)
    assert counts.tolist() == [0.0] and spectral.tolist() == [0.0]
    assert length_consistency(np.zeros((0, 3)), np.zeros((0, 3)), 0.1)[0].shape == (0,)


@pytest.mark.parametrize(("kwargs", "name"), [({"tau": 0.0}, "tau"), ({"tau": float("nan")}, "tau"),
                                              ({"tau": 0.1, "min_distance": -1.0}, "min_distance"),
                                              ({"tau": 0.1, "max_references": 0}, "max_references"),
                                              ({"tau": 0.1, "spectral_iterations": -1}, "spectral_iterations")])
def test_bad_arguments_raise_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        length_consistency(np.zeros((4, 3)), np.zeros((4, 3)), **kwargs)

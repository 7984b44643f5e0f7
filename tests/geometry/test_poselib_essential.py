"""hdcore.geometry.estimators.poselib_essential: searches on row subsets (``searches``), how the subsets are chosen
(``spread_rows``, ``probability_searches``) and the choice among their poses on every row."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.epipolar import essential_from_pose, sampson_distances
from hdcore.geometry.estimators.poselib_essential import (
    CONFIDENT_SEARCH_MAX_FRACTION,
    CONFIDENT_SEARCH_MIN_ROWS,
    confident_rows,
    estimate_relative_pose,
    probability_searches,
    refine_on_rows,
    refine_pose,
    spread_rows,
)
from tests.geometry.test_epipolar import rotation_angle_deg, two_view_scene

THRESHOLD = 2e-3  # Sampson, normalized units (the pipelines' PoseLib threshold)


def _moved_by_refining(x1, x2, R, t) -> float:
    """Degrees a pose's rotation moves when refined again on its consensus set among all rows."""
    consensus = sampson_distances(x1, x2, essential_from_pose(R, t)[None])[0] < THRESHOLD**2
    return rotation_angle_deg(refine_pose(x1, x2, R, t, consensus, THRESHOLD)[0], R)


def _two_motions(first_n: int = 100, second_n: int = 400):
    """``first_n`` matches of one motion ranked first, ``second_n`` of another below them (noise 0.3 px)."""
    first, second = two_view_scene(seed=14, n=first_n, noise_px=0.3), two_view_scene(seed=15, n=second_n, noise_px=0.3)
    return np.concatenate([first.x1, second.x1]), np.concatenate([first.x2, second.x2]), first.R, second.R


def test_the_search_sees_its_rows_and_the_refinement_all_of_them():
    # 2,048 matches at 50 % outliers in random order, the search on the first 512: the consensus set is over every
    # row and holds the true matches far below the searched ones, and the pose is refined on all of them
    # (refining it again barely moves it, while PoseLib's pose of the first 512 rows alone moves several times more).
    scene = two_view_scene(seed=12, n=2048, outlier_ratio=0.5, noise_px=0.5)
    order = np.random.default_rng(2).permutation(2048)
    x1, x2, inlier = scene.x1[order], scene.x2[order], scene.inlier[order]
    R, t, consensus = estimate_relative_pose(x1, x2, THRESHOLD, iterations=10_000, progressive=True,
                                             searches=[np.arange(512)])
    assert consensus.shape == (2048,)
    assert consensus[512:][inlier[512:]].mean() > 0.9
    assert inlier[consensus].mean() > 0.95
    assert rotation_angle_deg(R, scene.R) < 0.5
    R_rows, t_rows, _ = estimate_relative_pose(x1[:512], x2[:512], THRESHOLD, iterations=10_000, progressive=True)
    assert _moved_by_refining(x1, x2, R, t) < 0.01 < _moved_by_refining(x1, x2, R_rows, t_rows)


def test_the_first_rows_decide_the_motion_and_spread_rows_do_not():
    # The full search takes the larger consensus (the second motion); a search on the first 100 rows takes the
    # first motion (the risk of a search on the top of a ranking); two interleaved subsets spread over the ranking
    # hold both motions in proportion and take the full search's.
    x1, x2, R_first, R_second = _two_motions()
    R_full = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True)[0]
    R_rows = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True,
                                    searches=[np.arange(100)])[0]
    spread = [spread_rows(500, 150, 0.0, 2), spread_rows(500, 150, 0.5, 2)]
    R_spread = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True, searches=spread)[0]
    assert rotation_angle_deg(R_full, R_second) < 0.5 < rotation_angle_deg(R_full, R_first)
    assert rotation_angle_deg(R_rows, R_first) < 0.5 < rotation_angle_deg(R_rows, R_second)
    assert rotation_angle_deg(R_spread, R_second) < 0.5


@pytest.mark.parametrize("searches", [[np.arange(100), np.arange(100, 500)], [np.arange(100, 500), np.arange(100)]])
def test_the_pose_of_least_msac_cost_over_all_rows_wins_whatever_the_subset_order(searches):
    # One subset holds only the first motion, the other only the second: each search finds its own motion, and
    # the comparison on all 500 rows keeps the second (400 inliers against 100), first or last.
    x1, x2, R_first, R_second = _two_motions()
    R, _, consensus = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True, searches=searches)
    assert rotation_angle_deg(R, R_second) < 0.5
    assert consensus[100:].mean() > 0.95 and consensus[:100].mean() < 0.2


def test_spread_rows_interleave_and_span_the_ranking():
    a, b = spread_rows(1000, 100, 0.0, 2), spread_rows(1000, 100, 0.5, 2)
    assert len(a) == len(b) == 100 and not np.intersect1d(a, b).size
    assert np.all(np.diff(a) > 0) and np.all(np.diff(b) > 0)
    assert a[0] == 0 and b[-1] == 999  # together from the first row to the last
    assert np.abs(np.diff(np.sort(np.concatenate([a, b]))) - 999 / 199).max() <= 1  # evenly, step (n-1)/(2c-1)
    np.testing.assert_array_equal(spread_rows(7, 7), np.arange(7))
    np.testing.assert_array_equal(spread_rows(10, 1), [0])
    for kwargs, message in (({"n": 5, "count": 6}, "count must be"), ({"n": 5, "count": 0}, "count must be"),
                            ({"n": 5, "count": 2, "offset": 1.0}, "offset"), ({"n": 5, "count": 2, "subsets": 0}, "subsets")):
        with pytest.raises(ValueError, match=message):
            spread_rows(**kwargs)


def test_probability_searches_size_each_subset_for_the_expected_inliers():
    # 2,000 rows at p = 0.5: 1,000 expected inliers; E = 256 -> two subsets of ceil(2000 * 256 / 1000) = 512 rows.
    searches = probability_searches(np.full(2000, 0.5), 256)
    assert searches is not None and [len(s) for s in searches] == [512, 512]
    assert not np.intersect1d(*searches).size
    # Confident rows: at least E rows each, even when p sums to nearly N.
    assert [len(s) for s in probability_searches(np.ones(1000), 256)] == [256, 256]
    # Too few expected inliers for two subsets of E (or too few rows): one full search.
    assert probability_searches(np.full(2000, 0.2), 256) is None  # 400 expected, 2 x 1,280 rows > 2,000
    assert probability_searches(np.ones(400), 256) is None
    assert probability_searches(np.zeros(1000), 256) is None
    with pytest.raises(ValueError, match="expected_inliers"):
        probability_searches(np.ones(100), 4)


def _ranked(confident: int, doubtful: int) -> np.ndarray:
    """Decreasing probabilities: ``confident`` rows at 0.9, then ``doubtful`` rows from 0.45 down to 0.05."""
    return np.concatenate([np.full(confident, 0.9), np.linspace(0.45, 0.05, doubtful)])


def test_confident_rows_are_the_leading_confident_ones_between_the_bounds():
    assert CONFIDENT_SEARCH_MIN_ROWS == 32 and CONFIDENT_SEARCH_MAX_FRACTION == 0.5
    np.testing.assert_array_equal(confident_rows(_ranked(40, 760), 0.5), np.arange(40))
    np.testing.assert_array_equal(confident_rows(_ranked(32, 768), 0.5), np.arange(32))  # the fewest
    np.testing.assert_array_equal(confident_rows(_ranked(100, 100), 0.5), np.arange(100))  # half, the most
    assert confident_rows(_ranked(31, 769), 0.5) is None  # too few: the full search keeps the rare true match
    assert confident_rows(_ranked(101, 99), 0.5) is None  # over half: the full search stops early by itself
    assert confident_rows(_ranked(40, 760), 0.95) is None  # the cutoff is the caller's
    assert confident_rows(np.zeros(0), 0.5) is None
    with pytest.raises(ValueError, match="decreasing order"):
        confident_rows(_ranked(40, 760)[::-1], 0.5)


def test_bad_searches_raise_naming_them():
    scene = two_view_scene(seed=16, n=50)
    for bad in ([np.arange(4)], [np.arange(10), np.array([0, 1, 2, 3, 60])], [np.linspace(0, 1, 10)],
                [np.arange(10).reshape(2, 5)]):
        with pytest.raises(ValueError, match=r"searches\[\d\] must be"):
            estimate_relative_pose(scene.x1, scene.x2, THRESHOLD, iterations=100, searches=bad)


def test_refine_on_rows_fits_the_given_rows_only():
    # Exact rows 0-79 and rows 80-199 off by ~1 px: from a pose 0.5 deg away, refining on the exact rows (as a mask
    # or as indices) lands on the true pose; on fewer than 5 rows the pose is returned untouched.
    from scipy.spatial.transform import Rotation

    scene = two_view_scene(seed=16, n=200)
    x2 = scene.x2.copy()
    x2[80:] += np.random.default_rng(3).normal(0, 0.0012, (120, 2))
    R0 = Rotation.from_rotvec([0.0, np.deg2rad(0.5), 0.0]).as_matrix() @ scene.R
    exact = np.arange(200) < 80
    for rows in (exact, np.flatnonzero(exact)):
        R, t = refine_on_rows(scene.x1, x2, R0, scene.t, rows, THRESHOLD)
        np.testing.assert_allclose(R, scene.R, atol=1e-6)
        np.testing.assert_allclose(t, scene.t, atol=1e-6)
    R_all, _ = refine_on_rows(scene.x1, x2, R0, scene.t, np.ones(200, bool), THRESHOLD)
    assert rotation_angle_deg(R_all, scene.R) > 1e-3  # the noisy rows pull the fit away
    R, t = refine_on_rows(scene.x1, x2, R0, scene.t, np.arange(4), THRESHOLD)
    assert R is R0 and t is scene.t

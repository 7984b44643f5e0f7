"""hdcore.geometry.estimators.poselib_essential: the search on the first rows only (``scored_rows``)."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.epipolar import essential_from_pose, sampson_distances
from hdcore.geometry.estimators.poselib_essential import estimate_relative_pose, refine_pose
from tests.geometry.test_epipolar import rotation_angle_deg, two_view_scene

THRESHOLD = 2e-3  # Sampson, normalized units (the pipelines' PoseLib threshold)


def _moved_by_refining(x1, x2, R, t) -> float:
    """Degrees a pose's rotation moves when refined again on its consensus set among all rows."""
    consensus = sampson_distances(x1, x2, essential_from_pose(R, t)[None])[0] < THRESHOLD**2
    return rotation_angle_deg(refine_pose(x1, x2, R, t, consensus, THRESHOLD)[0], R)


def test_scored_rows_at_or_above_the_row_count_is_the_plain_search():
    scene = two_view_scene(seed=13, n=300, outlier_ratio=0.4, noise_px=0.5)
    plain = estimate_relative_pose(scene.x1, scene.x2, THRESHOLD, iterations=2000, progressive=True)
    capped = estimate_relative_pose(scene.x1, scene.x2, THRESHOLD, iterations=2000, progressive=True, scored_rows=300)
    for a, b in zip(plain, capped, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_search_sees_the_first_rows_and_the_refinement_all_of_them():
    # 2,048 matches at 50 % outliers in random order, the search on the first 512: the consensus set is over every
    # row and holds the true matches far below the searched ones, and the pose is refined on all of them
    # (refining it again barely moves it, while PoseLib's pose of the first 512 rows alone moves several times more).
    scene = two_view_scene(seed=12, n=2048, outlier_ratio=0.5, noise_px=0.5)
    order = np.random.default_rng(2).permutation(2048)
    x1, x2, inlier = scene.x1[order], scene.x2[order], scene.inlier[order]
    R, t, consensus = estimate_relative_pose(x1, x2, THRESHOLD, iterations=10_000, progressive=True, scored_rows=512)
    assert consensus.shape == (2048,)
    assert consensus[512:][inlier[512:]].mean() > 0.9
    assert inlier[consensus].mean() > 0.95
    assert rotation_angle_deg(R, scene.R) < 0.5
    R_rows, t_rows, _ = estimate_relative_pose(x1[:512], x2[:512], THRESHOLD, iterations=10_000, progressive=True)
    assert _moved_by_refining(x1, x2, R, t) < 0.01 < _moved_by_refining(x1, x2, R_rows, t_rows)


def test_the_first_rows_decide_the_motion():
    # 100 matches of one motion ranked first, 400 of another below them: the full search takes the larger
    # consensus, the one on the first 100 rows their motion (the risk of a search on the top of a ranking).
    first, second = two_view_scene(seed=14, n=100, noise_px=0.3), two_view_scene(seed=15, n=400, noise_px=0.3)
    x1, x2 = np.concatenate([first.x1, second.x1]), np.concatenate([first.x2, second.x2])
    R_full = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True)[0]
    R_rows = estimate_relative_pose(x1, x2, THRESHOLD, iterations=2000, progressive=True, scored_rows=100)[0]
    assert rotation_angle_deg(R_full, second.R) < 0.5 < rotation_angle_deg(R_full, first.R)
    assert rotation_angle_deg(R_rows, first.R) < 0.5 < rotation_angle_deg(R_rows, second.R)


def test_bad_scored_rows_raise_naming_it():
    scene = two_view_scene(seed=16, n=50)
    with pytest.raises(ValueError, match="scored_rows must be >= 5"):
        estimate_relative_pose(scene.x1, scene.x2, THRESHOLD, iterations=100, scored_rows=4)

"""hdcore.pipelines.essential: normalization, the 4D network input, E / R / t estimation, image matching."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.epipolar import sampson_distances
from hdcore.inference import NetworkInput
from hdcore.pipelines.essential import (
    ESTIMATORS,
    PROSAC_THRESHOLD,
    RANSAC_THRESHOLDS,
    SUBSET_MIN_ITERATIONS,
    KeypointChanges,
    correspondence_input,
    default_threshold,
    estimate_essential,
    match_images,
    normalize_matches,
    takes_keypoint_changes,
    takes_ratios,
)
from tests.geometry.test_epipolar import (
    K_TEST,
    direction_angle_deg,
    essential_distance,
    rotation_angle_deg,
    two_view_scene,
)
from tests.geometry.test_matching import warped_pair


class TestNormalizeMatches:
    def test_K2_defaults_to_K1(self):
        scene = two_view_scene(seed=0, n=20)
        x1, x2 = normalize_matches(scene.points1, scene.points2, K_TEST)
        np.testing.assert_allclose(x1, scene.x1, atol=1e-12)
        np.testing.assert_allclose(x2, scene.x2, atol=1e-12)

    def test_each_camera_uses_its_own_intrinsics(self):
        scene = two_view_scene(seed=1, n=20)
        K2 = np.array([[800.0, 0.0, 400.0], [0.0, 800.0, 300.0], [0.0, 0.0, 1.0]])
        points2 = scene.x2 * 800.0 + [400.0, 300.0]
        _, x2 = normalize_matches(scene.points1, points2, K_TEST, K2)
        np.testing.assert_allclose(x2, scene.x2, atol=1e-12)

    @pytest.mark.parametrize("arguments, field", [
        ({"K1": np.zeros((3, 3))}, "K1"),
        ({"K2": np.eye(2)}, "K2"),
        ({"points2": np.zeros((5, 2))}, "points2"),
        ({"points1": np.full((10, 2), np.nan)}, "points1"),
        ({"dist1": [0.1, 0.2]}, "dist1"),
        ({"dist2": [0.1, 0.0, 0.0, np.inf]}, "dist2"),
    ])
    def test_bad_input_raises_naming_the_argument(self, arguments, field):
        scene = two_view_scene(seed=2, n=10)
        kwargs = {"points1": scene.points1, "points2": scene.points2, "K1": K_TEST, "K2": None, "dist1": None, "dist2": None}
        kwargs.update(arguments)
        with pytest.raises(ValueError, match=field):
            normalize_matches(**kwargs)


class TestCorrespondenceInput:
    def test_grid_is_the_coordinates_over_the_quantization_and_features_are_the_coordinates(self):
        scene = two_view_scene(seed=3, n=50)
        item = correspondence_input(scene.x1, scene.x2)
        assert isinstance(item, NetworkInput)
        expected = np.column_stack([scene.x1, scene.x2])
        np.testing.assert_allclose(item.grid_points, expected / 0.01, rtol=1e-12)
        assert item.features.dtype == np.float32 and item.features.shape == (50, 4)
        np.testing.assert_allclose(item.features, expected, rtol=1e-6)

    def test_rejects_mismatched_lengths(self):
        with pytest.raises(ValueError, match="x2 must have as many rows as x1"):
            correspondence_input(np.zeros((4, 2)), np.zeros((3, 2)))


class TestEstimateEssential:
    @pytest.mark.parametrize("estimator", ["magsac", "ransac", "poselib", "poselib_prosac"])
    def test_robust_estimators_recover_a_known_pose_at_50_percent_outliers(self, estimator):
        scene = two_view_scene(seed=4, n=400, outlier_ratio=0.5, noise_px=0.3)
        estimate = estimate_essential(scene.x1, scene.x2, np.ones(400), estimator=estimator, threshold=0.0)
        assert estimate.reason is None
        assert rotation_angle_deg(estimate.rotation, scene.R) < 1.0
        assert direction_angle_deg(estimate.translation, scene.t) < 1.0
        np.testing.assert_allclose(np.linalg.norm(estimate.translation), 1.0, atol=1e-9)
        assert essential_distance(estimate.essential, scene.E) < 0.03
        # The consensus set is mostly the true inliers.
        assert np.mean(scene.inlier[estimate.model_inliers]) > 0.95

    def test_weighted_eight_point_uses_the_probabilities_above_threshold(self):
        # A network that flags the true matches (0.9) and not the outliers (0.1), at 50 % outliers.
        scene = two_view_scene(seed=5, n=300, outlier_ratio=0.5, noise_px=0.3)
        probability = np.where(scene.inlier, 0.9, 0.1)
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator="weighted8pt", threshold=0.5)
        assert rotation_angle_deg(estimate.rotation, scene.R) < 1.0
        assert direction_angle_deg(estimate.translation, scene.t) < 1.0
        np.testing.assert_array_equal(estimate.inliers, np.flatnonzero(scene.inlier))
        assert estimate.num_inliers == scene.inlier.sum()

    def test_prosac_maps_its_consensus_set_back_to_the_input_rows(self):
        # 70 % outliers, the true matches ranked first by the probabilities: the consensus set, reported in the
        # caller's row order, is the true inliers although PoseLib saw the matches reordered.
        scene = two_view_scene(seed=8, n=400, outlier_ratio=0.7, noise_px=0.3)
        rng = np.random.default_rng(0)
        probability = np.where(scene.inlier, rng.uniform(0.5, 1.0, 400), rng.uniform(0.05, 0.6, 400))
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", threshold=0.05)
        assert rotation_angle_deg(estimate.rotation, scene.R) < 1.0
        assert np.mean(scene.inlier[estimate.model_inliers]) > 0.95
        assert scene.inlier[estimate.model_inliers].sum() > 0.9 * scene.inlier.sum()


    def test_subset_search_maps_its_consensus_set_over_every_predicted_inlier(self):
        # 2,000 matches at 30 % outliers, confident probabilities: E = 128 searches two subsets of ~200 rows each,
        # and the pose and its consensus set (in the caller's row order) are those of the full search.
        scene = two_view_scene(seed=9, n=2000, outlier_ratio=0.3, noise_px=0.3)
        rng = np.random.default_rng(1)
        probability = np.where(scene.inlier, rng.uniform(0.6, 1.0, 2000), rng.uniform(0.05, 0.5, 2000))
        full = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac")
        subsets = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", search_inliers=128)
        assert rotation_angle_deg(subsets.rotation, scene.R) < 0.2
        assert rotation_angle_deg(subsets.rotation, full.rotation) < 0.05
        assert np.mean(scene.inlier[subsets.model_inliers]) > 0.95
        assert scene.inlier[subsets.model_inliers].sum() > 0.95 * scene.inlier.sum()
        assert len(np.setxor1d(subsets.model_inliers, full.model_inliers)) < 0.01 * len(full.model_inliers)
    def test_subset_searches_run_their_own_minimum_of_hypotheses_and_a_full_search_poselibs(self, monkeypatch):
        import hdcore.pipelines.essential as pipeline

        calls = []
        real = pipeline.estimate_relative_pose

        def recording(*args, **kwargs):
            calls.append((kwargs["searches"] is not None, kwargs["min_iterations"]))
            return real(*args, **kwargs)

        monkeypatch.setattr(pipeline, "estimate_relative_pose", recording)
        scene = two_view_scene(seed=9, n=2000, outlier_ratio=0.3, noise_px=0.3)
        probability = np.where(scene.inlier, 0.9, 0.2)
        estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", search_inliers=128)
        estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac")
        assert calls == [(True, SUBSET_MIN_ITERATIONS), (False, None)]
        assert 0 < SUBSET_MIN_ITERATIONS < 1000  # PoseLib's own minimum, which one full search keeps

    def test_the_final_refinement_fits_only_the_confident_consensus_matches(self):
        # 100 exact matches at p = 0.9 and 300 at p = 0.1 with ~1 px of noise in image 2, nearly all inside
        # PoseLib's threshold: PoseLib fits all 400 (off by ~0.03 deg); refined on p >= 0.5 the pose is the exact one,
        # and the consensus set is re-selected under it.
        scene = two_view_scene(seed=31, n=400)
        x2 = scene.x2.copy()
        x2[100:] += np.random.default_rng(1).normal(0, 0.0012, (300, 2))
        probability = np.where(np.arange(400) < 100, 0.9, 0.1)
        plain = estimate_essential(scene.x1, x2, probability, estimator="poselib_prosac")
        refined = estimate_essential(scene.x1, x2, probability, estimator="poselib_prosac", refine_probability=0.5)
        assert rotation_angle_deg(plain.rotation, scene.R) > 5e-3
        np.testing.assert_allclose(refined.rotation, scene.R, atol=1e-6)
        np.testing.assert_allclose(refined.translation, scene.t, atol=1e-6)
        consensus = sampson_distances(scene.x1, x2, refined.essential[None])[0] < RANSAC_THRESHOLDS["poselib_prosac"]**2
        np.testing.assert_array_equal(refined.model_inliers, np.flatnonzero(consensus))
        # Fewer than 5 confident consensus matches: nothing to refine on, PoseLib's pose stands.
        few = estimate_essential(scene.x1, x2, probability, estimator="poselib_prosac", refine_probability=0.95)
        np.testing.assert_array_equal(few.rotation, plain.rotation)

    @pytest.mark.parametrize("estimator", ESTIMATORS)
    def test_without_a_threshold_each_estimator_gets_its_default(self, estimator):
        # PROSAC keeps the doubtful matches (p >= 0.05) and orders them; the others take the hard decision 0.5.
        scene = two_view_scene(seed=9, n=200, outlier_ratio=0.3, noise_px=0.3)
        probability = np.random.default_rng(1).uniform(0.0, 1.0, 200)
        expected = PROSAC_THRESHOLD if estimator == "poselib_prosac" else 0.5
        assert default_threshold(estimator) == expected
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator=estimator)
        np.testing.assert_array_equal(estimate.inliers, np.flatnonzero(probability >= expected))
        explicit = estimate_essential(scene.x1, scene.x2, probability, estimator=estimator, threshold=0.3)
        np.testing.assert_array_equal(explicit.inliers, np.flatnonzero(probability >= 0.3))

    def test_poselib_seed_is_deterministic_and_reaches_poselib(self):
        # 60 % outliers and 1 px noise: different RANSAC seeds end in slightly different poses, one seed in one.
        scene = two_view_scene(seed=10, n=200, outlier_ratio=0.6, noise_px=1.0)
        ones = np.ones(200)

        def essential(seed):
            return estimate_essential(scene.x1, scene.x2, ones, estimator="poselib", threshold=0.0,
                                      seed=seed).essential

        np.testing.assert_array_equal(essential(1), essential(1))
        assert any(essential_distance(essential(seed), essential(0)) > 1e-6 for seed in (1, 2, 3))

    def test_weighted_eight_point_is_exact_on_exact_matches(self):
        scene = two_view_scene(seed=6, n=100)
        estimate = estimate_essential(scene.x1, scene.x2, np.full(100, 0.7), estimator="weighted8pt")
        assert essential_distance(estimate.essential, scene.E) < 1e-9
        # Compare the matrices, not the angle: arccos of a float64 trace near 1 resolves only ~1.2e-6 deg (one ulp
        # of the trace is an angle of sqrt(2 * 2.2e-16) rad), so an angle bound below ~1e-5 deg depends on the BLAS.
        np.testing.assert_allclose(estimate.rotation, scene.R, atol=1e-9)
        assert rotation_angle_deg(estimate.rotation, scene.R) < 1e-4

    @pytest.mark.parametrize("estimator", ESTIMATORS)
    def test_too_few_predicted_inliers_give_no_estimate_and_a_reason(self, estimator):
        scene = two_view_scene(seed=7, n=50)
        probability = np.zeros(50)
        probability[:4] = 0.99
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator=estimator)
        assert estimate.essential is None and estimate.rotation is None and estimate.translation is None
        assert "4 predicted inliers" in estimate.reason
        assert estimate.num_inliers == 4 and len(estimate.model_inliers) == 0 and len(estimate.verified_inliers) == 0

    def test_min_confident_ends_the_estimate_before_any_search_below_it_and_not_at_it(self, monkeypatch):
        import hdcore.pipelines.essential as pipeline

        # 6 matches the network is sure of (0.9), 194 it doubts (0.3): all 200 pass PROSAC's 0.05 threshold.
        scene = two_view_scene(seed=13, n=200, noise_px=0.3)
        probability = np.full(200, 0.3)
        probability[:6] = 0.9
        searches = []
        search = pipeline.estimate_relative_pose
        monkeypatch.setattr(pipeline, "estimate_relative_pose", lambda *a, **k: searches.append(1) or search(*a, **k))
        skipped = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", min_confident=7)
        assert skipped.essential is None and skipped.rotation is None and searches == []
        assert "6 matches with probability >= 0.5" in skipped.reason and "min_confident is 7" in skipped.reason
        assert skipped.num_inliers == 200 and len(skipped.model_inliers) == 0
        run = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", min_confident=6)
        assert searches == [1] and run.reason is None
        assert rotation_angle_deg(run.rotation, scene.R) < 1.0

    def _padded_scene(self):
        """60 matches the network is sure of (0.9), then 540 it doubts (0.3): 60 more true ones and 480 outliers."""
        true = two_view_scene(seed=21, n=120, noise_px=0.3)
        outliers = two_view_scene(seed=22, n=480, outlier_ratio=1.0)
        x1, x2 = np.concatenate([true.x1, outliers.x1]), np.concatenate([true.x2, outliers.x2])
        probability = np.full(600, 0.3)
        probability[:60] = 0.9
        return x1, x2, probability, true.R

    @pytest.mark.parametrize("search_inliers", [None, 128])
    def test_confident_search_searches_the_confident_rows_and_keeps_the_doubtful_true_ones(self, monkeypatch,
                                                                                         search_inliers):
        import hdcore.pipelines.essential as pipeline

        # 60 confident rows of 600 (10 %): the 222 expected inliers are too few for two subsets of 128, so without
        # confident_search one full search runs; with it, the search is on the 60 confident rows alone, and the
        # pose's consensus among all rows still takes in the 60 true matches the network doubted.
        x1, x2, probability, R = self._padded_scene()
        searched = []
        search = pipeline.estimate_relative_pose
        monkeypatch.setattr(pipeline, "estimate_relative_pose",
                            lambda *a, **k: searched.append(k["searches"]) or search(*a, **k))
        full = estimate_essential(x1, x2, probability, estimator="poselib_prosac", search_inliers=search_inliers)
        fast = estimate_essential(x1, x2, probability, estimator="poselib_prosac", search_inliers=search_inliers,
                                  confident_search=True)
        assert searched[0] is None
        assert len(searched[1]) == 1
        np.testing.assert_array_equal(searched[1][0], np.arange(60))
        for estimate in (full, fast):
            assert rotation_angle_deg(estimate.rotation, R) < 0.5
            kept = np.isin(np.arange(60, 120), estimate.model_inliers)
            assert kept.mean() > 0.9 and np.isin(np.arange(120, 600), estimate.model_inliers).mean() < 0.05

    def test_confident_search_leaves_a_mostly_confident_ranking_to_the_full_search(self, monkeypatch):
        import hdcore.pipelines.essential as pipeline

        scene = two_view_scene(seed=23, n=200, noise_px=0.3)
        probability = np.full(200, 0.3)
        probability[:150] = 0.9  # 75 % confident: above CONFIDENT_SEARCH_MAX_FRACTION
        searched = []
        search = pipeline.estimate_relative_pose
        monkeypatch.setattr(pipeline, "estimate_relative_pose",
                            lambda *a, **k: searched.append(k["searches"]) or search(*a, **k))
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac",
                                      confident_search=True)
        assert searched == [None] and rotation_angle_deg(estimate.rotation, scene.R) < 0.5

    def test_zero_probabilities_never_reach_the_eight_point_solver(self):
        # threshold 0 admits every match, but zero weights carry no constraint: a reason, not an exception.
        scene = two_view_scene(seed=12, n=30)
        probability = np.zeros(30)
        probability[:7] = 0.8
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator="weighted8pt", threshold=0.0)
        assert estimate.essential is None and "7 predicted inliers with a positive probability" in estimate.reason

    @pytest.mark.parametrize("arguments, field", [
        ({"probability": np.ones(9)}, "probability must have shape"),
        ({"probability": np.full(10, 1.5)}, "probability must lie in"),
        ({"estimator": "lmeds"}, "estimator must be one of"),
        ({"threshold": 1.2}, "threshold must be in"),
        ({"ransac_threshold": 0.0}, "ransac_threshold must be > 0"),
        ({"search_inliers": 4}, "search_inliers must be >= 5"),
        ({"refine_probability": 1.5}, "refine_probability must be in"),
        ({"refine_probability": -0.1}, "refine_probability must be in"),
        ({"min_confident": -1}, "min_confident must be an integer >= 0"),
        ({"min_confident": 2.0}, "min_confident must be an integer >= 0"),
        ({"min_confident": True}, "min_confident must be an integer >= 0"),
        ({"confident_search": 1}, "confident_search must be a bool"),
        ({"confident_search": "yes"}, "confident_search must be a bool"),
        ({"x2": np.zeros((10, 3))}, "x2 must have shape"),
    ])
    def test_bad_input_raises_naming_the_argument(self, arguments, field):
        scene = two_view_scene(seed=8, n=10)
        kwargs = {"x1": scene.x1, "x2": scene.x2, "probability": np.ones(10)}
        kwargs.update(arguments)
        x1, x2, probability = kwargs.pop("x1"), kwargs.pop("x2"), kwargs.pop("probability")
        with pytest.raises(ValueError, match=field):
            estimate_essential(x1, x2, probability, **kwargs)


class TestMatchImages:
    def test_returns_pixel_matches_of_a_warped_copy(self):
        image1, image2 = warped_pair(seed=9)
        points1, points2 = match_images(image1, image2, max_features=500)
        assert points1.shape == points2.shape and points1.shape[1] == 2 and len(points1) >= 50
        assert points1.dtype == np.float64

    def test_matchers_and_bad_arguments(self):
        image1, image2 = warped_pair(seed=10)
        ratio = match_images(image1, image2, max_features=400)
        nn = match_images(image1, image2, max_features=400, matcher="nn")
        top2 = match_images(image1, image2, max_features=400, matcher="top2")
        assert len(ratio[0]) < len(nn[0]) <= 400 and len(top2[0]) == 2 * len(nn[0])
        for kwargs, field in (({"max_features": 0}, "max_features"), ({"max_features": 20_001}, "max_features"),
                              ({"matcher": "x"}, "matcher"), ({"ratio": 1.5, "matcher": "ratio"}, "ratio"),
                              ({"contrast_threshold": -1.0}, "contrast_threshold")):
            with pytest.raises(ValueError, match=field):
                match_images(image1, image2, **{"max_features": 400, **kwargs})


def test_the_default_estimator_is_poselib_prosac_at_its_threshold():
    scene = two_view_scene(seed=21, n=200, outlier_ratio=0.3, noise_px=0.3)
    probability = np.random.default_rng(2).uniform(0.0, 1.0, 200)
    estimate = estimate_essential(scene.x1, scene.x2, probability)
    assert estimate.estimator == "poselib_prosac"
    np.testing.assert_array_equal(estimate.inliers, np.flatnonzero(probability >= 0.05))


def test_correspondence_input_takes_the_ratio_as_a_fifth_feature():
    x1, x2 = np.random.default_rng(3).normal(size=(2, 6, 2))
    ratios = np.linspace(0.1, 1.0, 6)
    item = correspondence_input(x1, x2, ratios)
    np.testing.assert_allclose(item.features, np.column_stack([x1, x2, ratios]).astype(np.float32))
    np.testing.assert_allclose(item.grid_points, np.column_stack([x1, x2]) / 0.01)
    assert correspondence_input(x1, x2).features.shape == (6, 4)
    assert [takes_ratios(type("P", (), {"in_channels": c})()) for c in (4, 5)] == [False, True]
    for bad in (np.ones(5), np.full(6, 1.5), np.full(6, np.nan)):
        with pytest.raises(ValueError, match="ratios"):
            correspondence_input(x1, x2, bad)


def test_correspondence_input_takes_the_keypoint_changes_after_the_ratio():
    rng = np.random.default_rng(4)
    x1, x2 = rng.normal(size=(2, 6, 2))
    ratios = np.linspace(0.1, 1.0, 6)
    changes = KeypointChanges(rng.uniform(-4.0, 4.0, 6), np.array([-5.0, -1.0, 0.0, 0.5, 2.0, 7.0]))
    item = correspondence_input(x1, x2, ratios, changes)
    expected = np.column_stack([x1, x2, ratios, np.cos(changes.rotations), np.sin(changes.rotations),
                                [-3.0, -1.0, 0.0, 0.5, 2.0, 3.0]])  # the log scale clipped at +-3
    np.testing.assert_allclose(item.features, expected.astype(np.float32), atol=1e-6)
    swapped = changes.swapped()
    np.testing.assert_array_equal(swapped.rotations, -changes.rotations)
    np.testing.assert_array_equal(swapped.log_scales, -changes.log_scales)
    assert [takes_keypoint_changes(type("P", (), {"in_channels": c})()) for c in (4, 5, 8)] == [False, False, True]
    assert takes_ratios(type("P", (), {"in_channels": 8})())
    with pytest.raises(ValueError, match="ratios"):
        correspondence_input(x1, x2, None, changes)
    for bad, field in ((KeypointChanges(np.ones(5), np.ones(6)), "rotations"),
                       (KeypointChanges(np.ones(6), np.full(6, np.nan)), "log_scales")):
        with pytest.raises(ValueError, match=field):
            correspondence_input(x1, x2, ratios, bad)


def test_keypoint_changes_in_normalized_units_undo_focal_lengths_and_downscaling():
    K1 = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    K2 = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    # A keypoint of 10 px in image 1 seen as 20 px by a camera of twice the focal length: the same size in
    # normalized units (the same depth). Image 2 shrunk by half for SIFT: it reports 10 px there.
    changes = KeypointChanges.from_pixels([0.3], [np.log(20.0 / 10.0)], K1, K2)
    np.testing.assert_allclose(changes.log_scales, [0.0], atol=1e-12)
    np.testing.assert_allclose(changes.rotations, [0.3])
    shrunk = KeypointChanges.from_pixels([0.3], [np.log(10.0 / 10.0)], K1, K2, scale2=0.5)
    np.testing.assert_allclose(shrunk.log_scales, [0.0], atol=1e-12)


def test_match_images_returns_the_matches_with_their_keypoint_changes():
    image1, image2 = warped_pair(seed=11)
    matches = match_images(image1, image2, max_features=400, return_matches=True)
    points1, points2 = match_images(image1, image2, max_features=400)
    np.testing.assert_array_equal(matches.points1, points1)
    np.testing.assert_array_equal(matches.points2, points2)
    assert matches.rotations.shape == matches.log_scales.shape == (len(points1),)


def _point_line_distances_squared(x1, x2, E):
    """Brute force, one match at a time: squared distance of each point to the other's epipolar line, summed."""
    out = []
    for a, b in zip(x1, x2, strict=True):
        u1, u2 = np.append(a, 1.0), np.append(b, 1.0)
        line2, line1 = E @ u1, E.T @ u2
        out.append((u2 @ line2) ** 2 / (line2[0] ** 2 + line2[1] ** 2) + (u1 @ line1) ** 2 / (line1[0] ** 2 + line1[1] ** 2))
    return np.array(out)


class TestVerifiedInliers:
    def test_are_the_predicted_inliers_within_the_label_distance_of_the_estimate(self):
        # 50 % outliers; the first 20 true matches get a probability under the threshold: they are left out
        # although they lie on their epipolar lines (only what the estimator saw is verified).
        scene = two_view_scene(seed=11, n=400, outlier_ratio=0.5, noise_px=0.3)
        probability = np.where(scene.inlier, 0.9, 0.4)
        hidden = np.flatnonzero(scene.inlier)[:20]
        probability[hidden] = 0.01
        estimate = estimate_essential(scene.x1, scene.x2, probability, estimator="poselib_prosac", threshold=0.05)
        distance = _point_line_distances_squared(scene.x1, scene.x2, estimate.essential)
        seen = probability >= 0.05
        np.testing.assert_array_equal(estimate.verified_inliers, np.flatnonzero(seen & (distance < 1e-4)))
        assert not np.isin(hidden, estimate.verified_inliers).any()
        # Against the truth: nearly every true match the estimator saw, few outliers (random points fall within
        # the ~7e-3 normalized band around an epipolar line ~1 % of the time).
        true_seen = np.flatnonzero(scene.inlier & seen)
        assert np.isin(true_seen, estimate.verified_inliers).mean() > 0.98
        assert np.mean(scene.inlier[estimate.verified_inliers]) > 0.95
        # The estimator's consensus set (Sampson distance < 2e-3) lies inside the looser verified set.
        assert np.isin(estimate.model_inliers, estimate.verified_inliers).all()

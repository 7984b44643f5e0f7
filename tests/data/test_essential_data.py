"""hdcore.data.essential (and image_pairs, essential_io): the seeded image-pair renderer, its matches and labels, files, and the real pairs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdcore.data.cameras import relative_pose
from hdcore.data.essential import (
    MIN_MATCHES,
    REAL_ROOT,
    EssentialPair,
    _pair_seed,
    generate_pairs,
    load_real_pairs,
    make_match_pair,
)
from hdcore.data.essential_io import load_pairs, save_pairs
from hdcore.data.image_pairs import MIN_COVISIBLE, WIDE_ORBIT_DEG, render_pair
from hdcore.data.scene_kinds import ORBIT_KINDS, SCENE_KINDS
from hdcore.geometry.epipolar import essential_from_pose, normalize_points, symmetric_epipolar_distance
from hdcore.geometry.errors import rotation_error_deg


@pytest.fixture(scope="module")
def rendered():
    return render_pair(3, kind="objects")


@pytest.fixture(scope="module")
def matched(rendered):
    return make_match_pair(rendered, max_features=1500)


def backproject(depth: np.ndarray, K: np.ndarray, step: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Pixels on a grid and their camera-frame points (finite depth only)."""
    rows, cols = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    z = depth[rows, cols].ravel()
    pixels = np.column_stack([cols.ravel(), rows.ravel()]).astype(float)
    keep = np.isfinite(z)
    rays = np.column_stack([pixels[keep], np.ones(keep.sum())]) @ np.linalg.inv(K).T
    return pixels[keep], rays * z[keep, None]


class TestRenderPair:
    def test_is_deterministic(self, rendered):
        again = render_pair(3, kind="objects")
        np.testing.assert_array_equal(again.image1, rendered.image1)
        np.testing.assert_array_equal(again.image2, rendered.image2)
        np.testing.assert_array_equal(again.R, rendered.R)
        np.testing.assert_array_equal(again.t, rendered.t)

    def test_pose_maps_camera_1_points_into_camera_2_and_satisfies_the_epipolar_constraint(self, rendered):
        camera1, camera2 = rendered.camera1, rendered.camera2
        _, X1 = backproject(rendered.depth1, camera1.K)
        world = (X1 - camera1.t_cw) @ camera1.R_cw  # x_world = R_cw^T (x_cam - t_cw)
        R, t = relative_pose(camera1, camera2)
        np.testing.assert_allclose(X1 @ R.T + t, world @ camera2.R_cw.T + camera2.t_cw, atol=1e-6)
        np.testing.assert_allclose(rendered.R, R, atol=1e-12)
        np.testing.assert_allclose(rendered.t, t / np.linalg.norm(t), atol=1e-12)
        X2 = X1 @ R.T + t
        in_front = X2[:, 2] > 0.1
        x1, x2 = X1[in_front, :2] / X1[in_front, 2:], X2[in_front, :2] / X2[in_front, 2:]
        distance = symmetric_epipolar_distance(x1, x2, essential_from_pose(rendered.R, rendered.t))
        assert np.max(distance) < 1e-12

    def test_depth_is_consistent_between_the_views(self, rendered):
        # A surface point seen by camera 1 lands, in camera 2, on a pixel whose depth is its depth (when visible).
        camera1, camera2 = rendered.camera1, rendered.camera2
        _, X1 = backproject(rendered.depth1, camera1.K, step=8)
        R, t = relative_pose(camera1, camera2)
        X2 = X1 @ R.T + t
        uv = X2 @ camera2.K.T
        uv = uv[:, :2] / uv[:, 2:]
        inside = (X2[:, 2] > 0.1) & np.all((uv >= 0) & (uv < [camera2.width - 1, camera2.height - 1]), axis=1)
        depth2 = rendered.depth2[np.round(uv[inside, 1]).astype(int), np.round(uv[inside, 0]).astype(int)]
        agrees = np.abs(depth2 - X2[inside, 2]) < 0.03 * X2[inside, 2]
        assert inside.sum() > 100 and agrees.mean() > 0.5  # the rest is occluded, or at depth edges

    def test_images_and_cameras_are_in_the_documented_ranges(self, rendered):
        for image, camera in ((rendered.image1, rendered.camera1), (rendered.image2, rendered.camera2)):
            assert image.dtype == np.uint8 and image.shape == (camera.height, camera.width, 3)
            assert 480 <= camera.width <= 800 and image.std() > 10
            assert abs(camera.K[0, 2] - (camera.width - 1) / 2) <= 0.02 * camera.width
            np.testing.assert_allclose(camera.R_cw @ camera.R_cw.T, np.eye(3), atol=1e-9)
        assert rendered.kind == "objects" and rendered.covisible >= 0.3

    def test_rejects_an_unknown_kind(self):
        with pytest.raises(ValueError, match="kind must be one of"):
            render_pair(0, kind="underwater")
        assert set(SCENE_KINDS) == {"landmark", "street", "indoor", "objects"}


class TestMakeMatchPair:
    def test_labels_are_the_symmetric_epipolar_ground_truth(self, matched, rendered):
        np.testing.assert_allclose(matched.x1, normalize_points(matched.points1, rendered.camera1.K), atol=1e-12)
        np.testing.assert_allclose(matched.x2, normalize_points(matched.points2, rendered.camera2.K), atol=1e-12)
        distance = symmetric_epipolar_distance(matched.x1, matched.x2, essential_from_pose(rendered.R, rendered.t))
        np.testing.assert_array_equal(matched.labels, distance < 1e-4)
        assert matched.labels.sum() >= 15

    def test_ground_truth_inliers_are_correct_by_the_rendered_depth(self, matched):
        # An independent check: the true image of points1 (depth + pose) lies within 4 px of points2.
        correct = matched.reprojection_error < 4.0
        assert np.mean(correct[matched.labels]) > 0.9
        assert np.mean(matched.labels[matched.reprojection_error < 1.0]) > 0.98


class TestGeneratePairs:
    def test_train_and_test_draw_disjoint_seed_streams(self):
        train = {_pair_seed("train", i, a, 1) for i in range(300) for a in range(3)}
        test = {_pair_seed("test", i, a, 1) for i in range(300) for a in range(3)}
        assert len(train) == 900 and len(test) == 900 and not train & test

    def test_a_generated_pair_meets_the_minimum_counts(self):
        (pair,) = generate_pairs("test", 1, start=7)
        assert pair.name == "test_00007" and len(pair) >= MIN_MATCHES and pair.labels.sum() >= 15

    def test_rootsift_matches_the_same_scene_with_unit_norm_descriptors(self):
        (sift,) = generate_pairs("test", 1, start=7, matcher="nn")
        (root,) = generate_pairs("test", 1, start=7, matcher="nn", rootsift=True)
        # Same draw (scene and pose); RootSIFT descriptors have unit L2 norm, so their distances are at most sqrt(2),
        # where SIFT's (norm ~512) are in the hundreds.
        np.testing.assert_array_equal(root.R, sift.R)
        assert root.distances.max() <= np.sqrt(2) + 1e-5 and np.median(sift.distances) > 10

    def test_rejects_an_unknown_split(self):
        with pytest.raises(ValueError, match="split must be one of"):
            generate_pairs("validation", 1)


def hand_made_pair(name: str, n: int, seed: int) -> EssentialPair:
    rng = np.random.default_rng(seed)
    return EssentialPair(
        name=name, kind="indoor", points1=rng.uniform(0, 600, (n, 2)), points2=rng.uniform(0, 600, (n, 2)),
        x1=rng.normal(size=(n, 2)), x2=rng.normal(size=(n, 2)), labels=rng.random(n) < 0.4,
        epipolar_distance=rng.random(n), K1=np.diag([500.0, 500.0, 1.0]), K2=np.diag([600.0, 600.0, 1.0]),
        R=np.eye(3), t=np.array([1.0, 0.0, 0.0]), image_size1=(640, 480), image_size2=(800, 600),
        ratios=rng.random(n).astype(np.float32), reprojection_error=rng.random(n).astype(np.float32), seed=seed)


class TestSaveLoadPairs:
    def test_round_trip_keeps_every_field(self, tmp_path):
        pairs = [hand_made_pair("a", 5, 1), hand_made_pair("b", 0, 2), hand_made_pair("c", 9, 3)]
        loaded = load_pairs(save_pairs(pairs, tmp_path / "x.npz"))
        assert [p.name for p in loaded] == ["a", "b", "c"]
        for original, copy in zip(pairs, loaded, strict=False):
            for key in ("points1", "points2", "x1", "x2", "labels", "epipolar_distance", "K1", "K2", "R", "t",
                        "ratios", "reprojection_error"):
                np.testing.assert_array_equal(getattr(copy, key), getattr(original, key))
            assert (copy.image_size1, copy.image_size2, copy.seed, copy.kind) == (
                original.image_size1, original.image_size2, original.seed, original.kind)


    def test_distances_and_mutual_flags_round_trip_and_are_optional(self, tmp_path):
        import dataclasses

        pairs = [dataclasses.replace(hand_made_pair(n, 4 + i, i), distances=np.arange(4 + i, dtype=np.float32),
                                     mutual=np.arange(4 + i) % 2 == 0,
                                     rotations=np.linspace(-3, 3, 4 + i).astype(np.float32),
                                     log_scales=np.linspace(-1, 1, 4 + i).astype(np.float32))
                 for i, n in enumerate("ab")]
        loaded = load_pairs(save_pairs(pairs, tmp_path / "nn.npz"))
        for original, copy in zip(pairs, loaded, strict=True):
            for key in ("distances", "mutual", "rotations", "log_scales"):
                np.testing.assert_array_equal(getattr(copy, key), getattr(original, key))
            assert copy.mutual.dtype == bool
        legacy = load_pairs(save_pairs([hand_made_pair("c", 3, 5)], tmp_path / "ratio.npz"))
        assert legacy[0].distances is None and legacy[0].mutual is None and legacy[0].rotations is None


class TestNearestNeighbourPairs:
    def test_nn_matches_contain_the_ratio_test_matches_with_their_labels(self, rendered, matched):
        nn = make_match_pair(rendered, max_features=1500, matcher="nn")
        assert len(nn) > len(matched) and nn.mutual is not None and nn.distances is not None
        ratio = nn.ratios < 0.8
        np.testing.assert_array_equal(nn.points1[ratio], matched.points1)
        np.testing.assert_array_equal(nn.labels[ratio], matched.labels)
        assert nn.inlier_ratio < matched.inlier_ratio  # the ratio test filters: fewer outliers survive it

    def test_hard_pairs_leave_the_default_pairs_unchanged(self, rendered):
        again = render_pair(3, kind="objects", hard=False)
        np.testing.assert_array_equal(again.image1, rendered.image1)
        hard = render_pair(3, kind="objects", hard=True)
        assert not np.array_equal(hard.R, rendered.R)  # camera 2 rolled / turned
        width, height = hard.camera1.width, hard.camera1.height
        fov = np.degrees(2 * np.arctan(width / 2 / hard.camera1.K[0, 0]))
        assert 30.0 <= fov <= 95.0 and hard.image1.shape == (height, width, 3)
        # still the pose convention: camera-1 points map into camera 2 by R, t (up to the scale of t)
        R, t = relative_pose(hard.camera1, hard.camera2)
        np.testing.assert_allclose(R, hard.R, atol=1e-12)
        np.testing.assert_allclose(t / np.linalg.norm(t), hard.t, atol=1e-12)

    def test_wide_pairs_orbit_far_and_leave_the_default_pairs_unchanged(self, rendered):
        again = render_pair(3, kind="objects", wide=False)
        np.testing.assert_array_equal(again.image1, rendered.image1)
        default_angle = rotation_error_deg(rendered.R, np.eye(3))
        wide = render_pair(3, kind="objects", wide=True)
        assert wide.kind == "objects" and wide.covisible >= MIN_COVISIBLE
        # The orbit step is at least 35 degrees; the default sampler stops at 40, this pair drew far more.
        centers = [wide.camera1.center[:2], wide.camera2.center[:2]]
        azimuths = [np.degrees(np.arctan2(c[1], c[0])) for c in centers]
        step = abs((azimuths[1] - azimuths[0] + 180) % 360 - 180)
        assert WIDE_ORBIT_DEG[0] - 1e-9 <= step <= WIDE_ORBIT_DEG[1]
        angle = rotation_error_deg(wide.R, np.eye(3))
        assert angle > 30.0 and angle != pytest.approx(default_angle)
        R, t = relative_pose(wide.camera1, wide.camera2)
        np.testing.assert_allclose(R, wide.R, atol=1e-12)
        np.testing.assert_allclose(t / np.linalg.norm(t), wide.t, atol=1e-12)

    def test_wide_pairs_draw_an_orbiting_kind_and_refuse_the_others(self):
        assert render_pair(5, wide=True).kind in ORBIT_KINDS
        with pytest.raises(ValueError, match="orbiting scene kind"):
            render_pair(5, kind="street", wide=True)

    def test_wide_fraction_renders_wide_pairs_and_is_validated(self):
        with pytest.raises(ValueError, match="wide_fraction"):
            generate_pairs("train", 1, wide_fraction=1.5)
        (pair,) = generate_pairs("train", 1, wide_fraction=1.0)  # pair 0: about 3 s
        angle = rotation_error_deg(pair.R, np.eye(3))
        assert pair.kind in ORBIT_KINDS and angle > 40.0  # (it draws 128 degrees; default pairs stay under 60)
        assert len(pair) >= MIN_MATCHES and pair.labels.sum() >= 15


class TestLoadRealPairs:
    @pytest.mark.skipif(not (REAL_ROOT / "pairs2d").is_dir(), reason="the developer real data is not on this machine")
    def test_undistorted_matches_agree_with_the_recorded_ground_truth(self, tmp_path):
        # Two pairs: one rectified (no distortion), one raw TUM pair with strong radial distortion.
        (tmp_path / "pairs2d").mkdir()
        for name in ("middlebury2014_motorcycle", "tum_fr1_360_1_2"):
            (tmp_path / "pairs2d" / name).symlink_to(REAL_ROOT / "pairs2d" / name)
        pairs = load_real_pairs(tmp_path)
        assert [p.name for p in pairs] == ["middlebury2014_motorcycle", "tum_fr1_360_1_2"]
        for pair in pairs:
            # The data's own check (meta.json gt_check, SIFT + ratio test 0.8 on undistorted points) reports the
            # fraction of matches with squared symmetric epipolar distance < 1e-4 under E_gt: 0.946 and 0.971.
            meta = json.loads((REAL_ROOT / "pairs2d" / pair.name / "meta.json").read_text())
            assert pair.inlier_ratio == pytest.approx(meta["gt_check"]["frac_sym_epi_sq_lt_1e-4_gt"], abs=0.02)
            assert len(pair) > 100
            np.testing.assert_allclose(np.linalg.norm(pair.t), 1.0)
        assert pairs[1].dist1 is not None and pairs[0].dist1 is None
        assert pairs[0].image1 is not None

    def test_rejects_a_root_without_pairs(self, tmp_path):
        with pytest.raises(ValueError, match="root"):
            load_real_pairs(tmp_path)

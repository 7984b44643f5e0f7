"""hdcore.data.registration (and scan_pairs, registration_io): seeded scan pairs with valid ground truth, labelled FPFH correspondences, npz I/O."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hdcore.data.registration import SPLIT_SEED_BASE, generate_split, make_correspondence_pair
from hdcore.data.registration_io import load_pairs, save_pairs
from hdcore.data.scan_pairs import generate_scan_pair
from hdcore.data.scans import ScanConfig

ROOM_SEED, OBJECT_SEED = 2, 2  # fast seeds (a room and a table-top), fixed so the tests are deterministic


def _voxel_means(points: np.ndarray, voxel: float) -> np.ndarray:
    """Independent voxel-grid downsampling: the mean of the points of every occupied cell."""
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    sums = np.zeros((inverse.max() + 1, 3))
    np.add.at(sums, inverse, points)
    return sums / np.bincount(inverse)[:, None]


def _fraction_within(source: np.ndarray, target: np.ndarray, T: np.ndarray, radius: float) -> float:
    moved = source @ T[:3, :3].T + T[:3, 3]
    distance, _ = cKDTree(target).query(moved, k=1)
    return float(np.mean(distance < radius))


@pytest.fixture(scope="module")
def room():
    return generate_scan_pair(ROOM_SEED, kind="room")


@pytest.fixture(scope="module")
def tabletop():
    return generate_scan_pair(OBJECT_SEED, kind="object")


class TestGenerateScanPair:
    def test_same_seed_gives_identical_pair(self, tabletop):
        again = generate_scan_pair(OBJECT_SEED, kind="object")
        np.testing.assert_array_equal(again.source, tabletop.source)
        np.testing.assert_array_equal(again.target, tabletop.target)
        np.testing.assert_array_equal(again.T_target_source, tabletop.T_target_source)
        assert again.voxel_size == tabletop.voxel_size

    def test_different_seeds_give_different_scenes(self, tabletop):
        other = generate_scan_pair(OBJECT_SEED + 1, kind="object")
        assert other.source.shape != tabletop.source.shape or not np.allclose(other.source, tabletop.source)

    @pytest.mark.parametrize("name", ["room", "tabletop"])
    def test_overlap_lies_in_range_by_an_independent_computation(self, name, request):
        pair = request.getfixturevalue(name)
        v = pair.voxel_size
        overlap = _fraction_within(
            _voxel_means(pair.source, v), _voxel_means(pair.target, v), pair.T_target_source, 2 * v
        )
        low, high = ScanConfig().overlap
        assert low - 0.05 <= overlap <= high + 0.05
        assert overlap == pytest.approx(pair.overlap, abs=0.05)

    @pytest.mark.parametrize("name", ["room", "tabletop"])
    def test_ground_truth_aligns_the_shared_surfaces(self, name, request):
        pair = request.getfixturevalue(name)
        v = pair.voxel_size
        source, target = _voxel_means(pair.source, v), _voxel_means(pair.target, v)
        moved = source @ pair.T_target_source[:3, :3].T + pair.T_target_source[:3, 3]
        distance, _ = cKDTree(target).query(moved, k=1)
        shared = distance < 2 * v
        # Under the GT the overlapping surfaces coincide up to sensor noise and voxel averaging.
        assert np.median(distance[shared]) < 0.5 * v
        # The GT is a fixed point of ICP: point-to-point ICP started at it barely moves it.
        registration = o3d.pipelines.registration
        refined = registration.registration_icp(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source)),
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target)),
            v,
            pair.T_target_source,
            registration.TransformationEstimationPointToPoint(),
        ).transformation
        delta = refined @ np.linalg.inv(pair.T_target_source)
        assert np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude()) < 1.0
        assert (
            np.linalg.norm(delta[:3, :3] @ moved.mean(axis=0) + delta[:3, 3] - moved.mean(axis=0)) < 0.25 * v
        )

    @pytest.mark.parametrize("name", ["room", "tabletop"])
    def test_ground_truth_is_a_rigid_motion_far_from_identity(self, name, request):
        T = request.getfixturevalue(name).T_target_source
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
        angle = np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude())
        assert angle > 15.0  # the source carries a uniformly random rotation

    def test_room_uses_the_3dmatch_voxel_and_threshold(self, room):
        assert room.kind == "room"
        assert room.voxel_size == 0.05
        assert room.rte_max == 0.30
        low, high = ScanConfig().room_points
        assert (
            low <= len(_voxel_means(room.target, 0.05)) <= high + 200
        )  # Open3D's grid origin differs slightly

    def test_object_voxel_is_a_fortieth_of_the_target_diagonal(self, tabletop):
        diagonal = np.linalg.norm(tabletop.target.max(axis=0) - tabletop.target.min(axis=0))
        assert tabletop.kind in ("object", "tabletop")
        assert tabletop.voxel_size == pytest.approx(diagonal / 40, rel=1e-5)
        assert tabletop.rte_max == pytest.approx(0.1 * diagonal, rel=1e-5)
        assert 0.1 < diagonal < 0.7  # object scale

    @pytest.mark.parametrize(
        ("kwargs", "name"), [({"seed": -1}, "seed"), ({"seed": 0, "kind": "car"}, "kind")]
    )
    def test_bad_arguments_raise_naming_them(self, kwargs, name):
        with pytest.raises(ValueError, match=name):
            generate_scan_pair(**kwargs)


@pytest.fixture(scope="module")
def pair(tabletop):
    """The table-top's FPFH correspondences."""
    return make_correspondence_pair(
        tabletop.source, tabletop.target, tabletop.T_target_source, tabletop.voxel_size
    )


class TestMakeCorrespondencePair:
    def test_labels_are_the_ground_truth_residual_below_two_voxels(self, pair, tabletop):
        T = tabletop.T_target_source
        residual = np.linalg.norm(
            pair.source.astype(np.float64) @ T[:3, :3].T + T[:3, 3] - pair.target, axis=1
        )
        np.testing.assert_array_equal(pair.labels, residual < 2 * tabletop.voxel_size)

    def test_one_correspondence_per_downsampled_source_point(self, pair, tabletop):
        assert len(pair.labels) == pytest.approx(
            len(_voxel_means(tabletop.source, tabletop.voxel_size)), rel=0.1
        )
        assert pair.source.dtype == np.float32 and pair.target.dtype == np.float32
        assert len(np.unique(pair.source, axis=0)) == len(pair.source)

    def test_fpfh_inlier_ratio_is_realistic_yet_nonzero(self, pair):
        assert 0.005 < pair.inlier_ratio < 0.5

    def test_bad_transform_raises_naming_it(self, tabletop):
        with pytest.raises(ValueError, match="T_target_source"):
            make_correspondence_pair(tabletop.source, tabletop.target, np.eye(3), tabletop.voxel_size)


class TestSaveLoadPairs:
    def test_round_trip_preserves_every_field(self, tmp_path, tabletop):
        pairs = [
            make_correspondence_pair(
                tabletop.source,
                tabletop.target,
                tabletop.T_target_source,
                tabletop.voxel_size,
                name=name,
                kind="tabletop",
                rte_max=0.02,
                overlap=0.5,
            )
            for name in ("a", "b")
        ]
        path = save_pairs(pairs, tmp_path / "x.npz", metadata={"note": "test"})
        loaded = load_pairs(path)
        assert [p.name for p in loaded] == ["a", "b"]
        for before, after in zip(pairs, loaded, strict=False):
            np.testing.assert_array_equal(after.source, before.source)
            np.testing.assert_array_equal(after.target, before.target)
            np.testing.assert_array_equal(after.labels, before.labels)
            np.testing.assert_array_equal(after.T_target_source, before.T_target_source)
            assert (after.voxel_size, after.rte_max, after.kind, after.overlap) == (
                before.voxel_size,
                before.rte_max,
                before.kind,
                before.overlap,
            )
        with np.load(path) as data:
            assert json.loads(str(data["metadata"]))["note"] == "test"


class TestGenerateSplit:
    def test_train_and_test_seed_ranges_are_disjoint(self):
        assert SPLIT_SEED_BASE["test"] - SPLIT_SEED_BASE["train"] >= 1_000_000

    def test_pairs_are_named_by_split_and_index(self):
        pairs = generate_split("test", 1, start=3, config=ScanConfig(object_fraction=1.0))
        assert [p.name for p in pairs] == ["test-00003"]

    def test_unknown_split_raises_naming_it(self):
        with pytest.raises(ValueError, match="split"):
            generate_split("val", 1)


"""``hdconv-client colmap verify`` on a tiny rendered sequence against the real service (no mocks).

The database is built by COLMAP itself (pycolmap SIFT extraction and exhaustive matching without geometric
verification) from frames rendered with known poses by ``hdcore.data.sequence``; the written geometries are
checked against those poses and fed to COLMAP's incremental mapper. "Unchanged" compares the database's
content (an SQL dump): opening a database with pycolmap rewrites its file header even when nothing is written.
Python's sqlite3 connections are closed before pycolmap opens the file: two SQLite libraries in one process do
not see each other's locks, and a connection left open corrupts a WAL database that pycolmap then writes.
"""

from __future__ import annotations

import hashlib
import itertools
import shutil
import sqlite3
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")
cv2 = pytest.importorskip("cv2")

from client_server import free_port

from hdconv_client import colmap
from hdconv_client.cli import EXIT_CONNECTION, EXIT_USAGE, build_parser, main

FRAMES = 5
WIDTH, HEIGHT = 320, 240
# The test server's networks are untrained: threshold 0 keeps every match and min_confident 0 estimates every pair,
# so that the estimator's RANSAC alone decides the geometry (what these tests check is the COLMAP side, not the
# network).
THRESHOLD = 0.0
OPTIONS = {"threshold": THRESHOLD, "min_confident": 0}


def _content_hash(path: Path) -> str:
    with closing(sqlite3.connect(path)) as connection:
        return hashlib.sha256("\n".join(connection.iterdump()).encode()).hexdigest()


def _rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_a.T @ R_b) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """Five 320x240 frames 6 degrees apart on an orbit, their COLMAP database (raw matches only) and poses."""
    from hdcore.data.sequence import load_sequence, render_sequence, write_sequence

    folder = tmp_path_factory.mktemp("colmap-sequence")
    rendered = render_sequence(3, FRAMES, width=WIDTH, height=HEIGHT, step_deg=6.0, wide_every=0)
    images = write_sequence(rendered, folder)
    meta = load_sequence(folder)
    database = folder / "raw.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = meta["colmap_pinhole"]
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    extraction.sift.max_num_features = 2000
    pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.skip_geometric_verification = True
    matching.num_threads = 1
    pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    return {"folder": folder, "images": images, "database": database, "meta": meta}


@pytest.fixture
def database(sequence, tmp_path) -> Path:
    """A fresh copy of the raw-matches database."""
    return Path(shutil.copy(sequence["database"], tmp_path / "database.db"))


@pytest.fixture(scope="module")
def verified(sequence, server, tmp_path_factory) -> Path:
    """The database after one `colmap verify` run (the CLI, as a user runs it)."""
    path = Path(shutil.copy(sequence["database"], tmp_path_factory.mktemp("verified") / "verified.db"))
    code = main(["--url", server.base_url, "--api-key", server.api_key, "colmap", "verify", str(path),
                 "--threshold", "0", "--min-confident", "0", "--no-progress"])
    assert code == 0
    return path


def _cli(server, *args: str, capsys) -> tuple[int, str]:
    code = main(["--url", server.base_url, "--api-key", server.api_key, "colmap", "verify", *args, "--no-progress"])
    return code, capsys.readouterr().err


def _geometries(path: Path) -> dict[tuple[int, int], object]:
    """Every row of two_view_geometries (pycolmap's read_two_view_geometries leaves out "no geometry" rows)."""
    with closing(sqlite3.connect(path)) as connection:
        pair_ids = [row[0] for row in connection.execute("SELECT pair_id FROM two_view_geometries")]
    with pycolmap.Database.open(path) as db:
        return {pycolmap.pair_id_to_image_pair(pair_id): db.read_two_view_geometry(
            *pycolmap.pair_id_to_image_pair(pair_id)) for pair_id in pair_ids}


def _matched_pairs(path: Path) -> int:
    with pycolmap.Database.open(path) as db:
        return len(db.read_all_matches()[0])


def _gt_rotation(meta: dict, name1: str, name2: str) -> np.ndarray:
    frames = {frame["name"]: frame for frame in meta["frames"]}
    return frames[name2]["R_cw"] @ frames[name1]["R_cw"].T  # x_cam2 = R x_cam1 + t


class TestCameraModels:
    """K and OpenCV coefficients of each COLMAP model project like COLMAP does (cv2.projectPoints reference)."""

    @pytest.mark.parametrize(
        ("model", "params"),
        [
            ("SIMPLE_PINHOLE", [300.0, 160.5, 120.5]),
            ("PINHOLE", [300.0, 310.0, 160.5, 120.5]),
            ("SIMPLE_RADIAL", [300.0, 160.5, 120.5, -0.08]),
            ("RADIAL", [300.0, 160.5, 120.5, -0.08, 0.02]),
            ("OPENCV", [300.0, 310.0, 160.5, 120.5, -0.08, 0.02, 0.001, -0.002]),
            ("FULL_OPENCV", [300.0, 310.0, 160.5, 120.5, -0.08, 0.02, 0.001, -0.002, 0.01, 0.005, -0.003, 0.002]),
        ],
    )
    def test_projection_matches_colmap(self, model, params):
        camera = pycolmap.Camera(model=model, width=320, height=240, params=params)
        K, dist = colmap.camera_intrinsics(model, camera.params)
        rays = np.random.default_rng(0).uniform([-0.4, -0.3, 1.0], [0.4, 0.3, 1.0], (50, 3))
        expected = camera.img_from_cam(rays)
        projected, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K,
                                         np.zeros(4) if dist is None else dist)
        np.testing.assert_allclose(projected.reshape(-1, 2), expected, atol=1e-6)

    def test_other_models_refused_by_name(self):
        with pytest.raises(colmap.ColmapError, match="OPENCV_FISHEYE is not supported"):
            colmap.camera_intrinsics("OPENCV_FISHEYE", [300, 300, 160, 120, 0, 0, 0, 0])

    def test_fundamental_from_essential_on_pixels(self):
        rng = np.random.default_rng(1)
        K1 = np.array([[300.0, 0, 160], [0, 310, 120], [0, 0, 1]])
        K2 = np.array([[280.0, 0, 150], [0, 280, 125], [0, 0, 1]])
        R = cv2.Rodrigues(np.array([0.05, -0.2, 0.03]))[0]
        t = np.array([0.8, 0.1, 0.2])
        E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
        X = rng.uniform([-1, -1, 4], [1, 1, 6], (20, 3))
        p1 = X @ K1.T
        p2 = (X @ R.T + t) @ K2.T
        F = colmap.fundamental_from_essential(E, K1, K2)
        residual = np.einsum("ni,ij,nj->n", p2 / p2[:, 2:], F, p1 / p1[:, 2:])
        np.testing.assert_allclose(residual, 0.0, atol=1e-9)


class TestVerify:
    def test_writes_geometries_the_mapper_accepts(self, verified, sequence, tmp_path):
        geometries = _geometries(verified)
        with pycolmap.Database.open(verified) as db:
            names = {image.image_id: image.name for image in db.read_all_images()}
            image_ids = {image.image_id: image.camera_id for image in db.read_all_images()}
            cameras = {camera.camera_id: camera.calibration_matrix() for camera in db.read_all_cameras()}
            pair_ids, raw = db.read_all_matches()
        assert len(geometries) == len(pair_ids) >= FRAMES * (FRAMES - 1) // 2 - 2  # pairs with raw matches
        calibrated, accurate = 0, 0
        for pair_id, matches in zip(pair_ids, raw):
            pair = pycolmap.pair_id_to_image_pair(pair_id)
            geometry = geometries[pair]
            inliers = {tuple(row) for row in np.asarray(geometry.inlier_matches).tolist()}
            assert inliers <= {tuple(row) for row in np.asarray(matches).tolist()}  # a subset of the raw matches
            if geometry.config != pycolmap.TwoViewGeometryConfiguration.CALIBRATED:
                assert not inliers
                continue
            calibrated += 1
            assert len(inliers) >= colmap.DEFAULT_MIN_INLIERS
            F = geometry.F / np.linalg.norm(geometry.F)
            expected = colmap.fundamental_from_essential(geometry.E, *(cameras[image_ids[i]] for i in pair))
            np.testing.assert_allclose(np.abs(np.sum(F * expected)), 1.0, atol=1e-9)  # same F up to sign
            R = geometry.cam2_from_cam1.rotation.matrix()
            accurate += _rotation_error_deg(R, _gt_rotation(sequence["meta"], names[pair[0]], names[pair[1]])) < 3.0
        # The untrained test network orders PROSAC's samples at random, which can lock a pair with a few dozen
        # matches onto a wrong model; most pairs must still match the ground truth.
        assert calibrated >= FRAMES - 1
        assert accurate >= FRAMES - 1

        options = pycolmap.IncrementalPipelineOptions()
        options.min_model_size = 3
        options.num_threads = 1
        options.ba_refine_focal_length = False
        options.ba_refine_extra_params = False
        # A tiny model: few matches per pair, 6 degree steps (COLMAP's defaults are sized for photo collections).
        options.mapper.init_min_tri_angle = 4.0
        options.mapper.init_min_num_inliers = 30
        options.mapper.abs_pose_min_num_inliers = 15
        reconstructions = pycolmap.incremental_mapping(verified, sequence["images"], tmp_path, options=options)
        assert reconstructions, "the mapper made no model from the written geometries"
        best = max(reconstructions.values(), key=lambda r: r.num_reg_images())
        assert best.num_reg_images() == FRAMES
        images = [image for image in best.images.values() if image.has_pose]
        for a, b in itertools.pairwise(images):
            R = b.cam_from_world().rotation.matrix() @ a.cam_from_world().rotation.matrix().T
            assert _rotation_error_deg(R, _gt_rotation(sequence["meta"], a.name, b.name)) < 3.0

    def test_resume_skips_done_pairs(self, verified, server, client, tmp_path):
        path = Path(shutil.copy(verified, tmp_path / "partial.db"))
        undone = sorted(_geometries(path))[:2]
        with pycolmap.Database.open(path) as db:
            for pair in undone:
                db.delete_two_view_geometry(*pair)
        with closing(sqlite3.connect(path)) as connection:
            kept_before = connection.execute("SELECT pair_id, data, E FROM two_view_geometries ORDER BY pair_id").fetchall()
        report = colmap.verify(path, client, **OPTIONS, progress=False)
        total = _matched_pairs(path)
        assert (report.matched_pairs, report.skipped, report.verified) == (total, total - 2, 2)
        assert set(_geometries(path)) == set(_geometries(verified))
        with closing(sqlite3.connect(path)) as connection:
            kept_after = connection.execute("SELECT pair_id, data, E FROM two_view_geometries ORDER BY pair_id").fetchall()
        done = {pycolmap.image_pair_to_pair_id(*pair) for pair in undone}
        assert [row for row in kept_after if row[0] not in done] == kept_before  # done pairs untouched
        again = colmap.verify(path, client, **OPTIONS, progress=False)
        assert (again.skipped, again.verified) == (total, 0)
        forced = colmap.verify(path, client, **OPTIONS, progress=False, overwrite=True)
        assert (forced.skipped, forced.verified) == (0, total)

    def test_min_confident_writes_no_geometry_where_the_network_is_confident_about_fewer(self, verified, database,
                                                                                           client):
        # What verify sends for each pair (pixel centres, the service's K), and how many of those matches the
        # untrained network puts at p >= 0.5.
        confident = {}
        with pycolmap.Database.open(database) as db:
            K = {camera.camera_id: colmap._service_intrinsics(camera.calibration_matrix())
                 for camera in db.read_all_cameras()}
            cameras = {image.image_id: image.camera_id for image in db.read_all_images()}
            for pair_id, matches in zip(*db.read_all_matches()):
                id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
                matches = np.asarray(matches).reshape(-1, 2)
                p1 = np.asarray(db.read_keypoints(id1))[matches[:, 0], :2] - 0.5
                p2 = np.asarray(db.read_keypoints(id2))[matches[:, 1], :2] - 0.5
                result = client.essential_correspondences(p1, p2, K1=K[cameras[id1]], K2=K[cameras[id2]],
                                                          threshold=THRESHOLD)
                confident[id1, id2] = int(np.count_nonzero(result.inlier_probability >= 0.5))
        usual = _geometries(verified)  # min_confident 0
        assert any(g.config == pycolmap.TwoViewGeometryConfiguration.CALIBRATED for g in usual.values())
        # Above every pair's count nothing is estimated; at the smallest count every pair is, as without a bound.
        for bound in (max(confident.values()) + 1, min(confident.values())):
            report = colmap.verify(database, client, threshold=THRESHOLD, min_confident=bound, progress=False,
                                   overwrite=True)
            assert report.verified == report.sent == len(confident)
            if bound > max(confident.values()):
                assert report.estimated == report.with_geometry == 0
            assert f"{report.estimated} of {report.sent} sent estimated" in colmap.describe(report)
            written = _geometries(database)
            for pair, count in confident.items():
                if count < bound:
                    assert written[pair].config != pycolmap.TwoViewGeometryConfiguration.CALIBRATED
                    assert len(written[pair].inlier_matches) == 0
                else:  # the same estimate as without the bound (PoseLib's seed is fixed)
                    assert written[pair].config == usual[pair].config
                    np.testing.assert_array_equal(written[pair].inlier_matches, usual[pair].inlier_matches)

    def test_missing_database(self, server, tmp_path, capsys):
        missing = tmp_path / "missing.db"
        code, err = _cli(server, str(missing), capsys=capsys)
        assert code == EXIT_USAGE
        assert "does not exist" in err and str(missing) in err
        assert not missing.exists()  # not created as an empty database

    def test_unknown_camera_model(self, database, server, capsys):
        with pycolmap.Database.open(database) as db:
            camera = db.read_all_cameras()[0]
            fisheye = pycolmap.Camera(model="OPENCV_FISHEYE", width=camera.width, height=camera.height,
                                      params=[*camera.params, 0.0, 0.0, 0.0, 0.0], camera_id=camera.camera_id)
            db.update_camera(fisheye)
        before = _content_hash(database)
        code, err = _cli(server, str(database), capsys=capsys)
        assert code == EXIT_USAGE
        assert "OPENCV_FISHEYE is not supported" in err
        assert _content_hash(database) == before

    def test_unreachable_service(self, database, capsys):
        before = _content_hash(database)
        url = f"http://127.0.0.1:{free_port()}"
        code = main(["--url", url, "--timeout", "5", "colmap", "verify", str(database), "--no-progress"])
        err = capsys.readouterr().err
        assert code == EXIT_CONNECTION
        assert url in err
        assert _content_hash(database) == before


def test_the_command_line_defaults_are_the_library_defaults():
    args = build_parser().parse_args(["colmap", "verify", "database.db"])
    assert args.max_error == colmap.DEFAULT_MAX_ERROR == 8.0
    assert (args.min_inliers, args.max_pairs_in_flight, args.batch_size) == (
        colmap.DEFAULT_MIN_INLIERS, colmap.DEFAULT_MAX_PAIRS_IN_FLIGHT, colmap.DEFAULT_BATCH_SIZE) == (15, 24, 8)
    assert args.min_confident == colmap.DEFAULT_MIN_CONFIDENT == 8
    assert args.confident_search is colmap.DEFAULT_CONFIDENT_SEARCH is True
    off = build_parser().parse_args(["colmap", "verify", "database.db", "--no-confident-search"])
    assert off.confident_search is False


@pytest.mark.parametrize("value", [1, "yes"])
def test_verify_refuses_a_confident_search_that_is_not_a_bool(tmp_path, value):
    with pytest.raises(ValueError, match="confident_search must be a bool"):
        colmap.verify(tmp_path / "database.db", None, confident_search=value)  # before the database or service

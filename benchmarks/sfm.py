"""COLMAP's geometric verification against ``hdconv-client colmap verify``, each followed by the same mapper.

On the same COLMAP database (pycolmap SIFT, exhaustive matching without verification), two copies are verified,
one by ``pycolmap.geometric_verification`` (COLMAP's RANSAC, its defaults plus ``compute_relative_pose``) and
one by :func:`hdconv_client.colmap.verify` through a running service, and each is reconstructed by
``pycolmap.incremental_mapping`` with the same options. Data:

- ``synthetic``: a sequence rendered by :mod:`hdcore.data.sequence` (known poses; default 24 frames on an
  orbit, 5 degree steps with a 25 degree step every 6th frame: the wide-baseline frames);
- ``dev``: the five TUM fr1/360 frames of ``../shared/data/real/pairs2d`` (motion-capture poses, relative to
  frame 0; FULL_OPENCV camera with the TUM calibration);
- ``throughput``: the synthetic database with every pair's matches resampled to exactly ``--throughput-matches``
  (default 2,000; the raw matches, then random keypoint pairings as outliers), verified by both; most of the
  sequence's pairs do not overlap, so most of these are random pairings (a worst case for RANSAC).
  ``--throughput-min-raw 1000`` keeps only the pairs with at least 1,000 raw matches (the overlapping ones).

Reported per dataset and method: registered images, 3D points, mean reprojection error (px), mean track length,
relative-rotation error of the registered cameras against the ground truth (all pairs; the wide-baseline
steps), ATE (RMSE of the camera centres after a Sim3 alignment to the ground truth, and as a fraction of the
ground-truth trajectory's extent), two-view rotation errors of the written geometries binned by the true
rotation angle, the fraction of written inliers that are true matches (synthetic: Sampson distance under the
true E below 1 px), and verification time (wall, pairs/s) with the machine's load average.

``python benchmarks/sfm.py --url http://127.0.0.1:PORT --out docs/results/sfm.json --plot docs/sfm_reconstruction.png``
writes the JSON and ``docs/results/sfm.md`` next to it (the tables), and the reconstruction picture.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
from matplotlib.figure import Figure

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "clients" / "python")]

from hdconv_client import Client  # noqa: E402
from hdconv_client import colmap as hdconv_colmap  # noqa: E402

from hdcore.data.essential import REAL_ROOT  # noqa: E402
from hdcore.data.sequence import load_sequence, render_sequence, write_sequence  # noqa: E402
from hdcore.geometry.errors import rotation_error_deg  # noqa: E402

TUM_FRAMES = ("tum_fr1_360_0_1/image1.png", "tum_fr1_360_0_1/image2.png", "tum_fr1_360_0_2/image2.png",
              "tum_fr1_360_0_3/image2.png", "tum_fr1_360_0_4/image2.png")  # frames 0..4 (README: shared links)
TWO_VIEW_BINS = ((0.0, 15.0), (15.0, 30.0), (30.0, 180.0))  # true relative rotation, degrees


# ---------------------------------------------------------------------------------------------------- data
def synthetic_dataset(folder: Path, frames: int, seed: int) -> dict:
    """Renders (once) the sequence; ground truth ``{name: (R_cw, center)}``, wide frames, camera string."""
    if not (folder / "cameras.json").is_file():
        write_sequence(render_sequence(seed, frames), folder)
    meta = load_sequence(folder)
    return {"images": folder / "images", "camera_model": "PINHOLE", "camera_params": meta["colmap_pinhole"],
            "gt": {f["name"]: (f["R_cw"], f["center"]) for f in meta["frames"]},
            "wide": [f["name"] for f in meta["frames"] if f["wide"]],
            "order": [f["name"] for f in meta["frames"]], "up": np.eye(3)}  # world: z up


def dev_dataset(folder: Path, root: Path = REAL_ROOT) -> dict:
    """The five TUM fr1/360 frames; poses relative to frame 0 from the pairs (0, k) (``x_k = R x_0 + t``)."""
    images = folder / "images"
    images.mkdir(parents=True, exist_ok=True)
    pairs = root / "pairs2d"
    gt = {"frame_0.png": (np.eye(3), np.zeros(3))}
    for index, source in enumerate(TUM_FRAMES):
        shutil.copyfile(pairs / source, images / f"frame_{index}.png")
        if index:
            meta = json.loads((pairs / f"tum_fr1_360_0_{index}" / "meta.json").read_text())
            R, t = np.array(meta["R"], float), np.array(meta["t"], float)
            gt[f"frame_{index}.png"] = (R, -R.T @ t)
    meta = json.loads((pairs / "tum_fr1_360_0_1" / "meta.json").read_text())
    K, dist = np.array(meta["K1"]), np.array(meta["dist1"])  # OpenCV [k1, k2, p1, p2, k3]; origin: pixel centre
    params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, *dist[:4], dist[4], 0.0, 0.0, 0.0]
    return {"images": images, "camera_model": "FULL_OPENCV", "camera_params": ",".join(f"{v:g}" for v in params),
            "gt": gt, "wide": [], "order": sorted(gt),
            "up": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])}  # frame 0's camera (y down) -> z up


def build_database(path: Path, data: dict, max_features: int) -> None:
    """SIFT features and exhaustive raw matches (no geometric verification), as docs/sfm.md does."""
    if path.exists():
        path.unlink()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = data["camera_model"]
    reader.camera_params = data["camera_params"]
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    extraction.sift.max_num_features = max_features
    pycolmap.extract_features(path, data["images"], camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.skip_geometric_verification = True
    matching.num_threads = 1
    pycolmap.match_exhaustive(path, matching_options=matching, device=pycolmap.Device.cpu)


def resample_matches(path: Path, count: int, seed: int = 0, min_raw: int = 0) -> int:
    """Every pair gets exactly ``count`` matches: its raw ones (a random subset if more), then random pairings.

    Pairs with fewer than ``min_raw`` raw matches are dropped first (``min_raw`` 1,000 of 2,000 keeps the
    overlapping pairs, at least half of whose matches are COLMAP's own). Returns the number of pairs kept.
    """
    rng = np.random.default_rng(seed)
    with pycolmap.Database.open(path) as db:
        sizes = {image.image_id: db.num_keypoints_for_image(image.image_id) for image in db.read_all_images()}
        pair_ids, matches = db.read_all_matches()
        db.clear_matches()
        db.clear_two_view_geometries()
        kept = 0
        for pair_id, rows in zip(pair_ids, matches, strict=True):
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            rows = np.asarray(rows, np.uint32).reshape(-1, 2)
            if len(rows) < min_raw:
                continue
            kept += 1
            rows = rows[rng.permutation(len(rows))[:count]]
            extra = count - len(rows)
            random = np.stack([rng.integers(0, sizes[id1], extra), rng.integers(0, sizes[id2], extra)], 1)
            db.write_matches(id1, id2, np.concatenate([rows, random.astype(np.uint32)]))
    return kept


# ------------------------------------------------------------------------------------------- verification
def verify_colmap(path: Path) -> dict:
    options = pycolmap.TwoViewGeometryOptions()
    options.compute_relative_pose = True  # so that its two-view rotations can be scored like hdconv's
    options.ransac.random_seed = 0
    load = os.getloadavg()[0]
    started = time.perf_counter()
    pycolmap.geometric_verification(path, two_view_geometry_options=options)
    seconds = time.perf_counter() - started
    return {"seconds": seconds, "load_1min": load}


def verify_hdconv(path: Path, url: str, estimator: str | None, max_pairs_in_flight: int, batch_size: int,
                  model: str | None = None, min_confident: int = hdconv_colmap.DEFAULT_MIN_CONFIDENT,
                  confident_search: bool = hdconv_colmap.DEFAULT_CONFIDENT_SEARCH) -> dict:
    load = os.getloadavg()[0]
    with Client(url, timeout=600) as client:
        report = hdconv_colmap.verify(path, client, estimator=estimator, model=model, min_confident=min_confident,
                                      confident_search=confident_search,
                                      max_pairs_in_flight=max_pairs_in_flight, batch_size=batch_size, overwrite=True,
                                      progress=True)
    return {"seconds": report.seconds, "load_1min": load, "report": report.to_dict()}


# ----------------------------------------------------------------------------------------------- mapping
def mapping_options(dataset: str) -> pycolmap.IncrementalPipelineOptions:
    """The mapper options both methods share: calibrated cameras (intrinsics fixed), single thread, seeded.

    The dev frames are five video frames 1.5-6.5 cm apart (rotation-dominated): the initial pair's triangulation
    angle, the model size and the distortion bound are relaxed for them (TUM's k3 = 1.16 is above COLMAP's
    bogus-parameter bound 1.0).
    """
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = 1
    options.random_seed = 0
    options.ba_refine_focal_length = False
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    options.min_model_size = 3
    if dataset == "dev":
        for holder in (options, options.mapper, options.triangulation):
            holder.max_extra_param = 10.0
        options.mapper.init_min_tri_angle = 1.0
        options.mapper.init_min_num_inliers = 50
        options.mapper.init_max_forward_motion = 1.0
        options.mapper.filter_min_tri_angle = 0.5
        options.triangulation.min_angle = 0.5
    return options


def reconstruct(path: Path, images: Path, out: Path, dataset: str, seed: int = 0):
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    options = mapping_options(dataset)
    options.random_seed = seed
    started = time.perf_counter()
    models = pycolmap.incremental_mapping(path, images, out, options=options)
    seconds = time.perf_counter() - started
    best = max(models.values(), key=lambda model: model.num_reg_images()) if models else None
    return best, len(models), seconds


# ----------------------------------------------------------------------------------------------- metrics
def camera_metrics(model, data: dict) -> dict:
    """Registration, reprojection, tracks, relative rotations and ATE of the largest model vs the ground truth."""
    if model is None:
        return {"registered": 0}
    poses = {}
    for image in model.images.values():
        if image.has_pose:
            pose = image.cam_from_world()
            poses[image.name] = (pose.rotation.matrix(), image.projection_center())
    names = [name for name in data["order"] if name in poses]
    errors, wide_errors = [], []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            R_est = poses[b][0] @ poses[a][0].T
            R_gt = data["gt"][b][0] @ data["gt"][a][0].T
            errors.append(rotation_error_deg(R_est, R_gt))
    order = data["order"]
    for name in data["wide"]:
        previous = order[order.index(name) - 1]
        if name in poses and previous in poses:
            R_est = poses[name][0] @ poses[previous][0].T
            R_gt = data["gt"][name][0] @ data["gt"][previous][0].T
            wide_errors.append(rotation_error_deg(R_est, R_gt))
    out = {"registered": len(names), "of": len(order), "points3D": model.num_points3D(),
           "mean_reprojection_error_px": model.compute_mean_reprojection_error(),
           "mean_track_length": model.compute_mean_track_length(),
           "rel_rotation_error_deg_mean": float(np.mean(errors)) if errors else None,
           "rel_rotation_error_deg_median": float(np.median(errors)) if errors else None,
           "wide_step_rotation_error_deg_mean": float(np.mean(wide_errors)) if wide_errors else None,
           "wide_steps_registered": f"{len(wide_errors)}/{len(data['wide'])}"}
    if len(names) >= 3:
        est = np.array([poses[name][1] for name in names])
        gt = np.array([data["gt"][name][1] for name in names])
        sim3 = pycolmap.estimate_sim3d(est, gt)
        if sim3 is not None:
            aligned = np.array([sim3 * point for point in est])
            residual = np.linalg.norm(aligned - gt, axis=1)
            extent = float(np.linalg.norm(gt.max(0) - gt.min(0)))
            out.update(ate_rmse=float(np.sqrt(np.mean(residual**2))), ate_relative=float(np.sqrt(np.mean(residual**2))
                                                                                         / extent))
    return out


def two_view_metrics(path: Path, data: dict, true_threshold_px: float | None) -> dict:
    """Rotation errors of the written geometries per true-angle bin, and the precision of the written inliers."""
    bins = {f"{lo:g}-{hi:g}": [] for lo, hi in TWO_VIEW_BINS}
    missing = dict.fromkeys(bins, 0)
    precision_true, precision_all = 0, 0
    with pycolmap.Database.open(path) as db:
        names = {image.image_id: image.name for image in db.read_all_images()}
        cameras = {camera.camera_id: camera for camera in db.read_all_cameras()}
        camera_of = {image.image_id: image.camera_id for image in db.read_all_images()}
        pair_ids, _ = db.read_all_matches()
        keypoints = {}
        for pair_id in pair_ids:
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            (R1, c1), (R2, c2) = data["gt"][names[id1]], data["gt"][names[id2]]
            R_gt = R2 @ R1.T
            t_gt = -R2 @ c2 + R_gt @ (R1 @ c1)
            angle = rotation_error_deg(R_gt, np.eye(3))
            key = next(f"{lo:g}-{hi:g}" for lo, hi in TWO_VIEW_BINS if lo <= angle < hi)
            geometry = db.read_two_view_geometry(id1, id2) if db.exists_two_view_geometry(id1, id2) else None
            inliers = np.asarray(geometry.inlier_matches).reshape(-1, 2) if geometry is not None else np.zeros((0, 2))
            if geometry is None or len(inliers) == 0 or geometry.cam2_from_cam1 is None:
                missing[key] += 1
                continue
            bins[key].append(rotation_error_deg(geometry.cam2_from_cam1.rotation.matrix(), R_gt))
            if true_threshold_px is not None:
                for image_id in (id1, id2):
                    if image_id not in keypoints:
                        keypoints[image_id] = np.asarray(db.read_keypoints(image_id))[:, :2].astype(np.float64)
                cam1, cam2 = cameras[camera_of[id1]], cameras[camera_of[id2]]
                x1 = cam1.cam_from_img(keypoints[id1][inliers[:, 0]])
                x2 = cam2.cam_from_img(keypoints[id2][inliers[:, 1]])
                tx = np.array([[0, -t_gt[2], t_gt[1]], [t_gt[2], 0, -t_gt[0]], [-t_gt[1], t_gt[0], 0]])
                error = np.asarray(pycolmap.compute_squared_sampson_error(x1, x2, tx @ R_gt))
                limit = cam1.cam_from_img_threshold(true_threshold_px)
                precision_true += int(np.sum(error < limit**2))
                precision_all += len(error)
    out = {"two_view_rotation_error_deg": {key: {"pairs": len(values) + missing[key], "with_geometry": len(values),
                                                 "mean": float(np.mean(values)) if values else None,
                                                 "median": float(np.median(values)) if values else None}
                                           for key, values in bins.items()}}
    if true_threshold_px is not None:
        out["inlier_precision"] = precision_true / precision_all if precision_all else None
        out["inliers_written"] = precision_all
    return out


# ------------------------------------------------------------------------------------------------- plots
def ground_truth_alignment(model, data: dict):
    """Sim3 taking the model's camera centres onto the true ones (so that pictures show the true frame), or None."""
    pairs = [(image.projection_center(), data["gt"][image.name][1]) for image in model.images.values()
             if image.has_pose and image.name in data["gt"]]
    if len(pairs) < 3:
        return None
    return pycolmap.estimate_sim3d(np.array([a for a, _ in pairs]), np.array([b for _, b in pairs]))


def plot_reconstructions(panels: list[tuple[str, object, object, np.ndarray]], path: Path) -> Path:
    """Points (a sample) and camera centres with viewing directions, one panel per model.

    Args:
        panels: ``(title, reconstruction, Sim3 onto the ground truth or None, 3x3 rotation to a z-up frame)``.
        path: PNG to write.
    """
    figure = Figure(figsize=(5.6 * len(panels), 5.0))
    for index, (title, model, sim3, up) in enumerate(panels):
        axes = figure.add_subplot(1, len(panels), index + 1, projection="3d")
        points = np.array([p.xyz for p in model.points3D.values()])
        colours = np.array([p.color for p in model.points3D.values()]) / 255.0
        posed = [image for image in model.images.values() if image.has_pose]
        centres = np.array([image.projection_center() for image in posed])
        directions = np.array([image.viewing_direction() for image in posed])
        if sim3 is not None:  # into the ground truth's frame and scale
            points = np.array([sim3 * point for point in points])
            centres = np.array([sim3 * point for point in centres])
            directions = directions @ sim3.rotation.matrix().T
        points, centres, directions = points @ up.T, centres @ up.T, directions @ up.T
        keep = np.random.default_rng(0).permutation(len(points))[:6000]
        # robust extent: the 2-98 % box of points and cameras, so that a few far points do not squash the view
        low, high = np.percentile(np.concatenate([points[keep], centres]), [2, 98], axis=0)
        low, high = np.minimum(low, centres.min(0)), np.maximum(high, centres.max(0))
        inside = np.all((points[keep] >= low) & (points[keep] <= high), axis=1)
        axes.scatter(*points[keep][inside].T, s=2, c=colours[keep][inside], depthshade=False)
        scale = 0.06 * float(np.linalg.norm(high - low))
        axes.scatter(*centres.T, s=12, c="red", depthshade=False)
        axes.quiver(*centres.T, *(directions * scale).T, color="red", linewidth=0.8)
        axes.set_title(title, fontsize=9)
        axes.set_box_aspect(np.maximum(high - low, 1e-3 * np.max(high - low)))
        axes.view_init(elev=35, azim=-60)
        for axis in (axes.xaxis, axes.yaxis, axes.zaxis):
            axis.set_ticklabels([])
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    return path


def _largest_model(folder: Path):
    models = [pycolmap.Reconstruction(str(sub)) for sub in sorted(folder.iterdir()) if (sub / "images.bin").is_file()]
    return max(models, key=lambda model: model.num_reg_images()) if models else None


# --------------------------------------------------------------------------------------------------- run
_SEED_KEYS = ("registered", "points3D", "mean_reprojection_error_px", "mean_track_length",
              "rel_rotation_error_deg_mean", "wide_step_rotation_error_deg_mean", "ate_rmse", "ate_relative")


def run_dataset(name: str, data: dict, work: Path, args, previous: dict) -> tuple[dict, dict]:
    """Verify a copy of the raw database per method (or reuse it), then map it with ``--mapper-seeds`` seeds.

    The incremental mapper's result depends on its random seed (RANSAC of the initial pair and of each image's
    registration); the metrics are the mean over seeds, each seed's values listed under ``per_seed``.
    """
    raw = work / f"{name}_raw.db"
    reuse = args.reuse and raw.is_file() and name in previous
    if not reuse:
        build_database(raw, data, args.max_features)
    results, models = {}, {}
    for method in ("colmap", "hdconv"):
        path = work / f"{name}_{method}.db"
        if reuse:
            timing = previous[name][method]["verification"]
        else:
            shutil.copyfile(raw, path)
            timing = verify_colmap(path) if method == "colmap" else verify_hdconv(
                path, args.url, args.estimator, args.max_pairs_in_flight, args.batch_size, args.model,
                args.min_confident, args.confident_search)
            with pycolmap.Database.open(path) as db:
                pairs = len(db.read_all_matches()[0])
            timing["pairs"] = pairs
            timing["pairs_per_second"] = pairs / timing["seconds"]
        per_seed = []
        for seed in range(args.mapper_seeds):
            model, count, map_seconds = reconstruct(path, data["images"], work / f"{name}_{method}_sparse", name,
                                                    seed)
            if seed == 0:
                models[method] = model
            per_seed.append({"seed": seed, "models": count, "mapping_seconds": map_seconds,
                             **camera_metrics(model, data)})
        summary = {}
        for key in _SEED_KEYS:
            values = [entry[key] for entry in per_seed if entry.get(key) is not None]
            summary[key] = float(np.mean(values)) if values else None
        summary["wide_steps_registered"] = per_seed[0].get("wide_steps_registered")
        summary["of"] = per_seed[0].get("of")
        results[method] = {"verification": timing, **summary, "per_seed": per_seed,
                           **two_view_metrics(path, data, 1.0 if name == "synthetic" else None)}
        print(json.dumps({name: {method: results[method]}}, indent=1, default=str), flush=True)
    return results, models


def run_throughput(work: Path, args) -> dict:
    path = work / "throughput.db"
    shutil.copyfile(work / "synthetic_raw.db", path)
    pairs = resample_matches(path, args.throughput_matches, min_raw=args.throughput_min_raw)
    limit = args.throughput_pairs
    if limit and limit < pairs:  # keep the first pairs only (their matches are already resampled)
        with pycolmap.Database.open(path) as db:
            pair_ids, _ = db.read_all_matches()
            for pair_id in pair_ids[limit:]:
                db.delete_matches(*pycolmap.pair_id_to_image_pair(pair_id))
        pairs = limit
    out = {"pairs": pairs, "matches_per_pair": args.throughput_matches, "min_raw_matches": args.throughput_min_raw}
    colmap_copy = work / "throughput_colmap.db"
    shutil.copyfile(path, colmap_copy)
    out["colmap"] = verify_colmap(colmap_copy)
    out["hdconv"] = verify_hdconv(path, args.url, args.estimator, args.max_pairs_in_flight, args.batch_size,
                                  args.model, args.min_confident, args.confident_search)
    for method in ("colmap", "hdconv"):
        out[method]["pairs_per_second"] = pairs / out[method]["seconds"]
    print(json.dumps({"throughput": out}, indent=1), flush=True)
    return out


def _fmt(value, digits=2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def write_markdown(results: dict, path: Path) -> Path:
    lines = ["# SfM: COLMAP's geometric verification vs `hdconv-client colmap verify`", "",
             f"Command: `{results['command']}`"
             + (f" (verification: `{results['verification_command']}`)" if "verification_command" in results else "")
             + f". Machine: {results['machine']}.", "",
             "Each method verifies a copy of the same database (pycolmap SIFT, exhaustive matching without "
             "verification); the same `pycolmap.incremental_mapping` options then reconstruct it "
             "(intrinsics fixed; see `mapping_options` in `benchmarks/sfm.py`), once per random seed; the largest "
             "model of each run is scored and the table gives the mean over seeds (`per_seed` in the JSON). "
             "Rotation errors in degrees; ATE is the RMSE of the camera centres after a Sim3 alignment to the "
             "ground truth (metres; relative: divided by the extent of the true trajectory).", ""]
    for name in ("synthetic", "dev"):
        if name not in results:
            continue
        block = results[name]
        lines += [f"## {name}", "", "| | COLMAP | hdconv |", "| --- | --- | --- |"]
        rows = [("registered images", "registered"), ("3D points", "points3D"),
                ("mean reprojection error (px)", "mean_reprojection_error_px"),
                ("mean track length", "mean_track_length"),
                ("relative-rotation error, all pairs, mean", "rel_rotation_error_deg_mean"),
                ("relative-rotation error, all pairs, median", "rel_rotation_error_deg_median"),
                ("rotation error of the wide-baseline steps, mean", "wide_step_rotation_error_deg_mean"),
                ("wide-baseline steps registered", "wide_steps_registered"),
                ("ATE RMSE (m)", "ate_rmse"), ("ATE / trajectory extent", "ate_relative"),
                ("inlier precision (true-match fraction of written inliers)", "inlier_precision"),
                ("inliers written", "inliers_written")]
        for label, key in rows:
            if any(key in block[m] for m in ("colmap", "hdconv")):
                digits = 4 if key.startswith(("ate", "inlier_precision")) else 3 if "error" in key else 2
                lines.append(f"| {label} | {_fmt(block['colmap'].get(key), digits)} | "
                             f"{_fmt(block['hdconv'].get(key), digits)} |")
        for method in ("colmap", "hdconv"):
            timing = block[method]["verification"]
            block[method]["_time"] = (f"{timing['seconds']:.1f} s, {timing['pairs_per_second']:.1f} pairs/s "
                                      f"(load {timing['load_1min']:.1f})")
        lines.append(f"| verification time ({block['colmap']['verification']['pairs']} pairs) | "
                     f"{block['colmap']['_time']} | {block['hdconv']['_time']} |")
        lines += ["", "Two-view geometries written, by true relative rotation: pairs with a geometry / pairs, "
                  "mean (median) rotation error of `cam2_from_cam1`:", "", "| true rotation | COLMAP | hdconv |",
                  "| --- | --- | --- |"]
        for key in block["colmap"]["two_view_rotation_error_deg"]:
            cells = []
            for method in ("colmap", "hdconv"):
                entry = block[method]["two_view_rotation_error_deg"][key]
                cells.append(f"{entry['with_geometry']}/{entry['pairs']}, {_fmt(entry['mean'], 3)} "
                             f"({_fmt(entry['median'], 3)})")
            lines.append(f"| {key} deg | {cells[0]} | {cells[1]} |")
        lines.append("")
    if "throughput" in results:
        block = results["throughput"]
        only = (f" with at least {block['min_raw_matches']} raw matches" if block.get("min_raw_matches") else "")
        lines += ["## Throughput", "",
                  f"{block['pairs']} pairs of the synthetic database{only}, each with exactly "
                  f"{block['matches_per_pair']} matches (raw, then random pairings); the service on the same machine.",
                  "", "| | pairs/s | seconds | load (1 min) |",
                  "| --- | --- | --- | --- |"]
        for method in ("colmap", "hdconv"):
            entry = block[method]
            lines.append(f"| {method} | {entry['pairs_per_second']:.2f} | {entry['seconds']:.1f} | "
                         f"{entry['load_1min']:.1f} |")
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True, help="a running hdconv service")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "sfm.json")
    parser.add_argument("--work", type=Path, default=REPO / "data_cache" / "sfm")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-features", type=int, default=8192, help="SIFT features per image (COLMAP's default)")
    parser.add_argument("--estimator", default=None, help="hdconv estimator (default: the service's)")
    parser.add_argument("--model", default=None, help="hdconv essential model (default: the service's)")
    parser.add_argument("--max-pairs-in-flight", type=int, default=hdconv_colmap.DEFAULT_MAX_PAIRS_IN_FLIGHT)
    parser.add_argument("--min-confident", type=int, default=hdconv_colmap.DEFAULT_MIN_CONFIDENT,
                        help="colmap verify's min_confident (0: estimate every pair)")
    parser.add_argument("--confident-search", action=argparse.BooleanOptionalAction,
                        default=hdconv_colmap.DEFAULT_CONFIDENT_SEARCH, help="colmap verify's confident_search")
    parser.add_argument("--batch-size", type=int, default=hdconv_colmap.DEFAULT_BATCH_SIZE)
    parser.add_argument("--throughput-matches", type=int, default=2000)
    parser.add_argument("--throughput-pairs", type=int, default=64, help="0: every pair")
    parser.add_argument("--throughput-min-raw", type=int, default=0,
                        help="throughput: only pairs with at least this many raw matches (1000: the overlapping ones)")
    parser.add_argument("--datasets", default="synthetic,dev,throughput")
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the hdconv reconstructions")
    parser.add_argument("--plot-only", action="store_true", help="only redraw --plot from the saved models")
    parser.add_argument("--mapper-seeds", type=int, default=3, help="mapper runs (random seeds) per database")
    parser.add_argument("--reuse", action="store_true",
                        help="keep the verified databases of an earlier run (and its timings); map them again")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    wanted = args.datasets.split(",")
    results = {"command": "python benchmarks/sfm.py " + " ".join(sys.argv[1:] if argv is None else argv),
               "machine": f"{os.cpu_count()} CPU cores (shared; load average given per timing), no GPU",
               "pycolmap": pycolmap.__version__}
    previous = json.loads(args.out.read_text()) if args.out.is_file() else {}
    datasets = {}
    for name in ("synthetic", "dev"):
        if name in wanted or args.plot_only:
            datasets[name] = (synthetic_dataset(args.work / "synthetic", args.frames, args.seed) if name == "synthetic"
                              else dev_dataset(args.work / "dev"))
        if name in wanted and not args.plot_only:
            results[name], _ = run_dataset(name, datasets[name], args.work, args, previous)
        elif name in previous:
            results[name] = previous[name]
    if "throughput" in wanted and not (args.reuse and "throughput" in previous):
        results["throughput"] = run_throughput(args.work, args)
    elif "throughput" in previous:
        results["throughput"] = previous["throughput"]
    if args.reuse and "command" in previous:
        results["verification_command"] = previous.get("verification_command", previous["command"])
    if not args.plot_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1, default=str))
        write_markdown(results, args.out.with_suffix(".md"))
        print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    if args.plot is not None:
        panels = []
        for name, data in datasets.items():
            folder = args.work / f"{name}_hdconv_sparse"
            model = _largest_model(folder) if folder.is_dir() else None
            if model is not None:
                label = {"synthetic": "synthetic sequence", "dev": "TUM fr1/360 (dev frames)"}[name]
                panels.append((f"{label}: {model.num_reg_images()} cameras, {model.num_points3D()} points "
                               "(hdconv verification)", model, ground_truth_alignment(model, data), data["up"]))
        if panels:
            print(f"wrote {plot_reconstructions(panels, args.plot)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

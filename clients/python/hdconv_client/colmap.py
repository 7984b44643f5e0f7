"""COLMAP geometric verification through the hdconv service: ``verify(database, client)``.

COLMAP's mapper reconstructs from the ``two_view_geometries`` table of its database: for each matched image
pair, the inlier matches of a two-view geometry and its configuration. This module fills that table from the
service instead of COLMAP's own RANSAC verification::

    pycolmap.extract_features(db, images)                           # keypoints (and descriptors)
    options = pycolmap.FeatureMatchingOptions()
    options.skip_geometric_verification = True
    pycolmap.match_exhaustive(db, matching_options=options)         # raw matches, no geometries
    with hdconv_client.Client(url) as client:
        hdconv_client.colmap.verify(db, client)                     # two-view geometries from the service
    pycolmap.incremental_mapping(db, images, out)                   # the mapper, unchanged

For every matched pair it sends the keypoints of the raw matches, ``K`` and OpenCV distortion coefficients of
both cameras to ``/v1/essential/correspondences/batch`` (several pairs per request, a bounded number of
requests in flight, 503s retried by the client), and writes as inlier matches those the network kept that lie
within ``max_error`` (8 px, Sampson; COLMAP's own is 4, see :data:`DEFAULT_MAX_ERROR`) of the service's ``E``,
then ``E``, ``F = K2^-T E K1^-1``, ``cam2_from_cam1`` (R, t) and config CALIBRATED; a pair with fewer than
``min_inliers`` inliers, or no estimate, is written as "no geometry" (config UNDEFINED, no inliers), as
COLMAP's own verification does. Pairs that already have a two-view geometry are skipped unless
``overwrite=True``, so an interrupted run resumes where it stopped.

Nothing is written before the database has been read, every camera model mapped and the service answered, so
a missing database, an unsupported camera model or an unreachable service leave the database as it was.

Pixel conventions: COLMAP puts the origin at the top-left corner of the top-left pixel, the service
(``../shared/DESIGN.md``) at that pixel's centre; keypoints and principal points are shifted by 0.5 px on the
way out, and ``F`` is expressed in COLMAP's convention on the way back.

Needs the ``colmap`` extra: ``pip install "hdconv-client[colmap]"`` (pycolmap).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from . import _constants as C
from ._sync import Client
from .batch import run_concurrently
from .types import EssentialPair, EssentialResult

try:  # the optional extra; the error names it instead of a bare ModuleNotFoundError
    import pycolmap
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        'hdconv_client.colmap needs pycolmap: pip install "hdconv-client[colmap]"'
    ) from exc

__all__ = [
    "DEFAULT_BATCH_SIZE",
    "DEFAULT_CONFIDENT_SEARCH",
    "DEFAULT_MAX_ERROR",
    "DEFAULT_MAX_PAIRS_IN_FLIGHT",
    "DEFAULT_MIN_CONFIDENT",
    "DEFAULT_MIN_INLIERS",
    "SUPPORTED_MODELS",
    "ColmapError",
    "VerifyReport",
    "camera_intrinsics",
    "describe",
    "fundamental_from_essential",
    "verify",
]

# The defaults, with their reasons, are in _constants (shared with the command line).
DEFAULT_MIN_INLIERS = C.COLMAP_MIN_INLIERS
DEFAULT_MIN_CONFIDENT = C.COLMAP_MIN_CONFIDENT
DEFAULT_CONFIDENT_SEARCH = C.COLMAP_CONFIDENT_SEARCH
DEFAULT_MAX_ERROR = C.COLMAP_MAX_ERROR
DEFAULT_BATCH_SIZE = C.COLMAP_BATCH_SIZE
DEFAULT_MAX_PAIRS_IN_FLIGHT = C.COLMAP_MAX_PAIRS_IN_FLIGHT
MIN_SENT_MATCHES = 8  # fewest matches every estimator of the service accepts (the 8-point solver's sample)

# COLMAP model -> how its parameter vector maps to (fx, fy, cx, cy) and OpenCV's [k1, k2, p1, p2, (k3, ...)].
# COLMAP's radial / tangential terms are OpenCV's (same polynomial on normalized coordinates), so the
# coefficients carry over as they are.
SUPPORTED_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


class ColmapError(ValueError):
    """The database cannot be verified as it is (missing, unreadable, a camera model the service cannot use)."""


@dataclass(frozen=True)
class VerifyReport:
    """What one :func:`verify` run did.

    Attributes:
        database: the database path.
        matched_pairs: image pairs with raw matches in the database.
        skipped: pairs left alone because they already had a two-view geometry (resume).
        verified: pairs written by this run (sent to the service, or decided locally when they had fewer than
            ``max(min_inliers, 8)`` matches).
        with_geometry: of those, pairs written with a CALIBRATED geometry (>= ``min_inliers`` inliers).
        sent: pairs sent to the service.
        seconds: wall time of the verification (reading the database to the last write).
        estimated: of the pairs sent, those the service returned an estimate for (the others: too few matches the
            network is confident about, ``min_confident``, or no model found).
    """

    database: str
    matched_pairs: int
    skipped: int
    verified: int
    with_geometry: int
    sent: int
    seconds: float
    estimated: int = 0

    @property
    def pairs_per_second(self) -> float:
        """Verified pairs per second of wall time."""
        return self.verified / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (with ``pairs_per_second``)."""
        return {**asdict(self), "pairs_per_second": self.pairs_per_second}


def camera_intrinsics(model: str, params: Sequence[float]) -> tuple[np.ndarray, np.ndarray | None]:
    """``K`` and OpenCV distortion coefficients of a COLMAP camera, in COLMAP's pixel convention.

    Args:
        model: COLMAP model name, one of ``SUPPORTED_MODELS``.
        params: the camera's parameter vector in COLMAP's order (e.g. PINHOLE: fx, fy, cx, cy; OPENCV: fx, fy,
            cx, cy, k1, k2, p1, p2), pixels, origin at the top-left corner of the image.

    Returns:
        ``(K, dist)``: float64 [3, 3] and float64 [4] (``[k1, k2, p1, p2]``) or [8] (FULL_OPENCV's
        ``[k1, k2, p1, p2, k3, k4, k5, k6]``), or None for the pinhole models.

    Raises:
        ColmapError: for any other model (fisheye and the like: the service takes OpenCV's pinhole
            distortion only), or a parameter vector of the wrong length.
    """
    expected = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8, "FULL_OPENCV": 12}
    if model not in expected:
        raise ColmapError(
            f"camera model {model} is not supported (supported: {', '.join(SUPPORTED_MODELS)}); "
            "undistort the images first or use one of these models"
        )
    p = np.asarray(params, dtype=np.float64).reshape(-1)
    if p.size != expected[model]:
        raise ColmapError(f"camera model {model} needs {expected[model]} parameters, got {p.size}")
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    else:
        fx, fy, cx, cy = p[:4]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist: np.ndarray | None = None
    if model == "SIMPLE_RADIAL":
        dist = np.array([p[3], 0.0, 0.0, 0.0])
    elif model == "RADIAL":
        dist = np.array([p[3], p[4], 0.0, 0.0])
    elif model in ("OPENCV", "FULL_OPENCV"):
        dist = p[4:].copy()
    return K, dist


def fundamental_from_essential(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """``F = K2^-T E K1^-1``, so that ``p2^T F p1 = 0`` for pixels ``p = K u`` (homogeneous), scaled to unit norm.

    Args:
        E: float [3, 3] essential matrix, ``u2^T E u1 = 0`` on normalized coordinates.
        K1, K2: float [3, 3] intrinsics of the two cameras (the pixel convention of ``p``).
    """
    F = np.linalg.inv(K2).T @ np.asarray(E, dtype=np.float64) @ np.linalg.inv(K1)
    return F / np.linalg.norm(F)


def _service_intrinsics(K: np.ndarray) -> np.ndarray:
    """COLMAP's K (origin at the top-left corner) -> the service's (origin at the top-left pixel's centre)."""
    shifted = K.copy()
    shifted[:2, 2] -= 0.5
    return shifted


@dataclass(frozen=True)
class _Pair:
    image_id1: int
    image_id2: int
    matches: np.ndarray  # uint32 [M, 2]: keypoint rows in image 1, image 2


def _read_database(db: Any, overwrite: bool, min_sent: int):
    images = {image.image_id: image for image in db.read_all_images()}
    cameras = {camera.camera_id: camera for camera in db.read_all_cameras()}
    intrinsics = {}
    for camera_id in sorted({image.camera_id for image in images.values()}):
        camera = cameras[camera_id]
        try:
            intrinsics[camera_id] = (camera, *camera_intrinsics(camera.model.name, camera.params))
        except ColmapError as exc:
            users = sorted(image.name for image in images.values() if image.camera_id == camera_id)
            shown = ", ".join(users[:3]) + (", ..." if len(users) > 3 else "")
            raise ColmapError(f"camera {camera_id} (images {shown}): {exc}") from None
    pair_ids, all_matches = db.read_all_matches()
    pairs, skipped = [], 0
    for pair_id, matches in zip(pair_ids, all_matches, strict=True):
        image_id1, image_id2 = pycolmap.pair_id_to_image_pair(pair_id)
        if not overwrite and db.exists_two_view_geometry(image_id1, image_id2):
            skipped += 1
            continue
        pairs.append(_Pair(int(image_id1), int(image_id2), np.asarray(matches, dtype=np.uint32).reshape(-1, 2)))
    needed = {image_id for pair in pairs if len(pair.matches) >= min_sent for image_id in
              (pair.image_id1, pair.image_id2)}
    keypoints = {image_id: np.asarray(db.read_keypoints(image_id), dtype=np.float64)[:, :2] for image_id in
                 sorted(needed)}
    return images, intrinsics, pairs, skipped, keypoints


def _geometry(pair: _Pair, result: EssentialResult | None, camera1: Any, camera2: Any, keypoints: Mapping,
              min_inliers: int, max_error: float) -> Any:
    """The TwoViewGeometry to write for one pair (no geometry when there is no estimate or too few inliers).

    The inlier matches are those the network kept (probability >= the request's threshold) whose squared
    Sampson distance to the service's ``E`` is below COLMAP's ``max_error`` pixels, converted to normalized
    units per camera as COLMAP's own verification does: COLMAP's mapper builds its tracks from these, and a
    sub-pixel consensus set (the estimator's RANSAC threshold) would drop most correct matches of a small image.
    """
    if result is None or result.essential is None or result.rotation is None or result.translation is None:
        return pycolmap.TwoViewGeometry()
    kept = np.zeros(len(pair.matches), bool)
    kept[np.asarray(result.inliers, dtype=np.int64).reshape(-1)] = True
    x1 = camera1.cam_from_img(keypoints[pair.image_id1][pair.matches[:, 0]])
    x2 = camera2.cam_from_img(keypoints[pair.image_id2][pair.matches[:, 1]])
    threshold = (camera1.cam_from_img_threshold(max_error) + camera2.cam_from_img_threshold(max_error)) / 2
    close = np.asarray(pycolmap.compute_squared_sampson_error(x1, x2, result.essential)) < threshold**2
    inliers = np.flatnonzero(kept & close)
    if len(inliers) < min_inliers:
        return pycolmap.TwoViewGeometry()
    K1, K2 = camera1.calibration_matrix(), camera2.calibration_matrix()
    geometry = pycolmap.TwoViewGeometry()
    geometry.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
    geometry.E = result.essential
    geometry.F = fundamental_from_essential(result.essential, K1, K2)
    geometry.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(result.rotation), result.translation)
    geometry.inlier_matches = np.ascontiguousarray(pair.matches[inliers], dtype=np.uint32)
    return geometry


def verify(
    database: str | os.PathLike[str],
    client: Client,
    *,
    estimator: str | None = None,
    threshold: float | None = None,
    model: str | None = None,
    min_inliers: int = DEFAULT_MIN_INLIERS,
    min_confident: int = DEFAULT_MIN_CONFIDENT,
    confident_search: bool = DEFAULT_CONFIDENT_SEARCH,
    max_error: float = DEFAULT_MAX_ERROR,
    max_pairs_in_flight: int = DEFAULT_MAX_PAIRS_IN_FLIGHT,
    batch_size: int = DEFAULT_BATCH_SIZE,
    overwrite: bool = False,
    progress: bool = True,
) -> VerifyReport:
    """Write the two-view geometries of every matched image pair of a COLMAP database from the service.

    Args:
        database: path of an existing COLMAP database with keypoints and raw matches (e.g. after
            ``match_exhaustive`` with ``skip_geometric_verification=True``).
        client: a :class:`Client` of the service (its retries handle 503 / 502 / 504).
        estimator, threshold, model: as for :meth:`Client.essential_correspondences` (None: the service's
            defaults, its measured best).
        min_inliers: pairs with fewer inliers are written as "no geometry" (COLMAP's default 15).
        min_confident: sent with every pair: the service estimates nothing (so the pair is written as "no
            geometry") unless at least this many of its matches have probability >= 0.5 (>= 0; default
            :data:`DEFAULT_MIN_CONFIDENT`, 8: measured to keep or improve reconstructions and to end the search at
            once on most pairs without a geometry; 0 estimates every pair).
        confident_search: sent with every pair: where the service's full search would run and 32 to half of the
            predicted inliers have probability >= 0.5, it searches those confident matches alone (default
            :data:`DEFAULT_CONFIDENT_SEARCH`, True: measured faster on pairs seen from far apart, with the
            benchmark sequence's reconstruction unchanged; False: one search on every predicted inlier, the
            service's own default).
        max_error: pixels; a match the network kept is an inlier when its Sampson distance to the service's
            ``E`` is below this (default :data:`DEFAULT_MAX_ERROR`, 8; COLMAP's own verification uses 4).
        max_pairs_in_flight: most pairs sent and not yet answered (>= 1).
        batch_size: pairs per ``/batch`` request (>= 1; capped at ``max_pairs_in_flight``).
        overwrite: re-verify pairs that already have a two-view geometry (default: skip them, i.e. resume).
        progress: show a tqdm bar of verified pairs (stderr).

    Returns:
        A :class:`VerifyReport`.

    Raises:
        FileNotFoundError: the database does not exist (nothing is created).
        ColmapError: the database cannot be read, or a camera model is not supported (nothing written).
        APIConnectionError: the service does not answer (nothing written if it did not answer at the start;
            otherwise the pairs answered so far are saved and a second run resumes).
        HdconvError: any other failure of the service after the client's retries (pairs answered so far are
            saved).
        ValueError: a bad argument.
    """
    for name, value in (("min_inliers", min_inliers), ("max_pairs_in_flight", max_pairs_in_flight),
                        ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if isinstance(min_confident, bool) or not isinstance(min_confident, int) or min_confident < 0:
        raise ValueError(f"min_confident must be an integer >= 0, got {min_confident!r}")
    if isinstance(max_error, bool) or not isinstance(max_error, (int, float)) or not max_error > 0:
        raise ValueError(f"max_error must be > 0 pixels, got {max_error!r}")
    # Validates estimator / threshold / model / confident_search the way every request will, before anything is read
    # or sent.
    EssentialPair(np.zeros((0, 2)), np.zeros((0, 2)), np.eye(3), None, None, None, estimator, threshold, model,
                  min_confident, confident_search)
    path = Path(database)
    if not path.is_file():  # Database.open would create an empty database there
        raise FileNotFoundError(f"COLMAP database {path} does not exist")
    started = time.perf_counter()
    min_sent = max(min_inliers, MIN_SENT_MATCHES)
    try:
        db = pycolmap.Database.open(str(path))
    except (RuntimeError, ValueError) as exc:  # pycolmap's RuntimeError on a file that is not a database
        raise ColmapError(f"cannot open COLMAP database {path}: {exc}") from None
    with db:
        try:
            images, intrinsics, pairs, skipped, keypoints = _read_database(db, overwrite, min_sent)
        except ColmapError:
            raise
        except (RuntimeError, ValueError, KeyError) as exc:  # a damaged database: a row or table missing
            raise ColmapError(f"cannot read COLMAP database {path}: {exc}") from None
        local = [pair for pair in pairs if len(pair.matches) < min_sent]
        remote = [pair for pair in pairs if len(pair.matches) >= min_sent]
        if remote:
            client.health()  # fails fast (no retries) on an unreachable service, before anything is written

        cameras = {image_id: intrinsics[image.camera_id] for image_id, image in images.items()}
        batch = min(batch_size, max_pairs_in_flight)
        chunks = [remote[start:start + batch] for start in range(0, len(remote), batch)]
        counts = {"verified": 0, "with_geometry": 0, "estimated": 0}

        def request(chunk: Sequence[_Pair]) -> list[EssentialResult]:
            items = []
            for pair in chunk:
                (_, K1, dist1), (_, K2, dist2) = cameras[pair.image_id1], cameras[pair.image_id2]
                points1 = keypoints[pair.image_id1][pair.matches[:, 0]] - 0.5
                points2 = keypoints[pair.image_id2][pair.matches[:, 1]] - 0.5
                items.append(EssentialPair(points1, points2, _service_intrinsics(K1), _service_intrinsics(K2),
                                           dist1, dist2, estimator, threshold, model, min_confident,
                                           confident_search))
            return client.essential_correspondences_batch(items)

        def write(chunk: Sequence[_Pair], results: Sequence[EssentialResult | None]) -> None:
            # One transaction per answered request: a crash loses at most the requests in flight.
            with pycolmap.DatabaseTransaction(db):
                for pair, result in zip(chunk, results, strict=True):
                    camera1, camera2 = cameras[pair.image_id1][0], cameras[pair.image_id2][0]
                    geometry = _geometry(pair, result, camera1, camera2, keypoints, min_inliers, max_error)
                    if db.exists_two_view_geometry(pair.image_id1, pair.image_id2):
                        db.delete_two_view_geometry(pair.image_id1, pair.image_id2)
                    db.write_two_view_geometry(pair.image_id1, pair.image_id2, geometry)
                    counts["with_geometry"] += int(len(geometry.inlier_matches) > 0)
                    counts["estimated"] += int(result is not None and result.essential is not None)
            counts["verified"] += len(chunk)
            bar.update(len(chunk))

        with tqdm(total=len(pairs), desc="colmap verify", unit="pair", disable=not progress) as bar:
            if local:
                write(local, [None] * len(local))
            run_concurrently(
                request,
                chunks,
                max_in_flight=max(1, max_pairs_in_flight // batch),
                progress=False,
                raise_errors=True,
                on_result=lambda index, results: write(chunks[index], results),
            )
    return VerifyReport(
        database=str(path),
        matched_pairs=len(pairs) + skipped,
        skipped=skipped,
        verified=counts["verified"],
        with_geometry=counts["with_geometry"],
        sent=len(remote),
        seconds=time.perf_counter() - started,
        estimated=counts["estimated"],
    )


def describe(report: VerifyReport | Mapping[str, Any]) -> str:
    """One line for humans: ``verified 40 of 45 matched pairs (5 already done), 38 with a geometry (39 of 40 sent
    estimated); 3.3 s, 12.3 pairs/s``."""
    data = report.to_dict() if isinstance(report, VerifyReport) else dict(report)
    return (
        f"verified {data['verified']} of {data['matched_pairs']} matched pairs ({data['skipped']} already done), "
        f"{data['with_geometry']} with a geometry ({data.get('estimated', 0)} of {data['sent']} sent estimated); "
        f"{data['seconds']:.1f} s, {data['pairs_per_second']:.1f} pairs/s"
    )


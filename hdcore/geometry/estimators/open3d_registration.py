"""Open3D's correspondence-based rigid registration: RANSAC, Fast Global Registration and point-to-plane ICP.

Inputs are validated float64 arrays (``source[i]`` pairs with ``target[i]``, metres); transforms are
``T_target_source`` float64 [4, 4] (``x_target = R x_source + t``).

Random seeds. RANSAC draws its samples from Open3D's one process-wide generator (``o3d.utility.random``). A call
with ``seed`` reseeds that generator and runs under :data:`_SEEDED_LOCK`, so two seeded calls on different
threads never interleave their seeding and sampling, and a seeded call gives the same samples as when it runs
alone (what ``hdconv eval registration --seed`` relies on). A call without ``seed`` never touches the generator:
that is the service's path (its routes never pass a seed), so one request can never reseed the RNG another
request's RANSAC is drawing from, and unseeded calls run concurrently without the lock. An unseeded call running
at the same time as a seeded one still draws from the shared generator; seeded runs are reproducible where they
were before, in a process that does not run unseeded RANSAC beside them (evaluation, benchmarks).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import numpy as np
import open3d as o3d

from hdcore.geometry.ransac import EDGE_SIMILARITY, RANSAC_SAMPLE, refine_hypothesis

__all__ = [
    "FGR_ITERATIONS",
    "fgr",
    "icp_point_to_plane",
    "point_cloud",
    "ransac",
    "valid_rotation",
]

FGR_ITERATIONS = 64  # Open3D's default number of graduated non-convexity iterations
ROTATION_TOLERANCE = 1e-6  # |R^T R - I| allowed in a transform Open3D returns

# Serializes the calls that reseed Open3D's process-wide generator (see the module docstring).
_SEEDED_LOCK = threading.Lock()


@contextlib.contextmanager
def _seeded(seed: int | None) -> Iterator[None]:
    if seed is None:
        yield
        return
    with _SEEDED_LOCK:
        o3d.utility.random.seed(int(seed))
        yield


def point_cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    """An Open3D point cloud of float [N, 3] points (copied into Open3D's storage)."""
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def _identity_pairs(count: int) -> o3d.utility.Vector2iVector:
    return o3d.utility.Vector2iVector(np.repeat(np.arange(count, dtype=np.int32)[:, None], 2, axis=1))


def valid_rotation(T: np.ndarray) -> bool:
    """True when ``T`` is finite and its upper-left 3x3 block is a rotation (orthonormal, det > 0)."""
    R = T[:3, :3]
    return bool(
        np.all(np.isfinite(T)) and np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOLERANCE) and np.linalg.det(R) > 0
    )


def ransac(
    source: np.ndarray,
    target: np.ndarray,
    distance: float,
    iterations: int,
    confidence: float,
    *,
    seed: int | None = None,
) -> np.ndarray | None:
    """Open3D ``registration_ransac_based_on_correspondence`` on N given pairs, its winner refitted.

    3-point samples (:data:`RANSAC_SAMPLE`), edge-length (:data:`EDGE_SIMILARITY`) and distance checkers, then a
    least-squares refit on the correspondences the winner explains (``geometry.ransac.refine_hypothesis``); the
    numpy twin ``geometry.ransac.ransac_rigid`` runs the same estimator vectorised, with its own generator.

    Args:
        source, target: float64 [N, 3], metres; row i pairs with row i.
        distance: inlier distance in metres, > 0.
        iterations: hypotheses at most, >= 1.
        confidence: Open3D's early-exit confidence in (0, 1].
        seed: reseed Open3D's process-wide generator first, under a lock (module docstring); None leaves it alone.

    Returns:
        ``T_target_source`` float64 [4, 4], or None when no hypothesis passed the checkers or the winner rests on
        fewer than ``geometry.rigid.MIN_POINTS_RANSAC`` correspondences within ``distance``.
    """
    registration = o3d.pipelines.registration
    with _seeded(seed):
        result = registration.registration_ransac_based_on_correspondence(
            point_cloud(source),
            point_cloud(target),
            _identity_pairs(len(source)),
            distance,
            registration.TransformationEstimationPointToPoint(False),
            RANSAC_SAMPLE,
            [
                registration.CorrespondenceCheckerBasedOnEdgeLength(EDGE_SIMILARITY),
                registration.CorrespondenceCheckerBasedOnDistance(distance),
            ],
            registration.RANSACConvergenceCriteria(int(iterations), float(confidence)),
        )
    if result.fitness == 0:  # no hypothesis passed the checkers: Open3D returns the identity
        return None
    # Open3D samples with replacement, so a winner may rest on one or two distinct correspondences: None then.
    return refine_hypothesis(source, target, np.asarray(result.transformation, dtype=np.float64), distance)


def fgr(source: np.ndarray, target: np.ndarray, distance: float, *, seed: int | None = None) -> np.ndarray:
    """Open3D ``registration_fgr_based_on_correspondence`` on N given pairs.

    Args:
        source, target: float64 [N, 3], metres, paired by row.
        distance: maximum correspondence distance in metres (absolute scale).
        seed: as for :func:`ransac`.

    Returns:
        ``T_target_source`` float64 [4, 4] (not checked: see :func:`valid_rotation`).
    """
    registration = o3d.pipelines.registration
    # use_absolute_scale: the distance is in metres, not relative to the cloud's extent.
    option = registration.FastGlobalRegistrationOption(
        maximum_correspondence_distance=distance,
        use_absolute_scale=True,
        decrease_mu=True,
        iteration_number=FGR_ITERATIONS,
    )
    with _seeded(seed):
        result = registration.registration_fgr_based_on_correspondence(
            point_cloud(source), point_cloud(target), _identity_pairs(len(source)), option
        )
    return np.asarray(result.transformation, dtype=np.float64)


def icp_point_to_plane(
    source: np.ndarray,
    target: np.ndarray,
    T: np.ndarray,
    distance: float,
    *,
    tukey_scale: float,
    max_iterations: int,
    target_normals: np.ndarray | None = None,
    normal_radius: float | None = None,
    normal_max_nn: int | None = None,
) -> tuple[np.ndarray, float, float]:
    """Open3D ``registration_icp``, point to plane with a Tukey kernel, started at ``T``.

    Args:
        source: float64 [Ns, 3], metres, source frame.
        target: float64 [Nt, 3], metres, target frame.
        T: initial ``T_target_source`` float64 [4, 4].
        distance: pairing distance in metres.
        tukey_scale: scale of the Tukey biweight in metres (residuals beyond it get no weight).
        max_iterations: ICP iterations at most.
        target_normals: float64 [Nt, 3] normals of ``target``; None estimates them with a hybrid search of
            ``normal_radius`` metres and at most ``normal_max_nn`` neighbours.

    Returns:
        ``(transform, fitness, inlier_rmse)``: Open3D's result, unchecked (``fitness`` 0 when no pair was found).
    """
    target_cloud = point_cloud(target)
    if target_normals is None:
        target_cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=normal_max_nn))
    else:
        target_cloud.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(target_normals))
    registration = o3d.pipelines.registration
    result = registration.registration_icp(
        point_cloud(source),
        target_cloud,
        distance,
        T,
        registration.TransformationEstimationPointToPlane(registration.TukeyLoss(k=tukey_scale)),
        registration.ICPConvergenceCriteria(max_iteration=int(max_iterations)),
    )
    return np.asarray(result.transformation, dtype=np.float64), float(result.fitness), float(result.inlier_rmse)

"""PoseLib's relative-pose LO-RANSAC (``estimate_relative_pose``) and its non-linear refinement, on normalized
coordinates.

Inputs are validated float64 [N, 2] normalized coordinates with identity-K cameras (:data:`IDENTITY_CAMERA`), so
PoseLib's epipolar thresholds are in normalized units too; poses follow ``x_cam2 = R @ x_cam1 + t`` with unit
``t``. PoseLib's RNG is per call (its ``seed`` option): no process-wide state.
"""

from __future__ import annotations

import numpy as np
import poselib

from hdcore.geometry.epipolar import essential_from_pose, sampson_distances

__all__ = ["IDENTITY_CAMERA", "MIN_INLIERS", "REFINE_ITERATIONS", "REFINE_ROUNDS", "SUCCESS_PROBABILITY",
           "estimate_relative_pose", "refine_pose"]

# A pinhole camera with f = 1 and the principal point at 0: PoseLib then works on normalized coordinates.
IDENTITY_CAMERA = {"model": "PINHOLE", "width": 2, "height": 2, "params": [1.0, 1.0, 0.0, 0.0]}
MIN_INLIERS = 5  # a relative pose needs five matches (the five-point solver's minimal sample)
SUCCESS_PROBABILITY = 0.9999  # PoseLib's early-exit confidence (its own default)
REFINE_ROUNDS = 3  # Sampson refinements of an OpenCV pose, each on the re-selected consensus set
REFINE_ITERATIONS = 50  # Levenberg-Marquardt iterations of one refinement


def _sampson(x1: np.ndarray, x2: np.ndarray, E: np.ndarray) -> np.ndarray:
    return sampson_distances(x1, x2, E[None])[0]


def _msac_cost(x1: np.ndarray, x2: np.ndarray, essential: np.ndarray, threshold: float) -> float:
    return float(np.minimum(_sampson(x1, x2, essential), threshold**2).sum())


def refine_pose(
    x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray, inliers: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Non-linear polish of a pose on its consensus set (``poselib.refine_relative_pose`` on its inliers).

    For an OpenCV RANSAC / MAGSAC pose, its best minimal (five-point) sample, off by about a degree at half a pixel
    of noise; for a PoseLib pose found on a subset of the matches (``estimate_relative_pose(scored_rows=...)``),
    the pose of that subset. A Sampson refinement on the consensus set among all matches (robust Cauchy loss at
    the threshold) removes most of the difference. The refined pose is kept only if it lowers the MSAC cost
    ``sum(min(d_sampson, threshold^2))``.

    Args:
        x1, x2: float64 [N, 2] normalized coordinates.
        R, t: the pose to refine (float64 [3, 3], unit [3]).
        inliers: bool [N], its consensus set.
        threshold: Sampson-distance threshold in normalized units.

    Returns:
        ``(R, t)``, the input pose when no refinement lowered the cost.
    """
    best = _msac_cost(x1, x2, essential_from_pose(R, t), threshold)
    for _ in range(REFINE_ROUNDS):  # refine, re-select the consensus set, refine again
        pose = poselib.CameraPose()
        pose.R, pose.t = R, t
        refined, _ = poselib.refine_relative_pose(
            x1[inliers], x2[inliers], pose, IDENTITY_CAMERA, IDENTITY_CAMERA,
            {"loss_type": "CAUCHY", "loss_scale": threshold, "max_iterations": REFINE_ITERATIONS})
        R_new, t_new = np.asarray(refined.R, float), np.asarray(refined.t, float)
        if not np.all(np.isfinite(t_new)) or np.linalg.norm(t_new) == 0:
            break
        t_new = t_new / np.linalg.norm(t_new)
        essential = essential_from_pose(R_new, t_new)
        cost = _msac_cost(x1, x2, essential, threshold)
        if cost >= best:
            break
        R, t, best = R_new, t_new, cost
        inliers = _sampson(x1, x2, essential) < threshold**2
        if inliers.sum() < MIN_INLIERS:
            break
    return R, t


def estimate_relative_pose(
    x1: np.ndarray, x2: np.ndarray, threshold: float, *, iterations: int, progressive: bool = False, seed: int = 0,
    min_iterations: int | None = None, scored_rows: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | tuple[None, None, None]:
    """``poselib.estimate_relative_pose``: LO-RANSAC with non-linear refinement.

    With ``scored_rows`` = M < N, the search (sampling and scoring) runs on the first M rows only, and its pose is
    then refined on its consensus set among all N rows (:func:`refine_pose`). Each hypothesis costs time linear in
    the rows it is scored on, so this bounds the search's cost on large match sets (with PROSAC's order, most
    confident first, the early hypotheses come from the first rows anyway). The pipelines do not use it: on the
    synthetic test's repeated structures the top of the network's ranking can hold a coherent wrong motion that
    the full search outvotes (``benchmarks/essential_iterations.py --scored-rows``; ``docs/results/sfm.md``).

    Args:
        x1, x2: float64 [N, 2] normalized coordinates.
        threshold: PoseLib's ``max_epipolar_error`` in normalized units.
        iterations: hypotheses at most.
        progressive: PROSAC, sampling in the given row order (best matches first).
        seed: PoseLib's per-call RNG seed (0 is its default).
        min_iterations: hypotheses at least; None keeps PoseLib's default (1,000), which the pipelines use
            (``benchmarks/essential_iterations.py`` measures what fewer cost).
        scored_rows: rows the search runs on (>= :data:`MIN_INLIERS`); None: all.

    Returns:
        ``(R, t, inliers)`` (float64 [3, 3], unit float64 [3], bool [N]), or ``(None, None, None)`` with fewer
        than :data:`MIN_INLIERS` inliers.
    """
    if scored_rows is not None and scored_rows < MIN_INLIERS:
        raise ValueError(f"scored_rows must be >= {MIN_INLIERS}, got {scored_rows}")
    subset = scored_rows is not None and scored_rows < len(x1)
    rows = slice(0, scored_rows if subset else len(x1))
    options = {"max_epipolar_error": threshold, "max_iterations": iterations, "success_prob": SUCCESS_PROBABILITY,
               "progressive_sampling": progressive, "seed": seed,
               **({} if min_iterations is None else {"min_iterations": min_iterations})}
    pose, info = poselib.estimate_relative_pose(x1[rows], x2[rows], IDENTITY_CAMERA, IDENTITY_CAMERA, options, {})
    if info["num_inliers"] < MIN_INLIERS:
        return None, None, None
    R, t = np.asarray(pose.R, float), np.asarray(pose.t, float)
    t = t / np.linalg.norm(t)
    if not subset:
        return R, t, np.asarray(info["inliers"], dtype=bool)
    R, t = refine_pose(x1, x2, R, t, _sampson(x1, x2, essential_from_pose(R, t)) < threshold**2, threshold)
    return R, t, _sampson(x1, x2, essential_from_pose(R, t)) < threshold**2

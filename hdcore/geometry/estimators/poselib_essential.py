"""PoseLib's relative-pose LO-RANSAC (``estimate_relative_pose``) and its non-linear refinement, on normalized
coordinates.

Inputs are validated float64 [N, 2] normalized coordinates with identity-K cameras (:data:`IDENTITY_CAMERA`), so
PoseLib's epipolar thresholds are in normalized units too; poses follow ``x_cam2 = R @ x_cam1 + t`` with unit
``t``. PoseLib's RNG is per call (its ``seed`` option): no process-wide state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import poselib

from hdcore.geometry.epipolar import essential_from_pose, sampson_distances

__all__ = ["CONFIDENT_SEARCH_MAX_FRACTION", "CONFIDENT_SEARCH_MIN_ROWS", "IDENTITY_CAMERA", "MIN_INLIERS",
           "REFINE_ITERATIONS", "REFINE_ROUNDS", "SEARCH_SEED_STRIDE", "SUCCESS_PROBABILITY", "confident_rows",
           "estimate_relative_pose", "probability_searches", "refine_on_rows", "refine_pose", "spread_rows"]

# A pinhole camera with f = 1 and the principal point at 0: PoseLib then works on normalized coordinates.
IDENTITY_CAMERA = {"model": "PINHOLE", "width": 2, "height": 2, "params": [1.0, 1.0, 0.0, 0.0]}
MIN_INLIERS = 5  # a relative pose needs five matches (the five-point solver's minimal sample)
SUCCESS_PROBABILITY = 0.9999  # PoseLib's early-exit confidence (its own default)
REFINE_ROUNDS = 3  # Sampson refinements of an OpenCV pose, each on the re-selected consensus set
REFINE_ITERATIONS = 50  # Levenberg-Marquardt iterations of one refinement
SEARCH_SEED_STRIDE = 1000  # the k-th subset search of one call runs with PoseLib seed ``seed + k * stride``
# confident_rows: a search on the confident rows alone where they are at least this many (fewer leave the rare true
# match PROSAC needs to the full search) and at most this fraction of all rows (above it the full search's own
# stopping rule ends it early anyway). Measured on 122 padded SfM pairs and three sets of single pairs
# (docs/results/sfm.md, 2026-12-25 17:00): 16 rows lost validation AUC@10 0.536 -> 0.509, 32 only -> 0.529.
CONFIDENT_SEARCH_MIN_ROWS = 32
CONFIDENT_SEARCH_MAX_FRACTION = 0.5


def _sampson(x1: np.ndarray, x2: np.ndarray, E: np.ndarray) -> np.ndarray:
    return sampson_distances(x1, x2, E[None])[0]


def _msac_cost(distances: np.ndarray, threshold: float) -> float:
    """``sum(min(d_sampson, threshold^2))`` of the rows' Sampson distances (computed once by the caller, who also
    selects the consensus set from them)."""
    return float(np.minimum(distances, threshold**2).sum())


def _refine_once(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray,
                 threshold: float) -> tuple[np.ndarray, np.ndarray] | None:
    """One Levenberg-Marquardt Sampson refinement (Cauchy loss at ``threshold``) on the given rows; None where
    it degenerates (a non-finite or zero translation)."""
    pose = poselib.CameraPose()
    pose.R, pose.t = R, t
    refined, _ = poselib.refine_relative_pose(
        x1, x2, pose, IDENTITY_CAMERA, IDENTITY_CAMERA,
        {"loss_type": "CAUCHY", "loss_scale": threshold, "max_iterations": REFINE_ITERATIONS})
    R_new, t_new = np.array(refined.R, float), np.array(refined.t, float)
    if not np.all(np.isfinite(R_new)) or not np.all(np.isfinite(t_new)) or np.linalg.norm(t_new) == 0:
        return None
    return R_new, t_new / np.linalg.norm(t_new)


def refine_on_rows(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray, rows: np.ndarray,
                   threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """A final Sampson refinement of a pose on chosen rows only, e.g. the consensus matches a network is
    confident about (``hdcore.pipelines.essential.estimate_matches(refine_probability=...)``).

    Unlike :func:`refine_pose` there is no MSAC guard: the cost over all rows is what the search already
    minimised, and this refinement deliberately trades it for the fit to the chosen rows.

    Args:
        x1, x2: float64 [N, 2] normalized coordinates.
        R, t: the pose to refine (float64 [3, 3], unit [3]).
        rows: int64 [M] (M >= 5) or bool [N], the rows the refinement fits.
        threshold: Sampson-distance threshold in normalized units (the Cauchy loss scale).

    Returns:
        ``(R, t)`` with unit ``t``; the input pose where the refinement degenerates or fewer than 5 rows are given.
    """
    x1, x2 = x1[rows], x2[rows]
    if len(x1) < MIN_INLIERS:
        return R, t
    refined = _refine_once(x1, x2, R, t, threshold)
    return (R, t) if refined is None else refined


def refine_pose(
    x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray, inliers: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Non-linear polish of a pose on its consensus set (``poselib.refine_relative_pose`` on its inliers).

    For an OpenCV RANSAC / MAGSAC pose, its best minimal (five-point) sample, off by about a degree at half a pixel
    of noise; for a PoseLib pose found on a subset of the matches (``estimate_relative_pose(searches=...)``),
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
    best = _msac_cost(_sampson(x1, x2, essential_from_pose(R, t)), threshold)
    for _ in range(REFINE_ROUNDS):  # refine, re-select the consensus set, refine again
        refined = _refine_once(x1[inliers], x2[inliers], R, t, threshold)
        if refined is None:
            break
        R_new, t_new = refined
        distances = _sampson(x1, x2, essential_from_pose(R_new, t_new))
        cost = _msac_cost(distances, threshold)
        if cost >= best:
            break
        R, t, best = R_new, t_new, cost
        inliers = distances < threshold**2
        if inliers.sum() < MIN_INLIERS:
            break
    return R, t


def spread_rows(n: int, count: int, offset: float = 0.0, subsets: int = 1) -> np.ndarray:
    """``count`` row indices spread evenly over ``range(n)``, increasing (so a ranking's order is kept).

    Row ``round((j + offset) * step)`` for ``j < count``, ``step = (n - 1) / (count - 1 + (subsets - 1) / subsets)``:
    with ``subsets`` = S and offsets ``k / S`` (k < S) the S sets interleave (disjoint while ``S * count <= n``)
    and together span the first to the last row. Every part of a ranking is represented in proportion, unlike its
    first ``count`` rows.

    Args:
        n: rows to choose from (>= count).
        count: rows chosen (>= 1).
        offset: in [0, 1), this set's shift in units of the step.
        subsets: how many interleaved sets the step is made for (>= 1).

    Returns:
        int64 [count'] distinct indices in [0, n), count' <= count (equal unless rounding merges two).
    """
    if not 1 <= count <= n:
        raise ValueError(f"count must be in [1, n = {n}], got {count}")
    if subsets < 1 or not 0.0 <= offset < 1.0:
        raise ValueError(f"need subsets >= 1 and offset in [0, 1), got {subsets} and {offset}")
    denominator = count - 1 + (subsets - 1) / subsets
    step = (n - 1) / denominator if denominator > 0 else 0.0
    return np.unique(np.rint((np.arange(count) + offset) * step).astype(np.int64).clip(0, n - 1))


def probability_searches(probability: np.ndarray, expected_inliers: int, subsets: int = 2) -> list[np.ndarray] | None:
    """Interleaved row subsets for ``estimate_relative_pose(searches=...)``, each expected to hold about
    ``expected_inliers`` inliers by the probabilities; None where they would not be smaller than all rows.

    Each subset takes ``M = max(E, ceil(N * E / sum(p)))`` rows spread evenly over the ranking
    (:func:`spread_rows`, offsets ``k / subsets``), so that it holds about E = ``expected_inliers`` inliers if the
    probabilities are calibrated. With fewer expected inliers than ``subsets * E`` (``subsets * M > N``) the one
    full search is returned as None: a low inlier ratio wants every row, a high one wastes time scoring them all.

    Args:
        probability: float [N] inlier probabilities in [0, 1], in the order of the rows searched (PROSAC's:
            decreasing).
        expected_inliers: E >= :data:`MIN_INLIERS`.
        subsets: how many interleaved subsets (>= 1).

    Returns:
        ``subsets`` int64 arrays of increasing row indices, or None (search all rows once).
    """
    if expected_inliers < MIN_INLIERS:
        raise ValueError(f"expected_inliers must be >= {MIN_INLIERS}, got {expected_inliers}")
    if subsets < 1:
        raise ValueError(f"subsets must be >= 1, got {subsets}")
    n, mass = len(probability), float(np.sum(probability))
    if mass <= 0 or subsets * expected_inliers > n:
        return None
    count = max(expected_inliers, int(np.ceil(n * expected_inliers / mass)))
    if subsets * count > n:
        return None
    return [spread_rows(n, count, k / subsets, subsets) for k in range(subsets)]


def confident_rows(probability: np.ndarray, confident: float) -> np.ndarray | None:
    """The rows for one search on the confident matches alone, for ``estimate_relative_pose(searches=[rows])``;
    None where the full search should run.

    PoseLib stops a search by the inlier ratio of its best model over all N rows. Where the network is confident
    about a few hundred rows among many doubtful ones (an SfM pair seen from far apart, padded with wrong matches),
    that ratio is low and the full search runs to its hypothesis cap, though PROSAC found the pose among the
    confident rows early. Among the confident rows alone the ratio is high, so a search on them stops after its
    minimum; the caller then scores the pose on all N rows and refines it on its consensus among them. (PROSAC's own
    stopping rule, Chum & Matas 2005, counts the inliers of the top-ranked rows for the same reason; PoseLib has
    none.)

    Args:
        probability: float [N] in [0, 1], decreasing (PROSAC's order of the rows searched).
        confident: the probability at or above which a row is confident (the pipelines' 0.5).

    Returns:
        int64 [M], the leading M rows with ``probability >= confident``, where
        :data:`CONFIDENT_SEARCH_MIN_ROWS` <= M <= :data:`CONFIDENT_SEARCH_MAX_FRACTION` * N; else None.
    """
    if len(probability) > 1 and np.any(np.diff(probability) > 0):
        raise ValueError("probability must be in decreasing order (PROSAC's ranking)")
    count = int(np.count_nonzero(probability >= confident))
    if count < CONFIDENT_SEARCH_MIN_ROWS or count > CONFIDENT_SEARCH_MAX_FRACTION * len(probability):
        return None
    return np.arange(count, dtype=np.int64)


def _search(x1: np.ndarray, x2: np.ndarray, threshold: float, options: dict):
    pose, info = poselib.estimate_relative_pose(x1, x2, IDENTITY_CAMERA, IDENTITY_CAMERA, options, {})
    if info["num_inliers"] < MIN_INLIERS:
        return None, None, None
    t = np.asarray(pose.t, float)
    return np.asarray(pose.R, float), t / np.linalg.norm(t), np.asarray(info["inliers"], dtype=bool)


def estimate_relative_pose(
    x1: np.ndarray, x2: np.ndarray, threshold: float, *, iterations: int, progressive: bool = False, seed: int = 0,
    min_iterations: int | None = None, searches: Sequence[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | tuple[None, None, None]:
    """``poselib.estimate_relative_pose``: LO-RANSAC with non-linear refinement.

    With ``searches`` (row subsets), one search (sampling and scoring) runs on each subset alone, with seed
    ``seed + k * SEARCH_SEED_STRIDE`` for the k-th; the pose of lowest MSAC cost over all N rows is refined on its
    consensus set among them (:func:`refine_pose`) and returned. A hypothesis costs time
    linear in the rows it is scored on, so this bounds the search's cost on large match sets. Where the subsets
    come from matters (``benchmarks/essential_iterations.py``; ``docs/results/sfm.md``): the first rows of a
    ranking can hold a coherent wrong motion that the full search outvotes, which rows spread over the ranking
    (:func:`spread_rows`) do not; and on near-degenerate scenes two motions can explain all but one or two
    matches, so one subset's search can pick the wrong one where the full search does not: two interleaved
    subsets, compared on every row, keep the full search's choice.

    Args:
        x1, x2: float64 [N, 2] normalized coordinates.
        threshold: PoseLib's ``max_epipolar_error`` in normalized units.
        iterations: hypotheses at most (per search).
        progressive: PROSAC, sampling in the given row order (best matches first; a subset keeps the order of its
            indices).
        seed: PoseLib's per-call RNG seed (0 is its default).
        min_iterations: hypotheses at least; None keeps PoseLib's default (1,000), which the pipelines use
            (``benchmarks/essential_iterations.py`` measures what fewer cost).
        searches: None (one search on all rows), or int arrays of row indices in [0, N), each with at least
            :data:`MIN_INLIERS` rows.

    Returns:
        ``(R, t, inliers)`` (float64 [3, 3], unit float64 [3], bool [N]), or ``(None, None, None)`` with fewer
        than :data:`MIN_INLIERS` inliers.
    """
    options = {"max_epipolar_error": threshold, "max_iterations": iterations, "success_prob": SUCCESS_PROBABILITY,
               "progressive_sampling": progressive, "seed": seed,
               **({} if min_iterations is None else {"min_iterations": min_iterations})}
    if searches is None:
        return _search(x1, x2, threshold, options)
    subsets = []
    for k, rows in enumerate(searches):
        rows = np.asarray(rows)
        if rows.ndim != 1 or rows.dtype.kind not in "iu" or len(rows) < MIN_INLIERS or (
                len(rows) and (rows.min() < 0 or rows.max() >= len(x1))):
            raise ValueError(f"searches[{k}] must be >= {MIN_INLIERS} integer row indices in [0, {len(x1)}), "
                             f"got {rows.dtype} {rows.shape}")
        subsets.append(rows)
    best = None
    for k, rows in enumerate(subsets):
        R, t, _ = _search(x1[rows], x2[rows], threshold, {**options, "seed": seed + k * SEARCH_SEED_STRIDE})
        if R is None:
            continue
        distances = _sampson(x1, x2, essential_from_pose(R, t))
        cost = _msac_cost(distances, threshold)
        if best is None or cost < best[0]:
            best = (cost, R, t, distances)
    if best is None:
        return None, None, None
    # Only the winner is refined: the MSAC cost over all rows already tells two motions apart before the polish
    # (on the 68 validation and test pairs with subsets, refining both and choosing after moves no error by 0.1 deg).
    _, R, t, distances = best
    R, t = refine_pose(x1, x2, R, t, distances < threshold**2, threshold)
    inliers = _sampson(x1, x2, essential_from_pose(R, t)) < threshold**2
    if inliers.sum() < MIN_INLIERS:
        return None, None, None
    return R, t, inliers

"""OpenCV's essential-matrix RANSAC / MAGSAC (``cv2.findEssentialMat``) on normalized coordinates.

Inputs are validated float64 [N, 2] normalized coordinates ``u = K^-1 [x, y, 1]^T`` (identity camera matrix here),
row i of ``x1`` matching row i of ``x2``; ``E`` satisfies ``u2^T E u1 = 0``. OpenCV draws its samples from its
own global RNG (``cv2.setRNGSeed``), which nothing here reseeds.
"""

from __future__ import annotations

import cv2
import numpy as np

from hdcore.geometry.epipolar import sampson_distances

__all__ = ["OPENCV_ATTEMPTS", "find_essential"]

# OpenCV 5.1's classic RANSAC five-point solver asserts (solvePoly) on some samples, and on every call for pure
# sideways stereo motion: calls of cv2.findEssentialMat before falling back to the same RANSAC in OpenCV's USAC.
OPENCV_ATTEMPTS = 3


def find_essential(
    x1: np.ndarray, x2: np.ndarray, method: int, threshold: float, *, confidence: float, iterations: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``cv2.findEssentialMat`` with ``method`` (``cv2.RANSAC`` or ``cv2.USAC_MAGSAC``), the best of its solutions.

    Args:
        x1, x2: float64 [N, 2] normalized coordinates.
        method: OpenCV's robust method flag.
        threshold: Sampson-distance threshold in normalized units (> 0).
        confidence: OpenCV's early-exit confidence in (0, 1).
        iterations: hypotheses at most.

    Returns:
        ``(E, inliers)``: float64 [3, 3] and bool [N] (its consensus set), or ``(None, None)`` when OpenCV
        found nothing. When OpenCV stacks several solutions, the one with the largest Sampson consensus.
    """
    E = mask = None
    for attempt_method in [method] * OPENCV_ATTEMPTS + ([cv2.USAC_DEFAULT] if method == cv2.RANSAC else []):
        try:
            E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), method=attempt_method, prob=confidence,
                                           threshold=threshold, maxIters=iterations)
            break
        except cv2.error:
            continue
    if E is None or E.size == 0 or mask is None:
        return None, None
    # OpenCV stacks several solutions [3k, 3] when its minimal solver returns more than one: keep the one with
    # the largest Sampson consensus.
    candidates = E.reshape(-1, 3, 3)
    scores = [np.sum(sampson_distances(x1, x2, c[None])[0] < threshold**2) for c in candidates]
    best = candidates[int(np.argmax(scores))]
    inliers = sampson_distances(x1, x2, best[None])[0] < threshold**2 if len(candidates) > 1 else mask.ravel().astype(bool)
    return best, inliers

"""SIFT keypoints and nearest-neighbour descriptor matching, with or without Lowe's ratio test (OpenCV).

The putative matches of the seed paper's Sec. 4.3 / Table 4 setting (Yi et al. 2018): up to ``max_features``
SIFT keypoints per image, each keypoint of image 1 matched to its nearest neighbour in image 2 by L2 descriptor
distance. The named regimes (:data:`MATCHERS`, :func:`matcher_options`):

- ``"ratio"``: kept when ``d1 / d2 < ratio`` (first over second nearest neighbour), the classical filter;
- ``"nn"``: every nearest neighbour, no ratio test (the paper's regime: the network does the filtering);
- ``"mutual_nn"``: nearest neighbours that are also the nearest neighbour from image 2 back to image 1;
- ``"mutual_ratio"``: both checks;
- ``"top2"``: the two nearest neighbours of every keypoint (more recall, lower inlier ratio).

Every match carries its descriptor distance, its ratio and whether it is mutual, whatever the regime, and the
change of its two keypoints' SIFT orientation and scale, so a network can take them as features.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from hdcore.tasks import MATCHERS

__all__ = [
    "DEFAULT_CONTRAST_THRESHOLD",
    "MATCHERS",
    "ImageMatches",
    "Keypoints",
    "detect_sift",
    "keypoint_changes",
    "match_descriptors",
    "match_sift",
    "matcher_options",
]

DEFAULT_MAX_FEATURES = 2000  # keypoints per image (Yi et al. 2018 and OANet use 2,000 on YFCC100M)
DEFAULT_RATIO = 0.8  # Lowe's ratio test threshold
DEFAULT_CONTRAST_THRESHOLD = 0.04  # OpenCV's SIFT default (Lowe's 0.03 on a [0, 1] image, over 3 scales)
NO_RATIO_TEST = 2.0  # any ratio above 1 disables the test (d1 <= d2 always)


def matcher_options(matcher: str, ratio: float = DEFAULT_RATIO) -> dict:
    """The ``match_sift`` keywords (``ratio``, ``mutual``, ``neighbours``) of a named matching regime.

    Args:
        matcher: one of :data:`MATCHERS`.
        ratio: Lowe's threshold in (0, 1], used by ``"ratio"`` and ``"mutual_ratio"`` only.

    Raises:
        ValueError: naming ``matcher`` or ``ratio``.
    """
    if matcher not in MATCHERS:
        raise ValueError(f"matcher must be one of {list(MATCHERS)}, got {matcher!r}")
    if not 0 < ratio <= 1:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    uses_ratio = matcher in ("ratio", "mutual_ratio")
    return {"ratio": ratio if uses_ratio else NO_RATIO_TEST, "mutual": matcher.startswith("mutual"),
            "neighbours": 2 if matcher == "top2" else 1}


@dataclass(frozen=True)
class Keypoints:
    """SIFT keypoints of one image.

    Attributes:
        points: float64 [M, 2] pixel coordinates (x right, y down, origin at the top-left pixel's centre).
        descriptors: float32 [M, 128] SIFT descriptors.
        angles: float64 [M] SIFT orientation in radians, [0, 2 pi) (OpenCV's ``KeyPoint.angle``, in image
            coordinates), or None.
        sizes: float64 [M] SIFT support diameter in pixels (``KeyPoint.size``), or None.
    """

    points: np.ndarray
    descriptors: np.ndarray
    angles: np.ndarray | None = None
    sizes: np.ndarray | None = None


@dataclass(frozen=True)
class ImageMatches:
    """Putative matches between two images; row i of every array is one match.

    Attributes:
        points1: float64 [N, 2] pixel coordinates in image 1.
        points2: float64 [N, 2] pixel coordinates in image 2.
        index1: int64 [N] keypoint index in image 1.
        index2: int64 [N] keypoint index in image 2.
        distances: float32 [N] L2 descriptor distance of the match (SIFT descriptors have norm ~512; RootSIFT
            ones norm 1).
        ratios: float32 [N] nearest over second-nearest distance of keypoint ``index1`` (1.0 when image 2 has one
            keypoint); the same value on both rows of a ``top2`` keypoint.
        mutual: bool [N] whether keypoint ``index1`` is also the nearest neighbour of ``index2`` (None when not
            computed).
        rotations: float32 [N] orientation of keypoint 2 minus that of keypoint 1, radians wrapped to [-pi, pi)
            (:func:`keypoint_changes`), or None.
        log_scales: float32 [N] ``log(size2 / size1)`` of the two keypoints, or None.
    """

    points1: np.ndarray
    points2: np.ndarray
    index1: np.ndarray
    index2: np.ndarray
    distances: np.ndarray
    ratios: np.ndarray
    mutual: np.ndarray | None = None
    rotations: np.ndarray | None = None
    log_scales: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points1)


def _as_gray(image, name: str) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = cv2.cvtColor(array, cv2.COLOR_BGR2GRAY if array.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if array.ndim != 2:
        raise ValueError(f"{name} must be an image [H, W] or [H, W, 3|4], got shape {list(np.shape(image))}")
    if array.shape[0] < 16 or array.shape[1] < 16:
        raise ValueError(f"{name} must be at least 16 x 16 pixels, got {array.shape[1]} x {array.shape[0]}")
    if array.dtype != np.uint8:
        if not np.issubdtype(array.dtype, np.number) or not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be a finite numeric image")
        # Float images are taken as [0, 1] when they fit, as 0-255 otherwise.
        scale = 255.0 if array.max() <= 1.0 else 1.0
        array = np.clip(array.astype(np.float64) * scale, 0, 255).astype(np.uint8)
    return array


def detect_sift(
    image,
    max_features: int = DEFAULT_MAX_FEATURES,
    *,
    name: str = "image",
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> Keypoints:
    """Detects up to ``max_features`` SIFT keypoints (the strongest by response) and their descriptors.

    Args:
        image: uint8 (or float in [0, 1]) image [H, W] gray or [H, W, 3] BGR.
        max_features: keypoint budget, >= 1.
        name: argument name used in error messages.
        contrast_threshold: OpenCV's DoG contrast threshold (> 0); lower values find more, weaker keypoints
            on low-texture images.
        rootsift: RootSIFT descriptors (Arandjelovic & Zisserman 2012: L1-normalize, then square root), whose
            L2 distance is the Hellinger distance of the original histograms.

    Returns:
        Keypoints with ``points`` [M, 2] float64 pixels and ``descriptors`` [M, 128] float32, M <= max_features.
    """
    if int(max_features) != max_features or max_features < 1:
        raise ValueError(f"max_features must be a positive integer, got {max_features}")
    if not contrast_threshold > 0:
        raise ValueError(f"contrast_threshold must be > 0, got {contrast_threshold}")
    gray = _as_gray(image, name)
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=float(contrast_threshold))
    keypoints, descriptors = sift.detectAndCompute(gray, None)
    if descriptors is None or len(keypoints) == 0:
        return Keypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), np.zeros(0))
    # nfeatures keeps the strongest but can return a few more on ties; trim to the budget deterministically.
    order = np.argsort([-kp.response for kp in keypoints], kind="stable")[: int(max_features)]
    points = np.array([keypoints[i].pt for i in order], dtype=np.float64)
    angles = np.deg2rad(np.array([keypoints[i].angle for i in order], dtype=np.float64)) % (2 * np.pi)
    sizes = np.array([keypoints[i].size for i in order], dtype=np.float64)
    descriptors = descriptors[order].astype(np.float32)
    if rootsift:
        descriptors = np.sqrt(descriptors / np.maximum(descriptors.sum(axis=1, keepdims=True), 1e-12))
    return Keypoints(points, descriptors, angles, sizes)


def keypoint_changes(angles1, sizes1, angles2, sizes2) -> tuple[np.ndarray, np.ndarray]:
    """How the SIFT frame changes along each match: ``(rotations, log_scales)``.

    Args:
        angles1, angles2: float [N] keypoint orientations in radians (any range) of the matched keypoints of
            images 1 and 2.
        sizes1, sizes2: float [N] keypoint diameters in pixels (> 0).

    Returns:
        ``rotations`` float32 [N] = ``angle2 - angle1`` wrapped to [-pi, pi): the angle of the rotation in image
        coordinates (x right, y down; so clockwise on screen) that turns keypoint 1's frame into keypoint 2's,
        and ``log_scales`` float32 [N] = ``log(size2 / size1)``. Both change sign when the images are swapped. Across the true matches of a
        rigid scene they vary smoothly (with the in-plane rotation and the depth ratio), across wrong ones at
        random, which is the cue a network can take from them.
    """
    angles1, angles2 = np.asarray(angles1, np.float64), np.asarray(angles2, np.float64)
    sizes1, sizes2 = np.asarray(sizes1, np.float64), np.asarray(sizes2, np.float64)
    rotations = (angles2 - angles1 + np.pi) % (2 * np.pi) - np.pi
    log_scales = np.log(np.maximum(sizes2, 1e-6) / np.maximum(sizes1, 1e-6))
    return rotations.astype(np.float32), log_scales.astype(np.float32)


def _match(d1: np.ndarray, d2: np.ndarray, ratio: float, mutual: bool, neighbours: int):
    """Brute-force matching; (index1, index2, distances, ratios, mutual flags), each [N]."""
    # Exact brute-force L2 as one matrix product (torch.cdist + topk): the same neighbours as cv2.BFMatcher's
    # knnMatch, ~6x faster on one core for 2,000 x 2,000 SIFT descriptors.
    distance_matrix = torch.cdist(torch.from_numpy(d1)[None], torch.from_numpy(d2)[None])[0]
    k = min(2, len(d2))
    nearest, found = distance_matrix.topk(k, dim=1, largest=False)
    nearest, found = nearest.numpy().astype(np.float32), found.numpy().astype(np.int64)
    if k == 2:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(nearest[:, 1] > 0, nearest[:, 0] / nearest[:, 1], 1.0).astype(np.float32)
    else:
        ratios = np.ones(len(d1), dtype=np.float32)  # no second neighbour: the test cannot vouch for the match
    best_back = distance_matrix.argmin(dim=0).numpy().astype(np.int64)
    rows = np.arange(len(d1), dtype=np.int64)
    keep = ratios < ratio if ratio <= 1.0 else np.ones(len(d1), dtype=bool)
    columns = range(min(int(neighbours), k))
    index1 = np.concatenate([rows for _ in columns])
    index2 = np.concatenate([found[:, c] for c in columns])
    distances = np.concatenate([nearest[:, c] for c in columns])
    is_mutual = best_back[index2] == index1
    keep = np.tile(keep, len(columns)) & (is_mutual if mutual else True)
    # Keypoint order (strongest first), the first neighbour before the second.
    order = np.argsort(index1[keep], kind="stable")
    pick = np.flatnonzero(keep)[order]
    return index1[pick], index2[pick], distances[pick], np.tile(ratios, len(columns))[pick], is_mutual[pick]


def _check_descriptors(descriptors1, descriptors2, ratio: float, neighbours: int):
    if not 0 < ratio:
        raise ValueError(f"ratio must be > 0, got {ratio}")
    if neighbours not in (1, 2):
        raise ValueError(f"neighbours must be 1 or 2, got {neighbours}")
    d1 = np.asarray(descriptors1, dtype=np.float32)
    d2 = np.asarray(descriptors2, dtype=np.float32)
    if d1.ndim != 2 or d2.ndim != 2 or d1.shape[1] != d2.shape[1]:
        raise ValueError(f"descriptors must be [M, C] with equal C, got {list(d1.shape)} and {list(d2.shape)}")
    return d1, d2


def match_descriptors(
    descriptors1, descriptors2, *, ratio: float = DEFAULT_RATIO, mutual: bool = False, neighbours: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-neighbour matching from set 1 to set 2 with the ratio test and an optional mutual check.

    Args:
        descriptors1: float32 [M1, C].
        descriptors2: float32 [M2, C].
        ratio: keep matches with ``d_nn / d_second < ratio``; values above 1.0 disable the test.
        mutual: also require that the match is the nearest neighbour from 2 back to 1.
        neighbours: 1, or 2 for the two nearest neighbours of each descriptor of set 1 (the ratio test, when on,
            then keeps or drops both).

    Returns:
        ``(index1, index2, distances, ratios)``: int64 [N], int64 [N], float32 [N], float32 [N], in the order of
        ``index1``.
    """
    d1, d2 = _check_descriptors(descriptors1, descriptors2, ratio, neighbours)
    if len(d1) == 0 or len(d2) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32)
    return _match(d1, d2, ratio, mutual, neighbours)[:4]


def match_sift(
    image1,
    image2,
    max_features: int = DEFAULT_MAX_FEATURES,
    *,
    ratio: float = DEFAULT_RATIO,
    mutual: bool = False,
    neighbours: int = 1,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> ImageMatches:
    """SIFT on both images, then nearest-neighbour matching with the ratio test (and optional mutual check).

    Args:
        image1, image2: uint8 images [H, W] gray or [H, W, 3] BGR (sizes may differ).
        max_features: keypoints per image.
        ratio: Lowe's ratio threshold (0.8 default); above 1 disables the test (``matcher_options``).
        mutual: keep only mutual nearest neighbours.
        neighbours: 1, or 2 for the two nearest neighbours per keypoint of image 1.
        contrast_threshold, rootsift: as in ``detect_sift``.

    Returns:
        ImageMatches in image-1 keypoint order (strongest keypoints first), ``mutual``, ``rotations`` and
        ``log_scales`` filled in.
    """
    options = {"contrast_threshold": contrast_threshold, "rootsift": rootsift}
    keypoints1 = detect_sift(image1, max_features, name="image1", **options)
    keypoints2 = detect_sift(image2, max_features, name="image2", **options)
    d1, d2 = _check_descriptors(keypoints1.descriptors, keypoints2.descriptors, ratio, neighbours)
    if len(d1) == 0 or len(d2) == 0:
        empty = np.zeros(0, np.int64)
        return ImageMatches(np.zeros((0, 2)), np.zeros((0, 2)), empty, empty, np.zeros(0, np.float32),
                            np.zeros(0, np.float32), np.zeros(0, bool), np.zeros(0, np.float32),
                            np.zeros(0, np.float32))
    index1, index2, distances, ratios, is_mutual = _match(d1, d2, ratio, mutual, neighbours)
    rotations, log_scales = keypoint_changes(keypoints1.angles[index1], keypoints1.sizes[index1],
                                             keypoints2.angles[index2], keypoints2.sizes[index2])
    return ImageMatches(
        points1=keypoints1.points[index1].reshape(-1, 2),
        points2=keypoints2.points[index2].reshape(-1, 2),
        index1=index1,
        index2=index2,
        distances=distances,
        ratios=ratios,
        mutual=is_mutual,
        rotations=rotations,
        log_scales=log_scales,
    )

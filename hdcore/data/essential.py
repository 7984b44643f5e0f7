"""Essential-matrix training data: SIFT matches of seeded calibrated image pairs with ground-truth labels.

The substitute for YFCC100M in the seed paper's Sec. 4.3 (no download is possible). Each pair is rendered by
``hdcore.data.image_pairs.render_pair`` from a procedural scene ray cast with ``open3d.t.geometry.RaycastingScene``:

- scenes (``hdcore.data.scene_kinds``): ``landmark``, ``street``, ``indoor`` and ``objects``, mostly outdoor;
- texture (``hdcore.data.textures``): 3D solid band-limited noise, view-consistent, with per-material patterns;
- what makes real matches wrong, so that ratio-test inlier ratios spread like YFCC's (here ~10-95 %, median
  ~55 %): repeated structure (buildings, towers, cars, furniture instanced from a few designs share their
  texture in the object frame; many facades and tile walls repeat one module exactly), objects seen in one
  view only (people, cars, bags) and objects that moved between the views, per-view changes of the
  surfaces' fine texture (weathering, wet / dry), of the illumination (time of day, lamps) and of the clouds;
- shading (``hdcore.data.shading``) and the camera response (``hdcore.data.noise``): exposure, white balance,
  gamma, vignetting, blur, Gaussian noise and JPEG compression;
- cameras (``hdcore.data.cameras``): pinhole, width 480-800 px (aspect 4:3, 3:2 or 16:9), horizontal field of view
  35-80 degrees, the principal point near the centre; the two cameras of a pair differ in K unless they are one
  video camera;
- ``hard=True`` (``render_pair``, ``--hard-fraction``) widens all of this toward what makes real pairs hard: the
  second camera rolled by up to 60 degrees and turned by up to 15, baselines up to 1.8x longer, fields of view
  30-95 degrees, exposure changes of up to 2x, more blur (some of it motion blur), contrast reduced down to
  35 % (low texture) and JPEG quality 30-90. Its draws come from a generator of their own, so the default
  pairs of a seed are unchanged.
- ``wide=True`` (``render_pair``, ``--wide-fraction``) orbits the second camera 35-180 degrees of azimuth around
  the centre of a landmark or objects scene: the loop closures of an orbiting sequence (``benchmarks/sfm.py``),
  80-180 degrees apart, which nets trained on the default pairs (relative rotations under about 55 degrees) score
  near zero (``docs/results/sfm.md``, 2026-12-25 13:00).

``make_match_pair`` runs SIFT + a matcher (the ratio test by default; ``hdcore.geometry.matching.MATCHERS``),
normalizes the points and labels ground-truth inliers by the squared symmetric epipolar distance < 1e-4 (seed
paper, Eq. 3; ``hdcore.data.labels``). ``hdconv data essential --split train|test --pairs N --out DIR`` writes
``DIR/<split>.npz`` (``hdcore.data.essential_io``); train and test draw from disjoint seed streams and different
texture volumes, so test scenes are unseen.

Pose convention (``../shared/DESIGN.md``): ``x_cam2 = R @ x_cam1 + t``, ``E = [t]_x R``, ``t`` of unit norm. World
frame: z up, metres. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hdcore.data.image_pairs import RenderedPair, render_pair
from hdcore.data.labels import epipolar_labels, reprojection_error
from hdcore.data.textures import DEFAULT_BASE_SEED
from hdcore.geometry.matching import (
    DEFAULT_CONTRAST_THRESHOLD,
    DEFAULT_MAX_FEATURES,
    DEFAULT_RATIO,
    match_sift,
    matcher_options,
)

__all__ = [
    "MIN_GT_INLIERS",
    "MIN_MATCHES",
    "REAL_ROOT",
    "SPLITS",
    "REGIMES",
    "EssentialPair",
    "generate_pairs",
    "load_real_pairs",
    "make_match_pair",
    "regime_view",
    "save_example_figure",
    "summarize",
]


logger = logging.getLogger(__name__)

SPLITS = {"train": 0, "test": 1}  # split -> index of its seed stream and texture volume
# The match subsets of nearest-neighbour data (regime_view): all stored, the ratio test, the mutual ones.
REGIMES = ("ratio", "nn", "mutual_nn")


MIN_MATCHES = 50  # a pair with fewer ratio-test matches is re-drawn
MIN_GT_INLIERS = 15  # ... or with fewer ground-truth inliers (no pose could be learned from it)


REAL_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


@dataclass(frozen=True)
class EssentialPair:
    """Putative matches of one calibrated image pair with ground truth; row i of each [N, ...] array is a match.

    Attributes:
        name: pair id (``train_00012``, or the real pair's folder name).
        kind: scene kind or dataset group.
        points1, points2: float64 [N, 2] pixel coordinates (raw, possibly distorted images).
        x1, x2: float64 [N, 2] normalized coordinates (undistorted, ``K^-1`` applied).
        labels: bool [N], ground-truth inlier: squared symmetric epipolar distance < 1e-4.
        epipolar_distance: float64 [N] that distance under ``E = [t]_x R``.
        K1, K2: float64 [3, 3] intrinsics; dist1, dist2: OpenCV distortion coefficients or None.
        R, t: ground-truth relative pose, ``x_cam2 = R @ x_cam1 + t``, ``t`` unit norm.
        image_size1, image_size2: ``(width, height)`` in pixels.
        ratios: float32 [N] ratio-test values, or None.
        distances: float32 [N] SIFT descriptor distances, or None (files written before they were stored).
        mutual: bool [N] whether the match is a mutual nearest neighbour, or None (likewise).
        rotations: float32 [N] SIFT orientation change along the match (radians in [-pi, pi)), or None (files
            written before it was stored); ``log_scales``: float32 [N] log SIFT size ratio, likewise
            (``hdcore.geometry.matching.keypoint_changes``).
        reprojection_error: float32 [N] pixel distance of points2 from the true image of points1 (rendered depth;
            inf where point 1 is on the sky or occluded in view 2), or None for real pairs.
        image1, image2: uint8 BGR images when kept (real pairs, figures), else None.
        seed: seed that reproduces a synthetic pair with ``render_pair``; gt_suspect: the real pair's flag.
    """

    name: str
    kind: str
    points1: np.ndarray
    points2: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    labels: np.ndarray
    epipolar_distance: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size1: tuple[int, int]
    image_size2: tuple[int, int]
    dist1: np.ndarray | None = None
    dist2: np.ndarray | None = None
    ratios: np.ndarray | None = None
    reprojection_error: np.ndarray | None = None
    image1: np.ndarray | None = None
    image2: np.ndarray | None = None
    seed: int | None = None
    gt_suspect: bool = False
    distances: np.ndarray | None = None
    mutual: np.ndarray | None = None
    rotations: np.ndarray | None = None
    log_scales: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.x1)

    @property
    def inlier_ratio(self) -> float:
        """Fraction of matches labelled inlier (0 for no matches)."""
        return float(self.labels.mean()) if len(self.labels) else 0.0


def _match(image1, image2, max_features, ratio, mutual, matcher, contrast_threshold, rootsift):
    """SIFT matches of two images: the named ``matcher`` regime, else the ratio test at ``ratio`` (mutual if asked)."""
    options = matcher_options(matcher, ratio) if matcher else {"ratio": ratio, "mutual": mutual}
    return match_sift(image1, image2, max_features, contrast_threshold=contrast_threshold, rootsift=rootsift,
                      **options)


def make_match_pair(
    rendered: RenderedPair,
    *,
    name: str | None = None,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    mutual: bool = False,
    keep_images: bool = False,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> EssentialPair:
    """SIFT matches of a rendered pair, normalized and labelled by the epipolar ground truth.

    Args:
        rendered: output of ``render_pair``.
        name: pair id (default ``seed_<seed>``).
        max_features: SIFT keypoints per image.
        ratio: Lowe's ratio threshold.
        mutual: keep only mutual nearest neighbours.
        keep_images: store the images in the result (for figures).
        matcher: a named regime of ``hdcore.geometry.matching.MATCHERS`` (overrides ``mutual``; ``ratio`` is
            its threshold); None: the ratio test at ``ratio``.
        contrast_threshold: SIFT's contrast threshold.
        rootsift: RootSIFT descriptors (``detect_sift``).

    Returns:
        EssentialPair; ``labels`` = squared symmetric epipolar distance (seed paper, Eq. 3) < 1e-4.
    """
    matches = _match(rendered.image1, rendered.image2, max_features, ratio, mutual, matcher, contrast_threshold,
                     rootsift)
    K1, K2 = rendered.camera1.K, rendered.camera2.K
    x1, x2, distance, labels = epipolar_labels(matches.points1, matches.points2, K1, K2, rendered.R, rendered.t)
    return EssentialPair(
        name=name or f"seed_{rendered.seed}", kind=rendered.kind, points1=matches.points1, points2=matches.points2,
        x1=x1, x2=x2, labels=labels, epipolar_distance=distance, K1=K1, K2=K2,
        R=rendered.R, t=rendered.t, image_size1=(rendered.camera1.width, rendered.camera1.height),
        image_size2=(rendered.camera2.width, rendered.camera2.height), ratios=matches.ratios,
        reprojection_error=reprojection_error(rendered.camera1, rendered.camera2, rendered.depth1, rendered.depth2,
                                              matches.points1, matches.points2),
        image1=rendered.image1 if keep_images else None, image2=rendered.image2 if keep_images else None,
        seed=rendered.seed, distances=matches.distances, mutual=matches.mutual, rotations=matches.rotations,
        log_scales=matches.log_scales,
    )


# ------------------------------------------------------------------------------------------------ splits


def _pair_seed(split: str, index: int, attempt: int, base_seed: int) -> int:
    """Disjoint seed streams per split: train and test never share a scene."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    sequence = np.random.SeedSequence([base_seed, SPLITS[split], index, attempt])
    return int(sequence.generate_state(1, np.uint64)[0] >> np.uint64(1))


def _chosen(index: int, fraction: float, phase: float = 0.0) -> bool:
    """Low-discrepancy choice of a fraction of the pairs: index i is chosen when floor((i+1) f + phase) >
    floor(i f + phase), so any run of indices holds its share, and a chunk agrees with one long run."""
    return bool(np.floor((index + 1) * fraction + phase) > np.floor(index * fraction + phase))


def generate_pairs(
    split: str,
    num_pairs: int,
    *,
    base_seed: int = DEFAULT_BASE_SEED,
    start: int = 0,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    progress: bool = False,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    hard_fraction: float = 0.0,
    rootsift: bool = False,
    wide_fraction: float = 0.0,
) -> list[EssentialPair]:
    """Renders and matches ``num_pairs`` pairs of a split; deterministic in its arguments.

    Pair ``i`` is drawn from seed stream (base_seed, split, i); a draw with fewer than ``MIN_MATCHES`` matches or
    ``MIN_GT_INLIERS`` ground-truth inliers is replaced by the next attempt of the same stream.

    Args:
        split: ``"train"`` or ``"test"`` (disjoint seeds and texture volumes).
        num_pairs: number of pairs, >= 0.
        base_seed: root seed.
        start: index of the first pair (to generate a split in chunks).
        max_features, ratio: SIFT budget and ratio-test threshold.
        progress: show a tqdm bar.
        matcher, contrast_threshold, rootsift: as in ``make_match_pair``.
        hard_fraction: fraction of the pairs rendered with ``hard=True``, in [0, 1] (which ones is a pure
            function of the pair's index, so chunks agree with one long run).
        wide_fraction: fraction of the pairs rendered with ``wide=True`` (35-180 degrees around an orbiting
            scene's centre), in [0, 1]; chosen by the pair's index as for ``hard_fraction``, half a period apart.

    Returns:
        list of EssentialPair named ``<split>_<index:05d>``.
    """
    if int(num_pairs) != num_pairs or num_pairs < 0:
        raise ValueError(f"num_pairs must be a non-negative integer, got {num_pairs}")
    for name, fraction in (("hard_fraction", hard_fraction), ("wide_fraction", wide_fraction)):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {fraction}")
    pairs = []
    for index in tqdm(range(start, start + num_pairs), desc=f"essential {split}", disable=not progress):
        hard = _chosen(index, hard_fraction)
        wide = _chosen(index, wide_fraction, phase=0.5)  # half a period after the hard pairs
        for attempt in range(1000):
            rendered = render_pair(_pair_seed(split, index, attempt, base_seed), bank=SPLITS[split], hard=hard,
                                   wide=wide)
            pair = make_match_pair(rendered, name=f"{split}_{index:05d}", max_features=max_features, ratio=ratio,
                                   matcher=matcher, contrast_threshold=contrast_threshold, rootsift=rootsift)
            if len(pair) >= MIN_MATCHES and pair.labels.sum() >= MIN_GT_INLIERS:
                break
            logger.debug("%s pair %d, draw %d: %d matches, %d ground-truth inliers; drawing again", split, index,
                         attempt, len(pair), int(pair.labels.sum()))
        pairs.append(pair)
    return pairs


def load_real_pairs(
    root=REAL_ROOT,
    *,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    mutual: bool = False,
    keep_images: bool = True,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> list[EssentialPair]:
    """SIFT matches (ratio test by default) of the developer real pairs (``<root>/pairs2d/*/``, format of its README).

    Points are undistorted with each pair's ``dist1`` / ``dist2`` before normalization; labels use the README's
    squared symmetric epipolar distance < 1e-4 under ``E = [t]_x R``. Evaluation only: never train on these.

    Args:
        root: folder holding ``pairs2d/`` (default ``../shared/data/real`` next to the repository).
        max_features, ratio, mutual: matching parameters.
        keep_images: keep the images (for figures).
        matcher, contrast_threshold, rootsift: as in ``make_match_pair`` / ``match_sift``.

    Returns:
        EssentialPair per pair folder, sorted by name; ``kind`` is the pair's ``group``.
    """
    folder = Path(root) / "pairs2d"
    if not folder.is_dir():
        raise ValueError(f"root: {folder} is not a directory")
    pairs = []
    for directory in sorted(p for p in folder.iterdir() if (p / "meta.json").is_file()):
        meta = json.loads((directory / "meta.json").read_text())
        image1 = cv2.imread(str(directory / "image1.png"), cv2.IMREAD_COLOR)
        image2 = cv2.imread(str(directory / "image2.png"), cv2.IMREAD_COLOR)
        if image1 is None or image2 is None:
            raise ValueError(f"root: cannot read the images of {directory}")
        K1, K2 = np.array(meta["K1"], float), np.array(meta["K2"], float)
        dist1 = None if meta.get("dist1") is None else np.array(meta["dist1"], float)
        dist2 = None if meta.get("dist2") is None else np.array(meta["dist2"], float)
        R, t = np.array(meta["R"], float), np.array(meta["t"], float)
        t = t / np.linalg.norm(t)
        matches = _match(image1, image2, max_features, ratio, mutual, matcher, contrast_threshold, rootsift)
        x1, x2, distance, labels = epipolar_labels(matches.points1, matches.points2, K1, K2, R, t, dist1, dist2)
        pairs.append(EssentialPair(
            name=meta["name"], kind=meta.get("group", "real"), points1=matches.points1, points2=matches.points2,
            x1=x1, x2=x2, labels=labels, epipolar_distance=distance, K1=K1, K2=K2, R=R, t=t,
            image_size1=(image1.shape[1], image1.shape[0]), image_size2=(image2.shape[1], image2.shape[0]),
            dist1=dist1, dist2=dist2, ratios=matches.ratios, image1=image1 if keep_images else None,
            image2=image2 if keep_images else None, gt_suspect=bool(meta.get("gt_suspect", False)),
            distances=matches.distances, mutual=matches.mutual, rotations=matches.rotations,
            log_scales=matches.log_scales))
    return pairs


def regime_view(pair: EssentialPair, regime: str) -> EssentialPair:
    """The pair's matches of one regime: ``"nn"`` all stored, ``"ratio"`` those with ratio < 0.8, ``"mutual_nn"``
    the mutual ones (all stored when the pair lacks the ratios or the mutual flags).

    Raises:
        ValueError: ``regime`` not in :data:`REGIMES`.
    """
    if regime not in REGIMES:
        raise ValueError(f"regime must be one of {REGIMES}, got {regime!r}")
    if regime == "nn" or (regime == "ratio" and pair.ratios is None) or (regime == "mutual_nn" and pair.mutual is None):
        return pair
    keep = pair.ratios < DEFAULT_RATIO if regime == "ratio" else np.asarray(pair.mutual, bool)
    per_match = {key: None if getattr(pair, key) is None else getattr(pair, key)[keep]
                 for key in ("points1", "points2", "x1", "x2", "labels", "epipolar_distance", "ratios",
                             "reprojection_error", "distances", "mutual", "rotations", "log_scales")}
    return EssentialPair(**{**pair.__dict__, **per_match})


def summarize(pairs: list[EssentialPair]) -> dict:
    """Match counts and ground-truth inlier ratios: quantiles (5, 25, 50, 75, 95 %) and means, per kind too."""
    def stats(group):
        counts = np.array([len(p) for p in group])
        ratios = np.array([p.inlier_ratio for p in group])
        q = [5, 25, 50, 75, 95]
        return {"pairs": len(group), "matches_mean": float(counts.mean()),
                "matches_quantiles": dict(zip(q, np.percentile(counts, q).round(1).tolist(), strict=False)),
                "inlier_ratio_mean": float(ratios.mean()),
                "inlier_ratio_quantiles": dict(zip(q, np.percentile(ratios, q).round(3).tolist(), strict=False))}

    summary = {"all": stats(pairs)} if pairs else {}
    for kind in sorted({p.kind for p in pairs}):
        summary[kind] = stats([p for p in pairs if p.kind == kind])
    return summary


def save_example_figure(path, seeds=(0, 1), *, bank: int = 0, max_lines: int = 150) -> Path:
    """Draws rendered pairs side by side with a sample of their matches: green GT inliers, red outliers.

    Args:
        path: PNG to write.
        seeds: ``render_pair`` seeds, one row each.
        bank: texture volume (0 train, 1 test).
        max_lines: matches drawn per pair (a random sample, seeded).

    Returns:
        The path written.
    """
    rows = []
    for seed in seeds:
        rendered = render_pair(int(seed), bank=bank)
        pair = make_match_pair(rendered)
        height = max(rendered.image1.shape[0], rendered.image2.shape[0])
        width1 = rendered.image1.shape[1]
        canvas = np.zeros((height + 26, width1 + rendered.image2.shape[1], 3), np.uint8)
        canvas[26:26 + rendered.image1.shape[0], :width1] = rendered.image1
        canvas[26:26 + rendered.image2.shape[0], width1:] = rendered.image2
        chosen = np.random.default_rng(seed).permutation(len(pair))[:max_lines]
        for k in chosen:
            a = tuple(int(v) for v in np.round(pair.points1[k] + [0, 26]))
            b = tuple(int(v) for v in np.round(pair.points2[k] + [width1, 26]))
            cv2.line(canvas, a, b, (0, 200, 0) if pair.labels[k] else (0, 0, 230), 1, cv2.LINE_AA)
        rotation = np.degrees(np.arccos(np.clip((np.trace(rendered.R) - 1) / 2, -1, 1)))
        title = (f"{rendered.kind}, seed {seed}: {len(pair)} matches, {pair.inlier_ratio:.0%} GT inliers, "
                 f"rotation {rotation:.0f} deg")
        cv2.putText(canvas, title, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(canvas)
    width = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 4, 0, width - r.shape[1], cv2.BORDER_CONSTANT) for r in rows]
    picture = np.concatenate(rows, axis=0)
    if picture.shape[1] > 1000:  # keep the committed PNG small
        picture = cv2.resize(picture, None, fx=1000 / picture.shape[1], fy=1000 / picture.shape[1],
                             interpolation=cv2.INTER_AREA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path

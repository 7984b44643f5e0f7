"""Two-view evaluation in the layout of the seed paper's Table 4, and a picture like its Fig. 7.

Every row starts from the same SIFT keypoints of a pair (``EssentialPair``). The stored matches are either
ratio-test matches, or every nearest neighbour (``--matcher nn`` data, with each match's ratio and mutual flag),
from which the ratio-test matches are the subset with ratio < 0.8 (:data:`REGIMES`: ``"ratio"``, ``"nn"`` = all
stored, ``"mutual_nn"``). Rows differ in the regime, the filter (none, or a network's probabilities) and the
estimator run on what is left:

| row | filter | estimator |
| --- | --- | --- |
| SIFT + ratio + MAGSAC / PoseLib | ratio test | OpenCV USAC MAGSAC, PoseLib LO-RANSAC |
| SIFT NN / mutual NN + PoseLib | - | PoseLib LO-RANSAC on every (mutual) nearest neighbour |
| SIFT <regime> + <net> + weighted 8-point | net | weighted eight-point on the network's probabilities (>= 0.5) |
| SIFT <regime> + <net> + MAGSAC / PoseLib | net | MAGSAC / PoseLib on the network's inliers |
| SIFT <regime> + <net> + PoseLib PROSAC by p | net, p >= 0.05 | PoseLib, PROSAC sampling by decreasing p |

(every predictor gets the four network rows; the best of them is marked, which gives the paper's
"Ours + SC + best estimator" row). All estimators then run ``cv2.recoverPose``; OpenCV's are polished by a
Sampson refinement (``hdcore.pipelines.essential.estimate_essential``, default ``refine=True``).

Metrics per row, per dataset:
- precision / recall / F1 of the inlier classification against the ground truth (squared symmetric epipolar
  distance < 1e-4): the network's probability >= 0.5 for network rows, the estimator's final consensus set for
  the classical rows; computed per pair (an empty prediction has precision 0) and averaged over pairs;
- pose AUC at 5, 10, 20 degrees of ``max(rotation error, translation-direction error)`` (SuperGlue / LightGlue:
  the area under the recall-vs-error curve, ``hdcore.geometry.epipolar.pose_auc``), and pose mAP (YFCC
  protocol: the cumulative fraction of pairs under 5, 10, 15, 20 degrees averaged over the bins up to the
  threshold); a pair without an estimate counts as a failure; median errors;
- time per pair (network forward of that pair + estimator), milliseconds; SIFT, shared by all rows, is excluded.

:func:`evaluate` writes ``essential.md``, ``essential.json`` and ``essential_fig7.png`` under ``out_dir``. A
predictor is any object with ``predict(list[NetworkInput]) -> list[np.ndarray]`` (``hdcore.inference``).
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from tqdm import tqdm

from hdcore.checkpoints import load_checkpoint
from hdcore.data.essential import REGIMES, SPLITS, EssentialPair, load_real_pairs, regime_view
from hdcore.data.essential_io import load_pairs
from hdcore.data.image_pairs import render_pair
from hdcore.geometry.epipolar import pose_auc, pose_errors, pose_map
from hdcore.geometry.matching import DEFAULT_CONTRAST_THRESHOLD, DEFAULT_RATIO
from hdcore.inference import NetworkInput
from hdcore.pipelines.essential import (
    KEYPOINT_FEATURES,
    PROSAC_THRESHOLD,
    correspondence_input,
    estimate_essential,
    estimator_options,
    takes_keypoint_changes,
    takes_ratios,
)
from hdcore.tasks import DESCRIPTOR_LABELS
from hdcore.training.essential import stored_keypoint_changes

__all__ = [
    "REGIMES",
    "Row",
    "SupportsPredict",
    "classification_scores",
    "estimate_pose_errors",
    "evaluate",
    "load_datasets",
    "load_predictors",
    "network_input",
    "regime_view",
    "split_suspect",
]

PROBABILITY_THRESHOLD = 0.5  # predicted inlier: probability >= this (Table 4)
_FEATURE_LABELS = {"coords+ratio": ", ratio feature)", KEYPOINT_FEATURES: ", ratio, orientation and scale features)"}
MAP_THRESHOLDS = (5, 10, 20)  # degrees
# (row label, estimator, regime); the ratio rows are the classical pipeline on the same keypoints
CLASSICAL = (("SIFT + ratio + MAGSAC", "magsac", "ratio"),
             ("SIFT + ratio + PoseLib", "poselib", "ratio"), ("SIFT NN + PoseLib", "poselib", "nn"),
             ("SIFT mutual NN + PoseLib", "poselib", "mutual_nn"))
# The classical rows repeated on another descriptor's matches of the same keypoints (``evaluate(alternates=...)``):
# the ratio test and mutual NN, each with PoseLib (the strongest classical pipelines on SIFT).
ALTERNATE_CLASSICAL = (("ratio + PoseLib", "poselib", "ratio"), ("mutual NN + PoseLib", "poselib", "mutual_nn"))
# (row label, estimator, probability threshold of the matches it gets)
NETWORK_ESTIMATORS = (("weighted 8-point", "weighted8pt", PROBABILITY_THRESHOLD), ("MAGSAC", "magsac", PROBABILITY_THRESHOLD),
                      ("PoseLib", "poselib", PROBABILITY_THRESHOLD),
                      ("PoseLib PROSAC by p, p >= 0.05", "poselib_prosac", PROSAC_THRESHOLD),
                      ("PoseLib PROSAC by p, p >= 0.5", "poselib_prosac", PROBABILITY_THRESHOLD))
FIGURE_PAIRS = 4  # pairs drawn in the Fig. 7-like picture
FIGURE_WIDTH = 1000  # pixels: the picture is scaled down to this width


class SupportsPredict(Protocol):
    def predict(self, items: list[NetworkInput]) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class Row:
    """Results of one method on one dataset (means over pairs unless stated).

    Attributes:
        method: row label; predictor: predictor name or None; estimator: estimator name.
        precision, recall, f1: inlier classification scores (per-pair means).
        auc: ``{threshold_deg: pose AUC}``; map: ``{threshold_deg: mAP}``; median_rotation_deg, median_translation_deg: medians over all pairs
            (a failed pair counts as 180 / 90 degrees).
        failures: pairs without an estimate; ms_per_pair: network + estimator time per pair.
        max_errors_deg: per-pair max(rotation, translation) error (inf on failure), in pair order.
        verified_f1: F1 of the estimate's ``verified_inliers`` (the estimator's inputs within the labels' epipolar
            distance of the estimated E; ``hdcore.pipelines.essential.VERIFY_THRESHOLD``), per-pair mean: the
            pipeline's inlier classification.
    """

    method: str
    predictor: str | None
    estimator: str
    precision: float
    recall: float
    f1: float
    auc: dict
    map: dict
    median_rotation_deg: float
    median_translation_deg: float
    failures: int
    ms_per_pair: float
    max_errors_deg: tuple
    verified_f1: float


def classification_scores(predicted: np.ndarray, labels: np.ndarray) -> tuple[float, float, float]:
    """Precision, recall and F1 of one pair's predicted inlier mask against its ground-truth labels.

    Args:
        predicted: bool [N]; labels: bool [N].

    Returns:
        ``(precision, recall, f1)``; 0 where a denominator is 0 (no prediction, or no true inlier).
    """
    predicted, labels = np.asarray(predicted, bool), np.asarray(labels, bool)
    if predicted.shape != labels.shape:
        raise ValueError(f"predicted must have the shape of labels {labels.shape}, got {predicted.shape}")
    true_positive = float(np.sum(predicted & labels))
    precision = true_positive / predicted.sum() if predicted.sum() else 0.0
    recall = true_positive / labels.sum() if labels.sum() else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return precision, recall, f1


def _row(method, predictor, estimator, scores, errors, times, verified) -> Row:
    scores = np.asarray(scores, float).reshape(-1, 3)
    errors = np.asarray(errors, float).reshape(-1, 2)
    worst = np.max(errors, axis=1)
    return Row(method, predictor, estimator, *(float(v) for v in scores.mean(axis=0)),
               pose_auc(worst, MAP_THRESHOLDS), pose_map(worst, MAP_THRESHOLDS), float(np.median(errors[:, 0])), float(np.median(errors[:, 1])),
               int(np.sum(~np.isfinite(worst) | (errors[:, 0] >= 180))), float(np.mean(times) * 1e3),
               tuple(float(e) for e in worst), float(np.mean(verified)))


def _mask(indices: np.ndarray, count: int) -> np.ndarray:
    """bool [count], True at ``indices`` (an estimate's ``model_inliers`` / ``verified_inliers``)."""
    mask = np.zeros(count, bool)
    mask[indices] = True
    return mask


def estimate_pose_errors(pair: EssentialPair, estimate) -> tuple[float, float]:
    """(rotation, translation-direction) error in degrees of an ``EssentialEstimate`` against the pair's pose;
    (180, 90) when there is no estimate."""
    if estimate.essential is None:
        return 180.0, 90.0  # the worst possible errors: a failure under every threshold
    return pose_errors(estimate.rotation, estimate.translation, pair.R, pair.t)


def network_input(predictor, pair: EssentialPair) -> NetworkInput:
    """The predictor's input for a pair: coordinates, the SIFT ratio when it takes 5 channels, and the keypoint
    orientation and scale changes too when it takes 8."""
    if takes_ratios(predictor):
        if pair.ratios is None:
            raise ValueError(f"pair {pair.name}: the network takes SIFT ratios, the pair has none")
        changes = stored_keypoint_changes(pair) if takes_keypoint_changes(predictor) else None
        return correspondence_input(pair.x1, pair.x2, np.clip(pair.ratios, 0, 1), changes)
    return correspondence_input(pair.x1, pair.x2)


def split_suspect(pairs: Sequence[EssentialPair], name: str) -> dict[str, list[EssentialPair]]:
    """``{name: trusted pairs, name + ", gt_suspect": flagged pairs}`` (the second only when there are some)."""
    trusted = [p for p in pairs if not p.gt_suspect]
    suspect = [p for p in pairs if p.gt_suspect]
    return {name: trusted, **({f"{name}, gt_suspect": suspect} if suspect else {})}


def _classical_row(pairs: Sequence[EssentialPair], method: str, estimator: str, regime: str, desc: str) -> Row:
    scores, errors, times, verified = [], [], [], []
    for pair in tqdm(pairs, desc=f"{desc}: {method}", leave=False):
        view = regime_view(pair, regime)
        started = time.perf_counter()
        estimate = estimate_essential(view.x1, view.x2, np.ones(len(view)), estimator=estimator, threshold=0.0)
        times.append(time.perf_counter() - started)
        scores.append(classification_scores(_mask(estimate.model_inliers, len(view)), view.labels))
        errors.append(estimate_pose_errors(view, estimate))
        verified.append(classification_scores(_mask(estimate.verified_inliers, len(view)), view.labels)[2])
    return _row(method, None, estimator, scores, errors, times, verified)


def _evaluate_dataset(pairs: Sequence[EssentialPair], predictors: Mapping[str, SupportsPredict], desc: str,
                      regimes: Mapping[str, str], estimator_settings: Mapping[str, Mapping[str, Any]],
                      descriptors: Mapping[str, str], alternates: Mapping[str, Sequence[EssentialPair]],
                      labels: Mapping[str, str]):
    rows, probabilities = [], {}
    has_nn = any(p.ratios is not None and np.any(p.ratios >= DEFAULT_RATIO) for p in pairs)
    for method, estimator, regime in CLASSICAL:
        if regime != "ratio" and not has_nn:
            continue  # ratio-test data: the NN rows would repeat the ratio rows
        rows.append(_classical_row(pairs, method, estimator, regime, desc))
    for descriptor, other in alternates.items():
        for method, estimator, regime in ALTERNATE_CLASSICAL:
            rows.append(_classical_row(other, f"{labels[descriptor]} {method}", estimator, regime, desc))
    for name, predictor in predictors.items():
        regime = regimes.get(name, "nn" if has_nn else "ratio")
        descriptor = descriptors.get(name, "sift")
        if descriptor != "sift" and descriptor not in alternates:
            raise ValueError(f"predictor {name!r} was trained on {descriptor} matches: pass them in alternates")
        views = [regime_view(pair, regime) for pair in (pairs if descriptor == "sift" else alternates[descriptor])]
        network_times, outputs = [], []
        for view in tqdm(views, desc=f"{desc}: {name} forward", leave=False):
            started = time.perf_counter()
            if len(view) == 0:
                outputs.append(np.zeros(0))
            else:
                outputs.append(np.asarray(predictor.predict([network_input(predictor, view)])[0], np.float64))
            network_times.append(time.perf_counter() - started)
        probabilities[name] = outputs
        scores = [classification_scores(p >= PROBABILITY_THRESHOLD, view.labels)
                  for p, view in zip(outputs, views, strict=True)]
        prefix = (labels.get(descriptor) or DESCRIPTOR_LABELS[descriptor]) + {"ratio": " + ratio", "nn": " NN",
                                                                               "mutual_nn": " mutual NN"}[regime]
        for label, estimator, selection in NETWORK_ESTIMATORS:
            # The model's measured PoseLib settings, as the service runs them.
            options = {k: v for k, v in (estimator_settings.get(name) or {}).items() if v is not None
                       } if estimator == "poselib_prosac" else {}
            if "search_inliers" in options:
                label = f"{label}, 2 subset searches of E = {options['search_inliers']}"
            if "refine_probability" in options:
                label = f"{label}, refined on p >= {options['refine_probability']:g}"
            errors, times, verified = [], [], []
            for view, probability, network_time in zip(views, outputs, network_times, strict=True):
                started = time.perf_counter()
                estimate = estimate_essential(view.x1, view.x2, probability, estimator=estimator,
                                              threshold=selection, **options)
                times.append(network_time + time.perf_counter() - started)
                errors.append(estimate_pose_errors(view, estimate))
                verified.append(classification_scores(_mask(estimate.verified_inliers, len(view)), view.labels)[2])
            rows.append(_row(f"{prefix} + {name} + {label}", name, estimator, scores, errors, times, verified))
    return rows, probabilities


def _dataset_stats(pairs: Sequence[EssentialPair]) -> dict:
    stats = {}
    for regime in ("nn", "ratio"):
        views = [regime_view(p, regime) for p in pairs]
        counts = np.array([len(v) for v in views])
        ratios = np.array([v.inlier_ratio for v in views])
        suffix = "" if regime == "nn" else "_ratio"
        stats.update({f"matches_median{suffix}": float(np.median(counts)), f"matches_mean{suffix}": float(counts.mean()),
                      f"inlier_ratio_median{suffix}": float(np.median(ratios)),
                      f"inlier_ratio_mean{suffix}": float(ratios.mean())})
    return {"pairs": len(pairs), **stats}


def _markdown(results: dict) -> str:
    lines = ["# Two-view geometry from image correspondences (seed paper, Table 4)", "",
             "Generated by `hdconv eval essential` (hdcore/eval/essential.py); protocol in its docstring.",
             "Precision / recall / F1: inlier classification vs. the ground truth (squared symmetric epipolar",
             "distance < 1e-4), per-pair means; network rows use probability >= 0.5, classical rows the",
             "estimator's consensus set. Verified F1: the estimate's verified inliers (the estimator's inputs",
             "within the labels' epipolar distance of the estimated E), the pipeline's inlier output.",
             "AUC: SuperGlue's pose AUC, mAP: YFCC protocol, both on",
             "max(rotation, translation-direction) error.",
             "ms / pair: network forward + estimator (SIFT excluded; shared by all rows).",
             "The regimes, the service defaults, the targets and their ceiling: essential_nn.md.", ""]
    for dataset, result in results["datasets"].items():
        stats = result["stats"]
        lines += [f"## {dataset}", "",
                  (f"{stats['pairs']} pairs; median {stats['matches_median']:.0f} stored matches per pair at ground-truth "
                   f"inlier ratio {stats['inlier_ratio_median']:.3f}, of which {stats['matches_median_ratio']:.0f} pass "
                   f"the ratio test at inlier ratio {stats['inlier_ratio_median_ratio']:.3f} (medians)."), "",
                  "| Method | Precision | Recall | F1 | verified F1 | AUC@5° | AUC@10° | AUC@20° | mAP@5° | mAP@10° | "
                  "mAP@20° | median R° / t° | fail | ms / pair |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        best = {}
        for row in result["rows"]:
            if row["predictor"] is not None:
                key = row["predictor"]
                if key not in best or row["auc"]["10"] > best[key]["auc"]["10"]:
                    best[key] = row
        for row in result["rows"]:
            mark = " (best estimator)" if row["predictor"] is not None and best[row["predictor"]] is row else ""
            m, a = row["map"], row["auc"]
            lines.append(f"| {row['method']}{mark} | {row['precision']:.3f} | {row['recall']:.3f} | {row['f1']:.3f} | "
                         f"{row.get('verified_f1', float('nan')):.3f} | {a['5']:.3f} | {a['10']:.3f} | {a['20']:.3f} | "
                         f"{m['5']:.3f} | {m['10']:.3f} | {m['20']:.3f} | {row['median_rotation_deg']:.2f} / "
                         f"{row['median_translation_deg']:.2f} | {row['failures']} | {row['ms_per_pair']:.1f} |")
        lines.append("")
    lines += [f"Machine: {results['machine']}.", ""]
    return "\n".join(lines)


def _draw_matches(pair: EssentialPair, predicted: np.ndarray, title: str) -> np.ndarray:
    """Side-by-side images; lines for predicted inliers: green = ground-truth inlier, red = outlier."""
    images = [pair.image1, pair.image2]
    images = [cv2.cvtColor(i, cv2.COLOR_GRAY2BGR) if i.ndim == 2 else i.copy() for i in images]
    height = max(i.shape[0] for i in images)
    canvas = np.zeros((height + 28, images[0].shape[1] + images[1].shape[1], 3), np.uint8)
    canvas[28:28 + images[0].shape[0], : images[0].shape[1]] = images[0]
    canvas[28:28 + images[1].shape[0], images[0].shape[1]:] = images[1]
    offset = np.array([images[0].shape[1], 0])
    for k in np.flatnonzero(predicted):
        colour = (0, 200, 0) if pair.labels[k] else (0, 0, 230)
        a = tuple(int(v) for v in np.round(pair.points1[k] + [0, 28]))
        b = tuple(int(v) for v in np.round(pair.points2[k] + offset + [0, 28]))
        cv2.line(canvas, a, b, colour, 1, cv2.LINE_AA)
    cv2.putText(canvas, title, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def _figure(datasets, probabilities, path: Path) -> Path | None:
    panels = []
    for dataset, pairs in datasets.items():
        chosen = [(i, p) for i, p in enumerate(pairs) if p.image1 is not None][: FIGURE_PAIRS // len(datasets) or 1]
        for index, pair in chosen:
            usable = {k: v for k, v in (probabilities.get(dataset) or {}).items() if len(v[index]) == len(pair)}
            if usable:  # a network that saw all of the pair's stored matches
                name, outputs = next(iter(usable.items()))
                predicted, source = outputs[index] >= PROBABILITY_THRESHOLD, f"{name} p > 0.5"
            else:
                estimate = estimate_essential(pair.x1, pair.x2, np.ones(len(pair)), estimator="magsac", threshold=0.0)
                predicted = _mask(estimate.model_inliers, len(pair))
                source = "MAGSAC inliers (no network given)"
            panels.append(_draw_matches(pair, predicted, f"{dataset} / {pair.name}: {source}"))
    if not panels:
        return None
    width = max(p.shape[1] for p in panels)
    panels = [cv2.copyMakeBorder(p, 0, 4, 0, width - p.shape[1], cv2.BORDER_CONSTANT) for p in panels]
    picture = np.concatenate(panels, axis=0)
    if picture.shape[1] > FIGURE_WIDTH:  # keep the committed PNG small
        picture = cv2.resize(picture, None, fx=FIGURE_WIDTH / picture.shape[1], fy=FIGURE_WIDTH / picture.shape[1],
                             interpolation=cv2.INTER_AREA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def evaluate(
    pairs: Sequence[EssentialPair] | Mapping[str, Sequence[EssentialPair]],
    predictors: Mapping[str, SupportsPredict] | None = None,
    out_dir="docs/results",
    *,
    name: str = "essential",
    regimes: Mapping[str, str] | None = None,
    estimator_settings: Mapping[str, Mapping[str, Any]] | None = None,
    descriptors: Mapping[str, str] | None = None,
    alternates: Mapping[str, Mapping[str, Sequence[EssentialPair]]] | None = None,
    alternate_labels: Mapping[str, str] | None = None,
) -> dict:
    """Runs every row of Table 4 on every dataset and writes ``<name>.md``, ``<name>.json``, ``<name>_fig7.png``.

    Args:
        pairs: a list of EssentialPair (one dataset, "test"), or ``{dataset name: list}``, e.g. the synthetic
            test split and the real pairs2d.
        predictors: ``{name: predictor}``, e.g. ``{"Ours": ..., "Ours+SC": ...}``; none: classical rows only.
        out_dir: output folder.
        name: file name stem.
        regimes: ``{predictor name: regime}`` (:data:`REGIMES`) of the matches each network gets; default
            ``"nn"`` (all stored) on nearest-neighbour data, ``"ratio"`` on ratio-test data.
        estimator_settings: ``{predictor name: estimate_essential keyword arguments}`` of the PROSAC rows: the
            checkpoint's measured ``search_inliers`` / ``refine_probability`` (``estimator_options``, as the
            service runs them); default none (one full search, no final refinement on the confident matches).
        descriptors: ``{predictor name: descriptor}`` of its training matches (``"sift"`` or ``"rootsift"``;
            metadata ``descriptor``); default ``"sift"``. A non-SIFT predictor runs on ``alternates``.
        alternates: ``{descriptor: {dataset name: pairs}}``, the same pairs (same keypoints and scenes, pair for
            pair) matched with another descriptor; each adds that descriptor's ratio-test and mutual-NN PoseLib rows.
        alternate_labels: ``{descriptor: row label}`` of those rows (default "RootSIFT"), e.g. naming another SIFT
            contrast threshold the alternate matches were made with.

    Returns:
        The JSON-serializable results: ``{"datasets": {name: {"stats", "rows"}}, "machine", "files"}``.
    """
    datasets = dict(pairs) if isinstance(pairs, Mapping) else {"test": list(pairs)}
    if not datasets or any(len(v) == 0 for v in datasets.values()):
        raise ValueError("pairs must contain at least one pair per dataset")
    predictors = dict(predictors or {})
    for key, predictor in predictors.items():
        if not callable(getattr(predictor, "predict", None)):
            raise TypeError(f"predictors[{key!r}] must have a predict(list[NetworkInput]) method")
    out_dir = Path(out_dir)
    results = {"datasets": {}, "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
               "probability_threshold": PROBABILITY_THRESHOLD}
    probabilities = {}
    for dataset, items in datasets.items():
        others = {d: list(sets[dataset]) for d, sets in (alternates or {}).items()}
        for descriptor, other in others.items():
            if len(other) != len(items):
                raise ValueError(f"alternates[{descriptor!r}][{dataset!r}] must hold the dataset's {len(items)} "
                                 f"pairs, got {len(other)}")
        rows, probabilities[dataset] = _evaluate_dataset(items, predictors, dataset, dict(regimes or {}),
                                                         dict(estimator_settings or {}), dict(descriptors or {}),
                                                         others,
                                                         {d: (alternate_labels or {}).get(d) or DESCRIPTOR_LABELS[d]
                                                          for d in others})
        results["datasets"][dataset] = {
            "stats": _dataset_stats(items),
            "rows": [{**row.__dict__, "map": {str(k): v for k, v in row.map.items()},
                      "auc": {str(k): v for k, v in row.auc.items()}} for row in rows]}
    out_dir.mkdir(parents=True, exist_ok=True)
    figure = _figure(datasets, probabilities, out_dir / f"{name}_fig7.png")
    results["files"] = [str(out_dir / f"{name}.md"), str(out_dir / f"{name}.json")] + ([str(figure)] if figure else [])
    (out_dir / f"{name}.md").write_text(_markdown(results))
    (out_dir / f"{name}.json").write_text(json.dumps(results, indent=1))
    return results


_METHOD_LABELS = {"ours": "Ours", "ours-sc": "Ours+SC", "ours-cross": "Ours (cross)",
                  "ours-sc-cross": "Ours+SC (cross)", "ours-sc-hybrid": "Ours+SC (cube/cross)",
                  "ours-sc-hybrid1": "Ours+SC (cube at stride 1)", "yi": "Yi et al."}


def load_predictors(paths) -> tuple[dict, dict, dict, dict]:
    """Checkpoints -> (``{label: predictor}``, ``{label: regime}``, ``{label: PROSAC settings}``,
    ``{label: descriptor}``); the settings are the metadata's ``estimator_options("poselib_prosac", meta)``
    (``search_inliers``, ``refine_probability``; None where unset).

    Labels come from the checkpoint's method (Ours, Ours+SC, Yi et al.), with "(NN)" / "(mutual NN)" for networks
    trained on (mutual) nearest-neighbour matches (metadata ``matcher``), which get that regime (``"nn"`` for the
    other nearest-neighbour matchers); the others get ``"ratio"``. A label already taken gets the checkpoint's
    name in brackets. The descriptor is the metadata's ``descriptor`` (``"sift"`` where it names none); a RootSIFT
    network's label says so.
    """
    predictors, regimes, settings, descriptors = {}, {}, {}, {}
    for path in paths:
        loaded = load_checkpoint(path)
        matcher = loaded.meta.get("matcher") or "ratio"
        label = _METHOD_LABELS.get(loaded.meta.get("method"), loaded.name)
        descriptor = loaded.meta.get("descriptor") or "sift"
        if descriptor not in DESCRIPTOR_LABELS:
            raise ValueError(f"{path}: descriptor must be one of {sorted(DESCRIPTOR_LABELS)}, got {descriptor!r}")
        regime = matcher if matcher in REGIMES else "nn"
        if regime != "ratio":
            label += (" (mutual NN" if regime == "mutual_nn" else " (NN") + _FEATURE_LABELS.get(
                loaded.meta.get("features"), ")")
        if descriptor != "sift":
            label += f" ({DESCRIPTOR_LABELS[descriptor]})"
        if label in predictors:  # two checkpoints of the same method and regime: name the later one
            label += f" [{loaded.name}]"
        while label in predictors:
            label += "'"
        predictors[label], regimes[label] = loaded.predictor, regime
        settings[label] = estimator_options("poselib_prosac", loaded.meta)
        descriptors[label] = descriptor
    return predictors, regimes, settings, descriptors


def load_datasets(test, real, *, pairs: int | None = None, figure_pairs: int = 2, max_features: int = 8000,
                  matcher: str = "nn", rootsift: bool = False,
                  contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD) -> dict[str, list[EssentialPair]]:
    """The synthetic test split (``test`` npz, '' to skip) and the real dev pairs (``real`` root, '' to skip),
    matched with ``max_features`` SIFT (or, with ``rootsift``, RootSIFT) keypoints at ``contrast_threshold`` and
    ``matcher``; the real ones split by ``gt_suspect``."""
    datasets = {}
    if test:
        synthetic = load_pairs(test)[:pairs]
        for i, pair in enumerate(synthetic[:figure_pairs]):  # images are not stored: render them again
            if pair.seed is not None:
                rendered = render_pair(pair.seed, bank=SPLITS["test"])
                synthetic[i] = EssentialPair(**{**pair.__dict__, "image1": rendered.image1, "image2": rendered.image2})
        datasets["synthetic test"] = synthetic
    if real:
        datasets.update(split_suspect(load_real_pairs(real, max_features=max_features, matcher=matcher,
                                                      rootsift=rootsift, contrast_threshold=contrast_threshold),
                                      "real pairs2d"))
    return datasets

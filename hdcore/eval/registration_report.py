"""The files of a registration evaluation: Table 3 as Markdown and JSON, Fig. 6 and the reliability diagram.

Plots use matplotlib's object API (no pyplot state).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import open3d as o3d
from matplotlib.figure import Figure

from hdcore.data.registration import CorrespondencePair
from hdcore.eval.registration_results import METHODS, MethodSummary, RegistrationEvaluation
from hdcore.training.calibration import ECE_BINS, expected_calibration_error, reliability_curve

__all__ = ["FIGURE_CORRESPONDENCES", "calibration_summary", "plot_filtering", "write_json", "write_markdown"]

FIGURE_CORRESPONDENCES = 100  # Fig. 6 draws 100 random correspondences before and after filtering


def calibration_summary(datasets, probabilities, calibration: Mapping, path: Path) -> dict:
    """ECE of "ours" per dataset after and before calibration, and the reliability diagram of every dataset."""
    temperature, shift = float(calibration["temperature"]), float(calibration["shift"])
    summary: dict = {"temperature": temperature, "shift": shift, "threshold": calibration.get("threshold"),
                     "bins": ECE_BINS, "datasets": {}, "figure": str(path)}
    figure = Figure(figsize=(5.5 * len(datasets), 5))
    for column, (dataset, items) in enumerate(datasets.items()):
        labels = np.concatenate([p.labels for p in items])
        after = np.clip(np.concatenate(probabilities[dataset]["ours"]), 1e-7, 1 - 1e-7)
        # Undo the calibration folded into the head: z_before = (z_after - b) * T.
        before = 1.0 / (1.0 + np.exp(-(np.log(after / (1 - after)) - shift) * temperature))
        summary["datasets"][dataset] = {"ece_before": expected_calibration_error(labels, before),
                                        "ece_after": expected_calibration_error(labels, after),
                                        "correspondences": int(len(labels))}
        ax = figure.add_subplot(1, len(datasets), column + 1)
        ax.plot([0, 1], [0, 1], c="0.6", lw=1, ls="--", label="perfect calibration")
        for name, p in (("before", before), ("after", after)):
            count, confidence, accuracy = reliability_curve(labels, p)
            used = count > 0
            ece = summary["datasets"][dataset][f"ece_{name}"]
            ax.plot(confidence[used], accuracy[used], marker="o", label=f"{name}: ECE {ece:.3f}")
        ax.set_xlabel("predicted inlier probability (bin mean)")
        ax.set_ylabel("ground-truth inlier fraction")
        ax.set_title(dataset)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(loc="upper left")
    figure.suptitle(f"Reliability of the network's inlier probability, {ECE_BINS} bins "
                    f"(calibration: logit / {temperature:.3f} {shift:+.3f})")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    return summary


def _machine() -> str:
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()},"
        f" Open3D {o3d.__version__}"
    )


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def write_json(evaluation: RegistrationEvaluation, datasets, thresholds: Mapping[str, float],
                command: str | None) -> None:
    body = {
        "command": command,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": _machine(),
        "thresholds": dict(thresholds),
        "calibration": evaluation.calibration,
        "skipped": dict(evaluation.skipped),
        "datasets": {
            dataset: {
                "pairs": len(items),
                "feature_seconds_mean": evaluation.feature_seconds[dataset],
                "gt_inlier_ratio_mean": float(np.mean([p.inlier_ratio for p in items])),
                "methods": {k: asdict(s) for k, s in evaluation.summaries[dataset].items()},
                "per_pair": [asdict(r) for r in evaluation.results[dataset]],
            }
            for dataset, items in datasets.items()
        },
        "figure": str(evaluation.figure_path) if evaluation.figure_path else None,
    }
    evaluation.json_path.write_text(json.dumps(_clean(body), indent=1) + "\n")


def _fmt(value: float, digits: int = 2, scale: float = 1.0) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f}"


_LEGEND = (
    "Every row starts from the same FPFH correspondences (voxel v, normals 2v, FPFH 5v, nearest neighbour in "
    "feature space). Success: rotation error < 15° and translation error < the pair's bound (0.30 m for synthetic "
    "rooms, 10 % of the bounding-box diagonal for objects, the real pairs' own `rte_max`). RE / TE: means over the "
    "successful pairs (the paper's convention); med.: medians over all estimates. Inlier ratio: ground-truth "
    "inlier fraction of what the estimator received. Time: network + estimator per pair (the shared FPFH time is "
    "given per dataset). Network threshold {threshold}. RANSAC validations: hypotheses Open3D validated before "
    "its confidence criterion (0.999) stopped it; hypotheses (est.): that criterion's bound at the final inlier "
    "ratio, capped at the row's budget (4M or 100k). The Procrustes rows' safeguard runs the numpy RANSAC "
    "(geometry.ransac.ransac_rigid), which Open3D's log does not count: — there."
)
_HEADER = (
    "| Method | pairs | success (%) | RE (°) | TE (m) | RE med. (°) | TE med. (m) | inlier ratio (%) | "
    "time / pair (s) | precision | recall | F1 | safeguard (%) | RANSAC validations | hypotheses (est.) |\n"
    "| --- |" + " ---: |" * 14
)
_FIGURE_CAPTION = (
    f"{FIGURE_CORRESPONDENCES} random correspondences of one test pair before (left) and after (right) the "
    "network's filtering; green: ground-truth inlier, red: outlier. The source is drawn in the target's frame "
    "(ground truth), shifted to the left."
)


def _row(key: str, s: MethodSummary) -> str:
    safeguard = _fmt(s.safeguard_rate, 0, 100) if METHODS[key].estimator == "procrustes" else "—"
    cells = [
        s.label, str(s.pairs), _fmt(s.success_rate, 1, 100), _fmt(s.rre_mean_success), _fmt(s.rte_mean_success, 3),
        _fmt(s.rre_median), _fmt(s.rte_median, 3), _fmt(s.input_inlier_ratio_mean, 1, 100),
        _fmt(s.seconds_mean, 3), _fmt(s.precision, 3), _fmt(s.recall, 3), _fmt(s.f1, 3), safeguard,
        _fmt(s.ransac_validations_mean, 0), _fmt(s.ransac_hypotheses_mean, 0),
    ]  # fmt: skip
    return "| " + " | ".join(cells) + " |"


def _per_pair(evaluation: RegistrationEvaluation, dataset: str, items) -> list[str]:
    keys = list(evaluation.summaries[dataset])
    found = {(r.pair, r.method): r for r in evaluation.results[dataset]}
    lines = [
        "",
        "Per pair (success, RE °, TE m):",
        "",
        "| pair | " + " | ".join(METHODS[k].label for k in keys) + " |",
    ]
    lines.append("| --- |" + " --- |" * len(keys))
    for pair in items:
        cells = [f"{pair.name} (v = {pair.voxel_size:g} m, TE bound {pair.rte_max:g} m)"]
        for key in keys:
            r = found.get((pair.name, key))
            cells.append(
                "—" if r is None else f"{'✓' if r.success else '✗'} {_fmt(r.rre_deg, 1)} / {_fmt(r.rte, 3)}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_markdown(
    evaluation: RegistrationEvaluation, datasets, thresholds: Mapping[str, float], command: str | None
) -> None:
    by = command or "hdcore.eval.registration.evaluate"
    lines = ["# 3D registration (seed paper, Table 3)", ""]
    lines += [f"Generated by `{by}` on {time.strftime('%Y-%m-%d')} ({_machine()}).", ""]
    shown = ", ".join(f"{k} {v:g}" for k, v in thresholds.items())
    lines += [_LEGEND.format(threshold=shown), ""]
    for dataset, items in datasets.items():
        ratios = [p.inlier_ratio for p in items]
        counts = [len(p.labels) for p in items]
        lines += [f"## {dataset}: {len(items)} pairs", ""]
        lines.append(
            f"FPFH correspondences per pair: median {np.median(counts):.0f}; GT inlier ratio mean "
            f"{100 * np.mean(ratios):.1f} %, median {100 * np.median(ratios):.1f} %; FPFH time "
            f"{_fmt(evaluation.feature_seconds[dataset])} s per pair."
        )
        lines += ["", _HEADER]
        lines += [_row(key, s) for key, s in evaluation.summaries[dataset].items()]
        lines += [
            f"| {METHODS[k].label} | not run: {why} |" + " |" * 13 for k, why in evaluation.skipped.items()
        ]
        if len(items) <= 10:
            lines += _per_pair(evaluation, dataset, items)
        lines.append("")
    if evaluation.calibration is not None:
        c = evaluation.calibration
        lines += ["## Calibration of the network's probabilities", "",
                  f"The served checkpoint's final logit z is calibrated to z / {c['temperature']:.3f} "
                  f"{c['shift']:+.3f} on the held-out validation pairs of the training split (never the test split; "
                  f"`hdconv train registration --method ours-cross --calibrate-only`), and served at the F1-best "
                  f"validation threshold p >= {c['threshold']:g}. Expected calibration error over all "
                  f"correspondences ({c['bins']} equal-width bins); \"before\" undoes the calibration:", "",
                  "| dataset | correspondences | ECE before | ECE after |", "| --- | ---: | ---: | ---: |"]
        for dataset, row in c["datasets"].items():
            lines.append(f"| {dataset} | {row['correspondences']} | {row['ece_before']:.3f} | {row['ece_after']:.3f} |")
        lines += ["", f"![reliability diagram]({Path(c['figure']).name})", ""]
    if evaluation.figure_path is not None:
        lines += [f"![Fig. 6]({evaluation.figure_path.name})", "", _FIGURE_CAPTION, ""]
    evaluation.markdown_path.write_text("\n".join(lines))


def plot_filtering(
    pairs: Sequence[CorrespondencePair],
    probabilities: Sequence[np.ndarray],
    path,
    *,
    threshold: float = 0.5,
    count: int = FIGURE_CORRESPONDENCES,
    seed: int = 0,
) -> Path:
    """Draw the paper's Fig. 6 for one pair: ``count`` random correspondences before and after filtering.

    The pair shown is the one with the median GT inlier ratio among those where the filter keeps at least
    10 correspondences (else the first pair). The view is the target frame seen along its direction of
    least spread; the source (moved by the ground truth) is drawn beside the target, and every
    correspondence is a line coloured by its ground-truth label.

    Args:
        pairs: candidate pairs. probabilities: the network's float [N_i] per pair.
        path: the PNG to write. threshold: the network's inlier threshold.
        count: correspondences per panel. seed: which random correspondences.

    Returns:
        ``Path(path)``.
    """
    kept = [int((p >= threshold).sum()) for p in probabilities]
    candidates = [i for i, k in enumerate(kept) if k >= 10] or [0]
    candidates.sort(key=lambda i: pairs[i].inlier_ratio)
    index = candidates[len(candidates) // 2]
    pair, probability = pairs[index], probabilities[index]
    T = pair.T_target_source
    source = pair.source.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    target = pair.target.astype(np.float64)
    centre = target.mean(axis=0)
    _, _, axes = np.linalg.svd(target - centre, full_matrices=False)
    def view(x):
        return (x - centre) @ axes[:2].T  # project onto the target's two main axes
    source_2d, target_2d = view(source), view(target)
    shift = np.array([target_2d[:, 0].max() - source_2d[:, 0].min() + 0.3 * np.ptp(target_2d[:, 0]), 0.0])
    source_2d = source_2d - shift
    rng = np.random.default_rng(seed)
    figure = Figure(figsize=(12, 5))
    panels = [
        ("before filtering", np.arange(len(probability))),
        ("after filtering", np.flatnonzero(probability >= threshold)),
    ]
    for column, (title, pool) in enumerate(panels):
        ax = figure.add_subplot(1, 2, column + 1)
        ax.scatter(*source_2d.T, s=1, c="0.6")
        ax.scatter(*target_2d.T, s=1, c="0.3")
        chosen = rng.choice(pool, size=min(count, len(pool)), replace=False) if len(pool) else pool
        for i in chosen:
            colour = "tab:green" if pair.labels[i] else "tab:red"
            ax.plot([source_2d[i, 0], target_2d[i, 0]], [source_2d[i, 1], target_2d[i, 1]], c=colour, lw=0.7)
        inliers = int(pair.labels[chosen].sum()) if len(chosen) else 0
        ax.set_title(f"{title}: {inliers} / {len(chosen)} inliers")
        ax.set_aspect("equal")
        ax.set_axis_off()
    figure.suptitle(f"{pair.name}: FPFH correspondences coloured by ground truth (green inlier, red outlier)")
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=110)
    return path

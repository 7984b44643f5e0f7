"""3D registration evaluation in the layout of the seed paper's Table 3, and a picture like its Fig. 6.

Every row starts from the same FPFH correspondences of a pair (``CorrespondencePair``: downsample at the
pair's voxel size, FPFH, nearest neighbour in feature space). Rows differ in the filter (none, our 6D
network, or the Yi et al. baseline, both thresholded at 0.5) and the estimator on what is left:

| row | filter | estimator |
| --- | --- | --- |
| FPFH + FGR | - | Open3D FGR on all correspondences |
| FPFH + Ours + FGR | ours | FGR on the network's inliers |
| FPFH + RANSAC (4M), (100k) | - | Open3D correspondence RANSAC, at most 4,000,000 / 100,000 hypotheses |
| FPFH + Ours + RANSAC | ours | RANSAC (100k) on the network's inliers |
| FPFH + Ours + Procrustes | ours | weighted Procrustes with the DGR safeguard (RANSAC on all when weak) |
| FPFH + Yi et al. + RANSAC | yi | RANSAC (100k) on the baseline's inliers |

Metrics per row: success rate (rotation error < the pair's ``rre_max``, 15 degrees, and translation error <
its ``rte_max``: 0.30 m for rooms, the real pairs' own), rotation / translation error (means over the
successful pairs, the paper's and DGR's convention, and medians over all estimates), the inlier ratio of
what the estimator received, time per pair (network + estimator; the shared FPFH time is reported
once), the network's precision / recall / F1, and for RANSAC the validations Open3D really ran (parsed from
its debug log: it exits early once its confidence criterion is met) plus the hypotheses that criterion
allows at the final inlier ratio.

:func:`evaluate` writes ``registration.md``, ``registration.json`` and ``registration_fig6.png`` under
``out_dir``; :func:`load_real_pairs` reads ``../shared/data/real/reg3d`` (each pair with its own voxel
size and thresholds). Plots use matplotlib's object API (no pyplot state).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import re
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

import numpy as np
import open3d as o3d
from matplotlib.figure import Figure
from tqdm import tqdm

from hdcore.data.registration import CorrespondencePair, load_pairs, make_correspondence_pair
from hdcore.geometry.errors import registration_success, rotation_error_deg, translation_error
from hdcore.inference import NetworkInput
from hdcore.metrics import precision_recall_f1
from hdcore.pipelines.registration import (
    DISTANCE_VOXELS,
    RANSAC_CONFIDENCE,
    RANSAC_SAMPLE,
    correspondence_input,
    default_threshold,
    estimate_transform,
)
from hdcore.training.calibration import ECE_BINS, expected_calibration_error, reliability_curve

__all__ = [
    "DEFAULT_REAL_ROOT",
    "METHODS",
    "Method",
    "MethodSummary",
    "PairResult",
    "RegistrationEvaluation",
    "evaluate",
    "load_real_pairs",
    "main_with_predictors",
    "plot_filtering",
]

DEFAULT_REAL_ROOT = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"  # ../shared/data/real
FIGURE_CORRESPONDENCES = 100  # Fig. 6 draws 100 random correspondences before and after filtering


@dataclass(frozen=True)
class Method:
    """One row of Table 3.

    Attributes:
        label: the row's name.
        network: ``None`` (all FPFH correspondences), ``"ours"`` or ``"yi"`` (the predictor filtering them).
        estimator: ``"fgr"``, ``"ransac"`` or ``"procrustes"`` (``estimate_transform``'s names).
        ransac_iterations: RANSAC's hypothesis budget (also the safeguard's for ``"procrustes"``).
    """

    label: str
    network: str | None
    estimator: str
    ransac_iterations: int = 100_000


METHODS: Mapping[str, Method] = MappingProxyType(
    {
        "fpfh_fgr": Method("FPFH + FGR", None, "fgr"),
        "fpfh_ours_fgr": Method("FPFH + Ours + FGR", "ours", "fgr"),
        "fpfh_ransac_4m": Method("FPFH + RANSAC (4M)", None, "ransac", 4_000_000),
        "fpfh_ransac_100k": Method("FPFH + RANSAC (100k)", None, "ransac", 100_000),
        "fpfh_ours_ransac": Method("FPFH + Ours + RANSAC", "ours", "ransac", 100_000),
        "fpfh_ours_procrustes": Method("FPFH + Ours + Procrustes", "ours", "procrustes", 100_000),
        "fpfh_yi_ransac": Method("FPFH + Yi et al. + RANSAC", "yi", "ransac", 100_000),
    }
)


class SupportsPredict(Protocol):
    """Anything with ``predict(list[NetworkInput]) -> list[float [N_i] probabilities]`` (e.g. Predictor)."""

    def predict(self, items: list[NetworkInput]) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class PairResult:
    """One method on one pair.

    Attributes:
        pair: the pair's name. method: the ``METHODS`` key.
        success: registration success under the pair's thresholds (False without a transform).
        rre_deg, rte: rotation error (degrees) and translation error (metres); NaN without a transform.
        seconds: network + estimator wall time. network_seconds: the predictor's share (0 without one).
        num_input: correspondences the estimator received. input_inlier_ratio: their GT inlier fraction.
        estimator: the estimator actually used (``"ransac"`` when the Procrustes safeguard fired).
        reason: why no transform was estimated (None otherwise).
        ransac_validations: hypotheses Open3D validated (None when RANSAC did not run).
        ransac_hypotheses: hypotheses Open3D's confidence criterion allows at the final inlier ratio,
            capped at the budget (None when RANSAC did not run).
        precision, recall, f1: the network's, at the threshold (NaN without a network).
    """

    pair: str
    method: str
    success: bool
    rre_deg: float
    rte: float
    seconds: float
    network_seconds: float
    num_input: int
    input_inlier_ratio: float
    estimator: str
    reason: str | None
    ransac_validations: int | None
    ransac_hypotheses: int | None
    precision: float
    recall: float
    f1: float


@dataclass(frozen=True)
class MethodSummary:
    """One method over one dataset (what a Table-3 row shows)."""

    method: str
    label: str
    pairs: int
    success_rate: float
    rre_mean_success: float
    rte_mean_success: float
    rre_median: float
    rte_median: float
    seconds_mean: float
    seconds_median: float
    input_inlier_ratio_mean: float
    precision: float
    recall: float
    f1: float
    safeguard_rate: float
    ransac_validations_mean: float
    ransac_hypotheses_mean: float


@dataclass(frozen=True)
class RegistrationEvaluation:
    """What :func:`evaluate` measured and wrote.

    Attributes:
        summaries: ``summaries[dataset][method]``.
        results: ``results[dataset]``: every :class:`PairResult`.
        feature_seconds: ``feature_seconds[dataset]``: mean FPFH time per pair (shared by all rows).
        skipped: methods not run, with the reason.
        markdown_path, json_path: the written files. figure_path: the Fig.-6 PNG, or None.
        calibration: ECE before / after calibration per dataset and the reliability PNG, or None.
    """

    summaries: Mapping[str, Mapping[str, MethodSummary]]
    results: Mapping[str, Sequence[PairResult]]
    feature_seconds: Mapping[str, float]
    skipped: Mapping[str, str]
    markdown_path: Path
    json_path: Path
    figure_path: Path | None = field(default=None)
    calibration: Mapping | None = field(default=None)


# ------------------------------------------------------------------------------------------ real pairs


def load_real_pairs(root=None, *, mutual: bool = False) -> list[CorrespondencePair]:
    """FPFH correspondences of the real ``reg3d`` pairs (their voxel sizes and success thresholds).

    Args:
        root: the folder holding ``manifest.json`` (``../shared/data/real`` by default).
        mutual: mutual nearest neighbours only.

    Returns:
        One ``CorrespondencePair`` per reg3d pair, named as the pair, ``kind`` = its group.

    Raises:
        FileNotFoundError: if ``root/manifest.json`` does not exist.
    """
    root = DEFAULT_REAL_ROOT if root is None else Path(root)
    manifest = json.loads((root / "manifest.json").read_text())
    pairs = []
    for entry in manifest["pairs"]:
        if entry["task"] != "reg3d":
            continue
        files = entry["files"]
        meta = json.loads((root / files["meta"]).read_text())
        pairs.append(
            make_correspondence_pair(
                np.load(root / files["source"]),
                np.load(root / files["target"]),
                np.loadtxt(root / files["T_target_source"]),
                meta["voxel_size"],
                name=entry["name"],
                mutual=mutual,
                rre_max=meta["rre_max_deg"],
                rte_max=meta["rte_max"],
                kind=entry["group"],
            )
        )
    return pairs


# ------------------------------------------------------------------------------------------ RANSAC log


@contextlib.contextmanager
def _open3d_debug_log() -> Iterator[list[str]]:
    """Capture Open3D's debug log into the yielded list (one string, appended on exit).

    Open3D's Python module prints its log through Python's ``sys.stdout``, so redirecting that suffices.
    """
    captured: list[str] = []
    buffer = io.StringIO()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Debug)
    try:
        with contextlib.redirect_stdout(buffer):
            yield captured
    finally:
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Warning)
        captured.append(buffer.getvalue())


_VALIDATIONS = re.compile(r"RANSAC exits after (\d+) validations")


def _hypotheses(inlier_ratio: float, budget: int) -> int:
    """Open3D's exit bound log(1 - confidence) / log(1 - w^n), capped at the budget."""
    p = inlier_ratio**RANSAC_SAMPLE
    if p <= 0:
        return budget
    if p >= 1:
        return 1
    return int(min(budget, math.ceil(math.log(1 - RANSAC_CONFIDENCE) / math.log(1 - p))))


# ---------------------------------------------------------------------------------------------- running


def _run_method(pair: CorrespondencePair, key: str, probability, network_seconds, threshold, seed, count):
    method = METHODS[key]
    source = pair.source.astype(np.float64)
    target = pair.target.astype(np.float64)
    if probability is None:
        probability = np.ones(len(source))
    uses_ransac = method.estimator in ("ransac", "procrustes")
    log: list[str] = []
    with _open3d_debug_log() if (count and uses_ransac) else contextlib.nullcontext(log) as log:
        start = time.perf_counter()
        estimate = estimate_transform(
            source,
            target,
            probability,
            voxel_size=pair.voxel_size,
            estimator=method.estimator,
            threshold=threshold,
            ransac_iterations=method.ransac_iterations,
            seed=seed,
        )
        seconds = time.perf_counter() - start
    given = np.arange(len(source)) if estimate.safeguard_triggered else estimate.inliers
    validations = hypotheses = None
    if estimate.estimator == "ransac" and len(given) >= 3:
        found = _VALIDATIONS.findall("".join(log))
        validations = int(found[-1]) if found else None
        if estimate.transform is not None:
            T = estimate.transform
            residual = np.linalg.norm(source[given] @ T[:3, :3].T + T[:3, 3] - target[given], axis=1)
            ratio = float(np.mean(residual < DISTANCE_VOXELS * pair.voxel_size))
            hypotheses = _hypotheses(ratio, method.ransac_iterations)
    T = estimate.transform
    rre = rotation_error_deg(T[:3, :3], pair.T_target_source[:3, :3]) if T is not None else math.nan
    rte = translation_error(T[:3, 3], pair.T_target_source[:3, 3]) if T is not None else math.nan
    if method.network is not None:
        precision, recall, f1 = precision_recall_f1(pair.labels, probability, threshold)
    else:
        precision = recall = f1 = math.nan
    return PairResult(
        pair=pair.name,
        method=key,
        success=registration_success(T, pair.T_target_source, pair.rre_max, pair.rte_max),
        rre_deg=float(rre),
        rte=float(rte),
        seconds=seconds + network_seconds,
        network_seconds=network_seconds,
        num_input=len(given),
        input_inlier_ratio=float(pair.labels[given].mean()) if len(given) else 0.0,
        estimator=estimate.estimator,
        reason=estimate.reason,
        ransac_validations=validations,
        ransac_hypotheses=hypotheses,
        precision=precision,
        recall=recall,
        f1=f1,
    )


def _predict(predictor: SupportsPredict, pair: CorrespondencePair) -> tuple[np.ndarray, float]:
    start = time.perf_counter()
    item = correspondence_input(
        pair.source.astype(np.float64), pair.target.astype(np.float64), pair.voxel_size
    )
    probability = np.asarray(predictor.predict([item])[0], dtype=np.float64)
    seconds = time.perf_counter() - start
    if probability.shape != (len(pair.labels),) or not np.all(np.isfinite(probability)):
        raise ValueError(
            f"predictor returned a bad probability array for {pair.name}: shape {probability.shape}"
        )
    return np.clip(probability, 0.0, 1.0), seconds


def _nanmean(values) -> float:
    values = np.asarray([v for v in values if v is not None], dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else math.nan


def _nanmedian(values) -> float:
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if len(values) else math.nan


def _summarize(key: str, results: Sequence[PairResult]) -> MethodSummary:
    good = [r for r in results if r.success]
    return MethodSummary(
        method=key,
        label=METHODS[key].label,
        pairs=len(results),
        success_rate=float(np.mean([r.success for r in results])) if results else math.nan,
        rre_mean_success=_nanmean([r.rre_deg for r in good]),
        rte_mean_success=_nanmean([r.rte for r in good]),
        rre_median=_nanmedian([r.rre_deg for r in results]),
        rte_median=_nanmedian([r.rte for r in results]),
        seconds_mean=_nanmean([r.seconds for r in results]),
        seconds_median=_nanmedian([r.seconds for r in results]),
        input_inlier_ratio_mean=_nanmean([r.input_inlier_ratio for r in results]),
        precision=_nanmean([r.precision for r in results]),
        recall=_nanmean([r.recall for r in results]),
        f1=_nanmean([r.f1 for r in results]),
        safeguard_rate=float(np.mean([METHODS[key].estimator != r.estimator for r in results]))
        if results
        else 0.0,
        ransac_validations_mean=_nanmean([r.ransac_validations for r in results]),
        ransac_hypotheses_mean=_nanmean([r.ransac_hypotheses for r in results]),
    )


def evaluate(
    pairs: Sequence[CorrespondencePair] | Mapping[str, Sequence[CorrespondencePair]],
    predictor: SupportsPredict | None = None,
    baseline_predictor: SupportsPredict | None = None,
    methods: Sequence[str] = tuple(METHODS),
    out_dir: str | os.PathLike = "docs/results",
    *,
    threshold: float = 0.5,
    network_thresholds: Mapping[str, float] | None = None,
    calibration: Mapping | None = None,
    pair_limits: Mapping[str, int] | None = None,
    count_ransac_validations: bool = True,
    seed: int | None = 0,
    command: str | None = None,
    progress: bool = True,
) -> RegistrationEvaluation:
    """Run the Table-3 rows on every pair; write the Markdown table, JSON and the Fig.-6 picture.

    Args:
        pairs: a list of ``CorrespondencePair`` (one dataset, named "synthetic"), or a mapping dataset name
            -> list (e.g. ``{"synthetic test": ..., "real (reg3d)": ...}``); each gets its own table.
        predictor: our 6D network (anything with ``predict``); rows with ``network="ours"`` need it.
        baseline_predictor: the Yi et al. network; the ``"yi"`` row needs it.
        methods: ``METHODS`` keys, in table order. Rows whose predictor is missing are skipped (listed).
        out_dir: folder for ``registration.md``, ``registration.json``, ``registration_fig6.png``.
        threshold: network inlier threshold in [0, 1].
        network_thresholds: per network (``"ours"``, ``"yi"``) a threshold replacing ``threshold`` (the served
            model's calibrated one, ``pipelines.registration.default_threshold``).
        calibration: the checkpoint's ``calibration`` metadata of ``predictor`` (temperature, shift); when given,
            the expected calibration error of "ours" before (the calibration undone) and after is reported per
            dataset, with a reliability diagram ``registration_reliability.png``.
        pair_limits: method key -> run it on the first K pairs of each dataset only (the slow 4M RANSAC).
        count_ransac_validations: parse Open3D's debug log for the validations RANSAC ran.
        seed: Open3D's random seed before each estimate (None: unseeded).
        command: the command line, printed in the Markdown.
        progress: tqdm bar per dataset.

    Returns:
        :class:`RegistrationEvaluation`.

    Raises:
        ValueError: unknown method, no pairs, bad threshold or limits, or a predictor returning bad arrays.
    """
    datasets = dict(pairs) if isinstance(pairs, Mapping) else {"synthetic": list(pairs)}
    if not datasets or any(len(v) == 0 for v in datasets.values()):
        raise ValueError("pairs must hold at least one pair per dataset")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"methods must be a non-empty subset of {list(METHODS)}, got {list(methods)}")
    thresholds = {"ours": float(threshold), "yi": float(threshold), **dict(network_thresholds or {})}
    if any(not 0.0 <= t <= 1.0 for t in thresholds.values()):
        raise ValueError(f"thresholds must lie in [0, 1], got {thresholds}")
    limits = dict(pair_limits or {})
    if any(m not in METHODS or int(k) < 1 for m, k in limits.items()):
        raise ValueError(f"pair_limits must map METHODS keys to positive counts, got {limits}")
    predictors = {"ours": predictor, "yi": baseline_predictor}
    skipped = {
        m: f"no {METHODS[m].network} predictor"
        for m in methods
        if METHODS[m].network is not None and predictors[METHODS[m].network] is None
    }
    run = [m for m in methods if m not in skipped]
    networks = sorted({METHODS[m].network for m in run} - {None})

    results: dict[str, list[PairResult]] = {}
    probabilities: dict[str, dict[str, list[np.ndarray]]] = {}
    for dataset, items in datasets.items():
        results[dataset] = []
        probabilities[dataset] = {network: [] for network in networks}
        for network in networks:  # one untimed warm-up call per network
            _predict(predictors[network], items[0])
        for index, pair in enumerate(tqdm(items, desc=f"registration eval: {dataset}", disable=not progress)):
            outputs = {network: _predict(predictors[network], pair) for network in networks}
            for network, (probability, _) in outputs.items():
                probabilities[dataset][network].append(probability)
            for key in run:
                if index >= limits.get(key, len(items)):
                    continue
                network = METHODS[key].network
                probability, seconds = outputs[network] if network else (None, 0.0)
                results[dataset].append(_run_method(pair, key, probability, seconds,
                                                    thresholds.get(network, threshold), seed,
                                                    count_ransac_validations))

    summaries = {
        dataset: {key: _summarize(key, [r for r in results[dataset] if r.method == key]) for key in run}
        for dataset in datasets
    }
    feature_seconds = {d: _nanmean([p.feature_seconds for p in items]) for d, items in datasets.items()}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_path = None
    if "ours" in networks:
        first = next(iter(datasets))
        figure_path = plot_filtering(
            datasets[first],
            probabilities[first]["ours"],
            out_dir / "registration_fig6.png",
            threshold=thresholds["ours"],
        )
    calibration_summary = None
    if calibration is not None and "ours" in networks:
        calibration_summary = _calibration_summary(datasets, probabilities, calibration,
                                                   out_dir / "registration_reliability.png")
    evaluation = RegistrationEvaluation(
        summaries=summaries,
        results=results,
        feature_seconds=feature_seconds,
        skipped=skipped,
        markdown_path=out_dir / "registration.md",
        json_path=out_dir / "registration.json",
        figure_path=figure_path,
        calibration=calibration_summary,
    )
    _write_json(evaluation, datasets, thresholds, command)
    _write_markdown(evaluation, datasets, thresholds, command)
    return evaluation


def _calibration_summary(datasets, probabilities, calibration: Mapping, path: Path) -> dict:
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


# ---------------------------------------------------------------------------------------------- outputs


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


def _write_json(evaluation: RegistrationEvaluation, datasets, thresholds: Mapping[str, float],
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
    "ratio, capped at the row's budget (4M or 100k)."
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


def _write_markdown(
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


# ---------------------------------------------------------------------------------------------- splits


def main_with_predictors(
    predictor: SupportsPredict | None,
    baseline_predictor: SupportsPredict | None,
    *,
    test_path="data_cache/registration/test.npz",
    out_dir="docs/results",
    real_root=None,
    max_pairs: int | None = None,
    methods: Sequence[str] = tuple(METHODS),
    pair_limits: Mapping[str, int] | None = None,
    command: str | None = None,
    meta: Mapping | None = None,
) -> RegistrationEvaluation:
    """Evaluate on the synthetic test split and the real reg3d pairs (``hdconv eval registration`` runs it).

    Args:
        predictor, baseline_predictor: as in :func:`evaluate`.
        test_path: the test split written by ``python -m hdcore.data.registration --split test``.
        out_dir: output folder. real_root: ``../shared/data/real`` by default; ``""`` skips the real pairs.
        max_pairs: use the first pairs of the test split only. methods, pair_limits: as in :func:`evaluate`.
        command: printed in the Markdown.
        meta: the checkpoint metadata of ``predictor``: "ours" then runs at its served threshold
            (``default_threshold``) and its calibration is reported.
    """
    test = load_pairs(test_path)[: max_pairs or None]
    datasets = {f"synthetic test ({Path(test_path).name})": test}
    if real_root != "":
        datasets["real (reg3d)"] = load_real_pairs(real_root)
    return evaluate(
        datasets,
        predictor,
        baseline_predictor,
        methods=methods,
        out_dir=out_dir,
        pair_limits=pair_limits,
        command=command or "hdconv eval registration",
        network_thresholds={"ours": default_threshold(meta)} if meta is not None else None,
        calibration=(meta or {}).get("calibration"),
    )

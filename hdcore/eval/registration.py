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
``out_dir`` (:mod:`hdcore.eval.registration_report`); :func:`load_real_pairs` reads ``../shared/data/real/reg3d``
(each pair with its own voxel size and thresholds). The rows and result records are
:mod:`hdcore.eval.registration_results`, the RANSAC validation count :mod:`hdcore.eval.ransac_log`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hdcore.data.registration import CorrespondencePair, make_correspondence_pair
from hdcore.data.registration_io import load_pairs
from hdcore.eval.ransac_log import open3d_debug_log, ransac_hypotheses, ransac_validations
from hdcore.eval.registration_report import calibration_summary as report_calibration
from hdcore.eval.registration_report import plot_filtering, write_json, write_markdown
from hdcore.eval.registration_results import (
    METHODS,
    MethodSummary,
    PairResult,
    RegistrationEvaluation,
    SupportsPredict,
)
from hdcore.geometry.errors import registration_success, rotation_error_deg, translation_error
from hdcore.metrics import precision_recall_f1
from hdcore.pipelines.registration import (
    DISTANCE_VOXELS,
    correspondence_input,
    default_threshold,
    estimate_transform,
)

__all__ = ["DEFAULT_REAL_ROOT", "evaluate", "load_real_pairs", "main_with_predictors"]

DEFAULT_REAL_ROOT = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"  # ../shared/data/real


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


# ---------------------------------------------------------------------------------------------- running


def _run_method(pair: CorrespondencePair, key: str, probability, network_seconds, threshold, seed, count):
    method = METHODS[key]
    source = pair.source.astype(np.float64)
    target = pair.target.astype(np.float64)
    if probability is None:
        probability = np.ones(len(source))
    uses_ransac = method.estimator in ("ransac", "procrustes")
    log: list[str] = []
    with open3d_debug_log() if (count and uses_ransac) else contextlib.nullcontext(log) as log:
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
        validations = ransac_validations(log)
        if estimate.transform is not None:
            T = estimate.transform
            residual = np.linalg.norm(source[given] @ T[:3, :3].T + T[:3, 3] - target[given], axis=1)
            ratio = float(np.mean(residual < DISTANCE_VOXELS * pair.voxel_size))
            hypotheses = ransac_hypotheses(ratio, method.ransac_iterations)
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
        pair.source.astype(np.float64), pair.target.astype(np.float64), pair.voxel_size,
        features=getattr(predictor, "input_features", None),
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
        calibration_summary = report_calibration(datasets, probabilities, calibration,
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
    write_json(evaluation, datasets, thresholds, command)
    write_markdown(evaluation, datasets, thresholds, command)
    return evaluation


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
        test_path: the test split written by ``hdconv data registration --split test``.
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

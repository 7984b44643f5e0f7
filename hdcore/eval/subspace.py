"""Line and plane detection evaluation in the layout of the seed paper's Tables 1 and 2, and Figs. 3-4.

:func:`evaluate` draws a fixed test set per D (``samples`` per D from :data:`TEST_SEED`, a seed no training
run uses), runs every method's predictor on each sample, and reports per method and D the DESIGN.md
metrics (MSE + failed count, F1, AP; precision and recall too) and the inference time per sample, beside
the paper's numbers where they are sourced (:data:`PAPER_RESULTS`). It writes ``<kind>.md``,
``<kind>.json`` and, for lines with D = 16 evaluated, ``line_fig3.png`` (Fig. 3) under ``out_dir``.
Fig. 4 (validation precision / recall / F1 per epoch) is ``hdcore.training.plots.plot_training_curves``.

Plots use matplotlib's object API (``matplotlib.figure.Figure``), so importing this module selects no
backend and touches no global pyplot state.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

import numpy as np
import torch
from matplotlib.figure import Figure
from tqdm import tqdm

from hdcore.data.subspace import (
    SHIFTED_TEST_SEED,
    SUBSPACE_COUNTS,
    SUBSPACE_RANK,
    TEST_SEED,
    generate_sample,
    shifted_placement,
)
from hdcore.eval.subspace_metrics import AggregateMetrics, SampleMetrics, average_metrics, sample_metrics
from hdcore.inference import NetworkInput
from hdcore.pipelines.subspace import fit_subspace, subspace_input
from hdcore.tasks import SUBSPACE_DIMS
from hdcore.training.plots import METHOD_NAMES, ordered_methods

__all__ = [
    "PAPER_RESULTS",
    "TEST_SEED",
    "MethodResult",
    "SubspaceEvaluation",
    "evaluate",
    "rewrite_markdown",
]


# The paper's Tables 1 (line) and 2 (plane): PAPER_RESULTS[kind][method][D][metric]. Only what could be
# sourced is filled in: our method's F1, as quoted by issue 3 from the paper. The baselines' numbers and
# the paper's MSE and AP could not be found in the stored references; they print as "n/s" (not sourced).
_PAPER_F1 = {"line": (0.998, 0.999, 0.999, 0.994, 0.669), "plane": (0.991, 0.998, 0.951, 0.304, 0.138)}  # per SUBSPACE_DIMS
PAPER_RESULTS: Mapping[str, Mapping[str, Mapping[int, Mapping[str, float]]]] = MappingProxyType(
    {kind: {"ours": {d: {"f1": f1} for d, f1 in zip(SUBSPACE_DIMS, values, strict=True)}}
     for kind, values in _PAPER_F1.items()}
)

_TABLE_NUMBER = {"line": 1, "plane": 2}
_FIGURE_DIMENSION = 16  # Fig. 3 shows a 16D line


class SupportsPredict(Protocol):
    """Anything with ``predict(list[NetworkInput]) -> list[float [N_i] probabilities]`` (e.g. Predictor)."""

    def predict(self, items: list[NetworkInput]) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class MethodResult:
    """One method at one D.

    Attributes:
        metrics: the DESIGN.md metrics averaged over the test samples.
        time_ms_median: median wall time of one ``predict([sample])`` call, milliseconds.
        time_ms_mean: mean of the same.
    """

    metrics: AggregateMetrics
    time_ms_median: float
    time_ms_mean: float

    def to_dict(self) -> dict:
        """JSON-ready dict: the metrics' fields plus the timings."""
        return {
            **self.metrics.to_dict(),
            "time_ms_median": self.time_ms_median,
            "time_ms_mean": self.time_ms_mean,
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> MethodResult:
        """Inverse of :meth:`to_dict` (reads a written ``<kind>.json``)."""
        values = dict(values)
        median, mean = float(values.pop("time_ms_median")), float(values.pop("time_ms_mean"))
        return cls(AggregateMetrics(**values), median, mean)


@dataclass(frozen=True)
class SubspaceEvaluation:
    """What :func:`evaluate` measured and wrote.

    Attributes:
        kind: ``"line"`` or ``"plane"``.
        samples: test samples per D.
        seed: test-set seed.
        results: ``results[D][method]``, a :class:`MethodResult` (methods without a predictor at D absent).
        markdown_path: the written table.
        json_path: the written JSON.
        figure_path: the Fig.-3 PNG, or None when not drawn.
        shifted: ``shifted[D][method]`` on the placement-shifted test set (empty when not evaluated).
    """

    kind: str
    samples: int
    seed: int
    results: Mapping[int, Mapping[str, MethodResult]]
    markdown_path: Path
    json_path: Path
    figure_path: Path | None = field(default=None)
    shifted: Mapping[int, Mapping[str, MethodResult]] = field(default_factory=dict)


def _predictor_for(
    value: SupportsPredict | Mapping[int, SupportsPredict], dimension: int
) -> SupportsPredict | None:
    if isinstance(value, Mapping):
        return value.get(dimension)
    own = getattr(value, "dimension", None)
    if own is None:
        raise ValueError("predictors: a value must map D -> predictor, or be a predictor with a `dimension`")
    return value if own == dimension else None


def _check_probability(probability: np.ndarray, count: int, method: str, dimension: int) -> np.ndarray:
    probability = np.asarray(probability, dtype=np.float64)
    if probability.shape != (count,) or not np.all(np.isfinite(probability)):
        raise ValueError(
            f"predictors[{method!r}] at D = {dimension} returned a bad probability array "
            f"(shape {probability.shape}, expected ({count},), finite)"
        )
    return probability


def _describe_input(predictor) -> str:
    """What a predictor's network sees besides the voxel coordinates, in words (for the tables)."""
    features = getattr(predictor, "input_features", None)
    channels = getattr(predictor, "in_channels", 1)
    if features is not None and "neighbour_radii" in features:
        radii = ", ".join(f"{r:g}" for r in features["neighbour_radii"])
        text = f"ones + log(1 + neighbour counts within {radii})"
    else:
        text = {1: "ones (occupancy)", 2: "ones + radial 3|x|^2/D"}.get(channels, f"ones + coordinates ({channels})")
    shifts = getattr(predictor, "grid_shifts", 1)
    return text + (f", {shifts} grids" if shifts > 1 else ", 1 grid")


def _evaluate_set(kind: str, dimension: int, active: Mapping[str, SupportsPredict], samples: int, seed: int,
                  placement_of, threshold: float, progress: bool, figure_inputs: tuple | None,
                  label: str = "spec") -> tuple[dict[str, MethodResult], tuple | None]:
    """Every active method on one test set at one D: sample i from ``default_rng([seed, i])`` with placement
    ``placement_of(i)``. Returns the per-method results and the Fig.-3 inputs (first 16-D line spec sample)."""
    rank = SUBSPACE_RANK[kind]
    per_method: dict[str, list[SampleMetrics]] = {name: [] for name in active}
    times: dict[str, list[float]] = {name: [] for name in active}
    for index in tqdm(range(samples), desc=f"{kind} {dimension}D {label}", disable=not progress):
        sample = generate_sample(kind, dimension, np.random.default_rng([seed, index]), placement=placement_of(index))
        # One network input per input kind (see subspace_input), shared by the methods; the time to build it is
        # charged to every method that uses it (neighbourhood features cost more than voxelization).
        items: dict[tuple, tuple] = {}
        probabilities: dict[str, np.ndarray] = {}
        for name, predictor in active.items():
            channels = getattr(predictor, "in_channels", 1)
            features = getattr(predictor, "input_features", None)
            key = (channels, json.dumps(features, sort_keys=True))
            if key not in items:
                start = time.perf_counter()
                item = subspace_input(sample.points, channels, features=features)
                items[key] = (item, time.perf_counter() - start)
            item, build_s = items[key]
            if index == 0:
                predictor.predict([item])  # warm-up: allocator, lazy init, caches
            start = time.perf_counter()
            (probability,) = predictor.predict([item])
            times[name].append((time.perf_counter() - start + build_s) * 1e3)
            probability = _check_probability(probability, len(sample.points), name, dimension)
            probabilities[name] = probability
            per_method[name].append(
                sample_metrics(sample.labels, probability, sample.points, sample.clean_inliers, rank, threshold)
            )
        if label == "spec" and kind == "line" and dimension == _FIGURE_DIMENSION and index == 0:
            figure_inputs = (sample, probabilities)
    results = {
        name: MethodResult(
            metrics=average_metrics(per_method[name]),
            time_ms_median=float(np.median(times[name])),
            time_ms_mean=float(np.mean(times[name])),
        )
        for name in active
    }
    return results, figure_inputs


def evaluate(
    kind: str,
    dims: Sequence[int],
    predictors: Mapping[str, SupportsPredict | Mapping[int, SupportsPredict]],
    samples: int = 100,
    seed: int = TEST_SEED,
    out_dir: str | os.PathLike = "docs/results",
    *,
    threshold: float = 0.5,
    command: str | None = None,
    progress: bool = True,
    merge: bool = False,
    shifted_samples: int = 0,
) -> SubspaceEvaluation:
    """Evaluate line or plane detectors on a fixed synthetic test set; write Tables 1-2 and Fig. 3.

    For each D, test sample i is ``generate_sample(kind, D, default_rng([seed, i]))``; every method sees
    the same samples. Each sample is one ``predict([subspace_input(points)])`` call, timed after one
    untimed warm-up call per method and D, so the time is the per-sample latency of a single request
    (building the input, neighbourhood features included, counts).

    Beside the spec's test set, ``shifted_samples`` placement-shifted samples per D (sample i from
    ``default_rng([SHIFTED_TEST_SEED, i])`` with placement ``shifted_placement(i)``: origin uniform in the whole
    cube, or in a corner region) measure whether a detector finds the subspace wherever it lies; they fill the
    tables' *placement-shifted* columns.

    Args:
        kind: ``"line"`` or ``"plane"``.
        dims: dimensions to evaluate, each in the counts table (4, 8, 16, 24, 32).
        predictors: method name (:data:`METHOD_NAMES` keys, others allowed) -> either a mapping
            D -> predictor or one predictor with a ``dimension`` attribute. A method without a predictor
            at some D is left out there ("—" in the table).
        samples: spec test samples per D, >= 1; 0 with ``merge`` keeps the spec results of the existing JSON
            and evaluates only the placement-shifted set.
        seed: test-set seed; the default :data:`TEST_SEED` is reserved for evaluation.
        out_dir: folder for ``<kind>.md``, ``<kind>.json`` and ``line_fig3.png``; created if missing.
        threshold: inlier decision threshold for F1 / precision / recall / MSE.
        command: the command line that produced the results, printed in the Markdown.
        progress: show a tqdm bar per D.
        merge: keep what an existing ``<kind>.json`` in ``out_dir`` (same seed and threshold) holds beyond this
            run: other dimensions, the other test set, and at the dimensions run now the rows of methods not in
            ``predictors`` (a method run now replaces its rows and its ``_1grid`` variant's), e.g. after
            retraining one checkpoint; the tables then list every command that contributed and what it evaluated.
        shifted_samples: placement-shifted test samples per D (0: none; with ``merge`` the existing ones stay).

    Returns:
        :class:`SubspaceEvaluation`.
    """
    if kind not in SUBSPACE_RANK:
        raise ValueError(f"kind must be one of {sorted(SUBSPACE_RANK)}, got {kind!r}")
    dims = [int(d) for d in dims]
    bad = [d for d in dims if d not in SUBSPACE_COUNTS[kind]]
    if not dims or bad:
        raise ValueError(f"dims must be a non-empty subset of {sorted(SUBSPACE_COUNTS[kind])}, got {dims}")
    if not predictors:
        raise ValueError("predictors must name at least one method")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < (0 if merge else 1):
        raise ValueError(f"samples must be an integer >= 1 (>= 0 with merge), got {samples!r}")
    if isinstance(shifted_samples, bool) or not isinstance(shifted_samples, int) or shifted_samples < 0:
        raise ValueError(f"shifted_samples must be an integer >= 0, got {shifted_samples!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    results: dict[int, dict[str, MethodResult]] = {}
    shifted: dict[int, dict[str, MethodResult]] = {}
    inputs: dict[int, dict[str, str]] = {}
    figure_inputs: tuple | None = None
    for dimension in dims:
        active = {
            name: p
            for name, value in predictors.items()
            if (p := _predictor_for(value, dimension)) is not None
        }
        inputs[dimension] = {name: _describe_input(p) for name, p in active.items() if name in ("ours", "paper")}
        if samples:
            results[dimension], figure_inputs = _evaluate_set(
                kind, dimension, active, samples, seed, lambda index: "spec", threshold, progress, figure_inputs)
        if shifted_samples:
            shifted[dimension], _ = _evaluate_set(
                kind, dimension, active, shifted_samples, SHIFTED_TEST_SEED, shifted_placement, threshold, progress,
                None, label="shifted")

    markdown_path = out_dir / f"{kind}.md"
    json_path = out_dir / f"{kind}.json"
    methods = ordered_methods(predictors)
    sets = [name for name, n in (("spec", samples), ("shifted", shifted_samples)) if n]
    families = {m.removesuffix("_1grid") for m in predictors}
    commands = [{"command": command, "dims": dims, "sets": sets, "methods": sorted(families)}]
    if merge and json_path.exists():
        previous = json.loads(json_path.read_text())
        # Sample counts may differ per D (each result records its own); seed and threshold must not.
        checks = [("threshold", threshold)] + ([("seed", seed)] if samples else [])
        for key, value in checks:
            if previous.get(key) != value:
                raise ValueError(f"cannot merge into {json_path}: its {key} is {previous.get(key)!r}, not {value!r}")
        if not samples:
            seed = int(previous["seed"])
        samples = samples or int(previous["samples"])
        for mine, theirs in ((results, previous["results"]),
                             (shifted, previous.get("shifted", {}).get("results", {}))):
            for d, per in theirs.items():
                # Rows of methods not run now stay; a method run now replaces its own rows and its one-grid
                # variant's ("ours" drops a stale "ours_1grid" when its new checkpoint runs a single grid).
                fresh = mine.get(int(d), {})
                run_now = {m.removesuffix("_1grid") for m in fresh} if int(d) in mine else set()
                kept = {m: MethodResult.from_dict(v) for m, v in per.items() if m.removesuffix("_1grid") not in run_now}
                mine[int(d)] = {**kept, **fresh}
        for d, per in previous.get("inputs", {}).items():
            inputs[int(d)] = {**per, **inputs.get(int(d), {})}
        earlier = previous.get("commands") or [{"command": previous.get("command"), "dims": sorted(results)}]
        # An earlier command's (test set, D) is superseded only where this run re-evaluated every method it had.
        superseded = {(x, d) for x, table in (("spec", previous["results"]),
                                              ("shifted", previous.get("shifted", {}).get("results", {})))
                      for d, per in table.items() if x in sets and int(d) in dims
                      and {m.removesuffix("_1grid") for m in per} <= families}
        kept = []
        for c in earlier:  # what each earlier command still contributes
            # ... nothing where this run re-evaluated every method that command did (it records them since issue 20)
            redone = "methods" in c and set(c["methods"]) <= families
            pairs = [(x, d) for x in c.get("sets", ["spec"]) for d in c["dims"]
                     if (x, str(d)) not in superseded and not (redone and x in sets and d in dims)]
            if pairs:
                kept.append({"command": c["command"], "dims": sorted({d for _, d in pairs}),
                             "sets": [x for x in ("spec", "shifted") if any(p[0] == x for p in pairs)],
                             **({"methods": c["methods"]} if "methods" in c else {})})
        commands = kept + commands
        methods += [m for table in (results, shifted) for per in table.values() for m in per if m not in methods]
        methods = [m for m in METHOD_NAMES if m in methods] + [m for m in methods if m not in METHOD_NAMES]
        dims = sorted(set(results) | set(shifted))
    tables = _Tables(kind, dims, results, shifted, samples, seed, threshold, commands)
    markdown_path.write_text(_markdown(tables, methods, inputs))
    data = _json(tables)
    data["inputs"] = {str(d): inputs[d] for d in sorted(inputs)}
    json_path.write_text(json.dumps(data, indent=2) + "\n")
    figure_path = None
    if figure_inputs is not None and "ours" in predictors:  # a run of other methods alone keeps the figure
        figure_path = out_dir / "line_fig3.png"
        _plot_line_figure(*figure_inputs, methods, threshold, figure_path)
    return SubspaceEvaluation(kind, samples, seed, results, markdown_path, json_path, figure_path, shifted)


def _counts(results: Mapping[int, Mapping[str, MethodResult]], default: int) -> str:
    """Samples per D of a result table: "100", or "100 (8 at 24D, 32D; 5 for Paper protocol at 4D, 8D)"."""
    rows = [(d, m, r.metrics.samples) for d, per in sorted(results.items()) for m, r in per.items()]
    if not rows:
        return str(default)
    counts = [n for _, _, n in rows]
    common = max(set(counts), key=lambda n: (counts.count(n), n))  # ties: the larger count
    groups: dict[tuple[int, str | None], list[int]] = {}
    for d in sorted(results):
        per_d = [r.metrics.samples for r in results[d].values()]
        if not per_d:
            continue
        usual = max(set(per_d), key=lambda n: (per_d.count(n), n))  # this D's count for most methods
        for m, r in results[d].items():
            n = r.metrics.samples
            key = (n, None) if n == usual else (n, m)
            if n != common and d not in groups.setdefault(key, []):
                groups[key].append(d)
    odd = [f"{n}{'' if m is None else ' for ' + METHOD_NAMES.get(m, m)} at " + ", ".join(f"{d}D" for d in ds)
           for (n, m), ds in groups.items()]
    return str(common) + (f" ({'; '.join(odd)})" if odd else "")


def rewrite_markdown(json_path: str | os.PathLike) -> Path:
    """Render ``<kind>.md`` again from a written ``<kind>.json`` (same folder), without evaluating anything."""
    json_path = Path(json_path)
    data = json.loads(json_path.read_text())
    table = {int(d): {m: MethodResult.from_dict(v) for m, v in per.items()} for d, per in data["results"].items()}
    moved = {int(d): {m: MethodResult.from_dict(v) for m, v in per.items()}
             for d, per in data.get("shifted", {}).get("results", {}).items()}
    dims = sorted(set(table) | set(moved))
    methods = [m for table_ in (table, moved) for per in table_.values() for m in per]
    methods = [m for m in METHOD_NAMES if m in methods] + sorted({m for m in methods if m not in METHOD_NAMES})
    inputs = {int(d): per for d, per in data.get("inputs", {}).items()}
    path = json_path.with_suffix(".md")
    tables = _Tables(data["kind"], dims, table, moved, data["samples"], data["seed"], data["threshold"],
                     data["commands"])
    path.write_text(_markdown(tables, methods, inputs))
    return path


def _fmt(value: float | None, digits: int = 3) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _fmt_mse(value: float | None) -> str:
    return "—" if value is None else f"{value:.2e}"


def _paper(kind: str, method: str, dimension: int, metric: str) -> str:
    value = PAPER_RESULTS.get(kind, {}).get(method, {}).get(dimension, {}).get(metric)
    if value is None:
        return "n/s"
    return _fmt_mse(value) if metric == "mse" else _fmt(value)


def _hardware() -> str:
    return (
        f"{platform.machine()} {platform.processor() or platform.system()}, {os.cpu_count()} logical CPUs, "
        f"torch {torch.__version__} with {torch.get_num_threads()} intra-op threads, "
        f"CUDA {'available' if torch.cuda.is_available() else 'not used'}"
    )


@dataclass(frozen=True)
class _Tables:
    """What the Markdown and the JSON of one evaluation are written from."""

    kind: str
    dims: list[int]
    results: Mapping[int, Mapping[str, MethodResult]]
    shifted: Mapping[int, Mapping[str, MethodResult]]
    samples: int
    seed: int
    threshold: float
    commands: list[dict]


def _markdown(tables: _Tables, methods: list[str], inputs: Mapping[int, Mapping[str, str]] | None = None) -> str:
    kind, dims, samples, seed, threshold, commands = (tables.kind, tables.dims, tables.samples, tables.seed,
                                                      tables.threshold, tables.commands)
    results, shifted = tables.results, tables.shifted
    name = METHOD_NAMES.get
    results = {d: results.get(d, {}) for d in dims}
    shifted = {d: shifted.get(d, {}) for d in dims}
    lines = [
        f"# {kind.capitalize()} detection (seed paper, Table {_TABLE_NUMBER[kind]})",
        "",
        (
            f"Test set: {_counts(results, samples)} samples per D, sample i drawn from "
            f"`numpy.random.default_rng([{seed}, i])` by "
            "`hdcore.data.subspace.generate_sample` (DESIGN.md spec); this seed is never used in training."
        ),
        (
            "Metrics as DESIGN.md defines them, averaged over samples; "
            f"inliers at probability >= {threshold}. "
            "MSE is the mean over the samples that did not fail; *failed* counts samples with fewer than "
            f"{SUBSPACE_RANK[kind] + 1} predicted inliers. Time: median wall time of one single-sample "
            "`Predictor.predict` call, building the network input (voxelization, neighbourhood features) included."
        ),
        f"Hardware: {_hardware()}.",
        "",
        (
            "Paper numbers: only our method's F1 is sourced (issue 3, quoting the paper); "
            "the baselines' numbers "
            "and the paper's MSE and AP could not be found in our references and show as *n/s* (not sourced)."
        ),
    ]
    ensembled = [d for d in dims if "ours_1grid" in results[d] or "ours_1grid" in shifted[d]]
    if ensembled:
        lines += ["", (
            "At " + ", ".join(f"{d}D" for d in ensembled) + " our checkpoints average the logits of several shifted "
            "quantization grids (how many per D: the inputs line below; checkpoint metadata `inference`, "
            "`Predictor(grid_shifts=...)`); the row *Ours, one grid* is the same network on the plain grid only, as "
            "the paper runs it.")]
    if any(shifted.values()):
        lines += ["", (
            f"Placement-shifted test set ({_counts(shifted, 0)} samples per D): sample i from "
            f"`numpy.random.default_rng([{SHIFTED_TEST_SEED}, i])` (a seed no training run uses), the spec in every "
            "respect but where the subspace lies: for even i its origin is uniform in the whole cube [-1, 1]^D "
            "(`placement=\"wide\"`), for odd i each |c_i| is uniform in [0.5, 1] with a random sign (a corner "
            "region, `placement=\"corner\"`). Under the spec the inliers lie nearer the cube's centre than the "
            "outliers; here they do not, so a detector that learnt where the spec puts its subspaces fails here. "
            "*worst* is the smaller of the two F1.")]
    inputs = inputs or {}
    for method in ("ours", "paper"):
        described = {d: inputs.get(d, {}).get(method) for d in dims}
        described = {d: v for d, v in described.items() if v}
        if described:
            groups: dict[str, list[int]] = {}
            for d, v in described.items():
                groups.setdefault(v, []).append(d)
            lines += ["", f"Inputs of *{name(method, method)}* beside the voxel coordinates: " + "; ".join(
                ", ".join(f"{d}D" for d in ds) + f": {v}" for v, ds in groups.items()) + "."]
    if "paper" in methods:
        lines += ["", (
            "*Paper protocol*: occupancy-only nets as the paper runs them (one grid, trained on the spec's "
            "placements): the bundled checkpoints where they take occupancy only, else the last occupancy-only "
            "checkpoints (commit c56bffc; `bash scripts/paper_protocol_checkpoints.sh` extracts them to runs/paper).")]
    shown = [c for c in commands if c["command"]]

    def what(c: dict) -> str:
        return ", ".join(f"{d}D" for d in c["dims"]) + " (" + ", ".join(c.get("sets", ["spec"])) + ")"
    if len(shown) == 1 and len(commands) == 1:
        lines += ["", f"Reproduce: `{shown[0]['command']}`"]
    elif shown:
        lines += ["", "Reproduce (run in this order; each later run re-evaluated only its dimensions and test sets):"]
        lines += [f"- `{c['command']}`: " + what(c) for c in shown]
    if any(shifted.values()):
        lines += ["", "## F1 by dimension: spec / placement-shifted / worst (paper)", ""]
        lines += ["| Method | " + " | ".join(f"{d}D" for d in dims) + " |", "| --- |" + " --- |" * len(dims)]
        for method in methods:
            cells = []
            for d in dims:
                a, b = results[d].get(method), shifted[d].get(method)
                worst = None if a is None or b is None else min(a.metrics.f1, b.metrics.f1)
                cells.append(f"{_fmt(a and a.metrics.f1)} / {_fmt(b and b.metrics.f1)} / **{_fmt(worst)}** "
                             f"({_paper(kind, method, d, 'f1')})")
            lines.append(f"| {name(method, method)} | " + " | ".join(cells) + " |")
    lines += ["", "## F1 by dimension, spec test set (ours / paper)", ""]
    lines += ["| Method | " + " | ".join(f"{d}D" for d in dims) + " |", "| --- |" + " --- |" * len(dims)]
    for method in methods:
        cells = []
        for d in dims:
            result = results[d].get(method)
            ours = "—" if result is None else _fmt(result.metrics.f1)
            cells.append(f"{ours} / {_paper(kind, method, d, 'f1')}")
        lines.append(f"| {name(method, method)} | " + " | ".join(cells) + " |")
    for d in dims:
        inliers, total = SUBSPACE_COUNTS[kind][d]
        lines += [
            "",
            f"## {d}D: {inliers:,} inliers / {total:,} points ({100 * inliers / total:.3g} %)",
            "",
            (
                "| Method | MSE | MSE (paper) | failed | F1 | F1 (paper) | AP | AP (paper) "
                "| precision | recall "
                "| time / sample (ms) "
                "| F1 shifted | AP shifted | failed shifted |"
            ),
            "| --- |" + " ---: |" * 13,
        ]
        for method in methods:
            result = results[d].get(method)
            moved = shifted[d].get(method)
            paper = [_paper(kind, method, d, m) for m in ("mse", "f1", "ap")]
            tail = "— | — | —" if moved is None else (
                f"{_fmt(moved.metrics.f1)} | {_fmt(moved.metrics.average_precision)} | {moved.metrics.failed}")
            if result is None:
                lines.append(
                    f"| {name(method, method)} | — | {paper[0]} | — | — "
                    f"| {paper[1]} | — | {paper[2]} "
                    f"| — | — | — | {tail} |"
                )
                continue
            m = result.metrics
            lines.append(
                f"| {name(method, method)} | {_fmt_mse(m.mse)} | {paper[0]} | {m.failed} "
                f"| {_fmt(m.f1)} | {paper[1]} "
                f"| {_fmt(m.average_precision)} | {paper[2]} | {_fmt(m.precision)} | {_fmt(m.recall)} "
                f"| {result.time_ms_median:.1f} | {tail} |"
            )
    return "\n".join(lines) + "\n"


def _json(tables: _Tables) -> dict:
    kind, dims, results, shifted = tables.kind, tables.dims, tables.results, tables.shifted
    paper = PAPER_RESULTS.get(kind, {})
    return {
        "kind": kind,
        "table": _TABLE_NUMBER[kind],
        "samples": tables.samples,
        "seed": tables.seed,
        "threshold": tables.threshold,
        "command": tables.commands[0]["command"],
        "commands": tables.commands,
        "hardware": _hardware(),
        "counts": {
            str(d): {"inliers": SUBSPACE_COUNTS[kind][d][0], "points": SUBSPACE_COUNTS[kind][d][1]}
            for d in dims
        },
        "results": {str(d): {method: r.to_dict() for method, r in results[d].items()} for d in dims if d in results},
        "shifted": {
            "seed": SHIFTED_TEST_SEED,
            "placements": "sample i: origin uniform in [-1, 1]^D for even i ('wide'), |c_i| uniform in [0.5, 1] "
                          "with random signs for odd i ('corner')",
            "results": {str(d): {method: r.to_dict() for method, r in shifted[d].items()} for d in dims if d in shifted},
        },
        "paper": {method: {str(d): dict(v) for d, v in per_d.items()} for method, per_d in paper.items()},
        "paper_source": "issue 3 (our method's F1, quoted from the paper); other paper numbers not sourced",
    }


def _plot_line_figure(
    sample, probabilities: Mapping[str, np.ndarray], methods: list[str], threshold: float, path: Path
) -> None:
    """Fig. 3: a 16D line sample projected to 2D, the ground truth line vs each method's fitted line.

    The projection plane holds the ground-truth direction (horizontal axis) and a fixed random direction
    orthogonal to it, so the true line is the horizontal axis and a fitted line's tilt shows its error.
    """
    direction = sample.basis[0]
    other = np.random.default_rng(0).standard_normal(direction.shape[0])
    other -= (other @ direction) * direction
    frame = np.stack([direction, other / np.linalg.norm(other)])  # [2, D]
    projected = (sample.points - sample.origin) @ frame.T
    shown = [m for m in methods if m in probabilities]
    panels = 1 + len(shown)
    figure = Figure(figsize=(3.2 * panels, 3.4), layout="constrained")
    axes = figure.subplots(1, panels, sharex=True, sharey=True, squeeze=False)[0]
    limit = float(np.abs(projected).max()) * 1.05
    s = np.linspace(-limit, limit, 2)

    def draw_truth(ax) -> None:
        ax.plot(s, np.zeros_like(s), color="tab:green", linewidth=1.5, label="ground truth")

    axes[0].scatter(
        projected[~sample.labels, 0], projected[~sample.labels, 1], s=1, color="0.75", linewidths=0
    )
    axes[0].scatter(
        projected[sample.labels, 0], projected[sample.labels, 1], s=3, color="tab:green", linewidths=0
    )
    draw_truth(axes[0])
    axes[0].set_title("input + ground truth", fontsize=9)
    for ax, method in zip(axes[1:], shown, strict=False):
        probability = probabilities[method]
        predicted = probability >= threshold
        ax.scatter(projected[:, 0], projected[:, 1], s=1, color="0.8", linewidths=0)
        ax.scatter(
            projected[predicted, 0],
            projected[predicted, 1],
            s=3,
            color="tab:red",
            linewidths=0,
            label="predicted inliers",
        )
        draw_truth(ax)
        fitted = fit_subspace(sample.points, probability, k=1, threshold=threshold)
        if fitted is not None:
            origin2 = (fitted.origin - sample.origin) @ frame.T
            direction2 = fitted.basis[0] @ frame.T
            t = np.linspace(-2 * limit, 2 * limit, 2) / max(float(np.linalg.norm(direction2)), 1e-6)
            line = origin2 + t[:, None] * direction2
            ax.plot(line[:, 0], line[:, 1], color="tab:blue", linestyle="--", linewidth=1.2, label="fitted")
        ax.set_title(
            METHOD_NAMES.get(method, method) + ("" if fitted is not None else " (failed)"), fontsize=9
        )
    for ax in axes:
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    axes[1 if panels > 1 else 0].legend(fontsize=7, loc="lower right")
    figure.suptitle(
        f"{sample.dimension}D line: points projected onto (ground-truth direction, random normal)",
        fontsize=10,
    )
    figure.savefig(path, dpi=130)

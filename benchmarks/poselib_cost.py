"""Where PoseLib's relative-pose RANSAC spends a hypothesis: the minimal solver or the scoring (not in CI, not a test).

On COLMAP databases with many non-overlapping image pairs, PoseLib PROSAC runs to its 10,000-hypothesis cap
(``docs/results/sfm.md``). A preemptive verification (SPRT, Chum & Matas 2008) would cut the scoring of a hypothesis
that cannot win short, so it pays only if scoring, not the five-point solver, is the cost. This times
``poselib.estimate_relative_pose`` at exactly H hypotheses (``min_iterations = max_iterations = H``, one thread)
on N matches without a geometry (uniform random normalized coordinates), for several N, and fits
``ms = solver + N * per_row`` per 1,000 hypotheses by least squares::

    OMP_NUM_THREADS=1 python benchmarks/poselib_cost.py --rows 10 25 50 100 200 400 1000 2000 --hypotheses 10000 \
        --repeats 7 --opencv --out docs/results/poselib_cost.json --plot docs/poselib_cost.png

It prints one line per N (median ms of the repeats) and the fit; ``--out`` writes them as JSON, ``--plot`` a PNG of
ms per 10,000 hypotheses against N (``--replot JSON`` draws it from an earlier ``--out``). ``--opencv`` also
times OpenCV's USAC essential-matrix estimators (whose PROSAC / DEFAULT / FAST variants score with SPRT) at
``maxIters = H`` on the same rows, one OpenCV thread, as the off-the-shelf preemptive alternative.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import poselib
from matplotlib.figure import Figure

from hdcore.geometry.estimators.poselib_essential import IDENTITY_CAMERA
from hdcore.pipelines.essential import RANSAC_THRESHOLDS


def time_call(x1: np.ndarray, x2: np.ndarray, hypotheses: int, threshold: float, repeats: int) -> tuple[float, int]:
    """Median wall ms of ``repeats`` PoseLib calls at exactly ``hypotheses`` hypotheses, and the iterations run."""
    options = {"max_epipolar_error": threshold, "max_iterations": hypotheses, "min_iterations": hypotheses,
               "progressive_sampling": True}
    times, iterations = [], 0
    for seed in range(repeats):
        start = time.perf_counter()
        _, info = poselib.estimate_relative_pose(x1, x2, IDENTITY_CAMERA, IDENTITY_CAMERA, {**options, "seed": seed}, {})
        times.append((time.perf_counter() - start) * 1000)
        iterations = int(info["iterations"])
    return float(np.median(times)), iterations


OPENCV_METHODS = {"usac_prosac": cv2.USAC_PROSAC, "usac_default": cv2.USAC_DEFAULT, "usac_fast": cv2.USAC_FAST}


def time_opencv(x1: np.ndarray, x2: np.ndarray, method: int, hypotheses: int, threshold: float,
                repeats: int) -> float:
    """Median wall ms of ``repeats`` ``cv2.findEssentialMat`` calls capped at ``hypotheses`` (identity K)."""
    times = []
    for seed in range(repeats):
        cv2.setRNGSeed(seed)
        start = time.perf_counter()
        cv2.findEssentialMat(x1, x2, np.eye(3), method=method, prob=0.9999, threshold=threshold, maxIters=hypotheses)
        times.append((time.perf_counter() - start) * 1000)
    return float(np.median(times))


def plot(results: dict, path: Path) -> None:
    """ms per ``results["hypotheses"]`` hypotheses against rows N: PoseLib, its linear fit, and OpenCV if timed."""
    rows = results["rows"]
    n = np.array([r["rows"] for r in rows], float)
    hypotheses = results["hypotheses"]
    figure = Figure(figsize=(6.4, 4))
    ax = figure.subplots()
    ax.plot(n, [r["ms"] for r in rows], "o-", color="C0", label="PoseLib (estimate_relative_pose)")
    fit = results["fit"]
    ax.plot(n, (fit["solver_ms_per_1000_hypotheses"] + fit["scoring_ms_per_1000_hypotheses_per_row"] * n)
            * hypotheses / 1000, "--", color="C0", alpha=0.6,
            label=f"fit: {fit['solver_ms_per_1000_hypotheses'] * hypotheses / 1000:.0f} ms + "
                  f"{fit['scoring_ms_per_1000_hypotheses_per_row'] * hypotheses:.1f} ms per 1,000 rows")
    for index, name in enumerate(rows[0].get("opencv_ms", {}), start=1):
        ax.plot(n, [r["opencv_ms"][name] for r in rows], "s-", color=f"C{index}", label=f"OpenCV {name} (SPRT)")
    ax.set(xscale="log", xlabel="rows N (no geometry)", ylabel=f"ms per {hypotheses:,} hypotheses (1 thread)",
           title="Capped relative-pose RANSAC: the solver, not the scoring, is the cost")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, nargs="+", default=[10, 25, 50, 100, 200, 400, 1000, 2000])
    parser.add_argument("--hypotheses", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--opencv", action="store_true", help="also time OpenCV's USAC estimators")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--plot", type=Path, help="PNG of ms against rows")
    parser.add_argument("--replot", type=Path, help="only draw --plot from this earlier --out JSON")
    args = parser.parse_args()
    if args.replot is not None:
        plot(json.loads(args.replot.read_text()), args.plot)
        return
    cv2.setNumThreads(1)
    threshold = RANSAC_THRESHOLDS["poselib_prosac"]
    rng = np.random.default_rng(0)
    rows = []
    for n in args.rows:
        # No geometry: every hypothesis is scored on all N rows and the search never ends early.
        x1, x2 = rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(-0.6, 0.6, (n, 2))
        ms, iterations = time_call(x1, x2, args.hypotheses, threshold, args.repeats)
        rows.append({"rows": n, "ms": ms, "iterations": iterations, "us_per_hypothesis": ms * 1000 / iterations})
        line = f"N = {n:5d}: {ms:7.1f} ms for {iterations} hypotheses, {rows[-1]['us_per_hypothesis']:.2f} us each"
        if args.opencv:
            rows[-1]["opencv_ms"] = {name: time_opencv(x1, x2, method, args.hypotheses, threshold, args.repeats)
                                     for name, method in OPENCV_METHODS.items()}
            line += "; OpenCV " + ", ".join(f"{k} {v:.1f} ms" for k, v in rows[-1]["opencv_ms"].items())
        print(line, flush=True)
    n = np.array([r["rows"] for r in rows], float)
    per_1000 = np.array([r["ms"] * 1000 / r["iterations"] for r in rows])
    slope, intercept = np.polyfit(n, per_1000, 1)
    fit = {"solver_ms_per_1000_hypotheses": float(intercept), "scoring_ms_per_1000_hypotheses_per_row": float(slope)}
    print(f"per 1,000 hypotheses: {intercept:.2f} ms + {slope * 1000:.2f} ms per 1,000 rows")
    results = {"threshold": threshold, "hypotheses": args.hypotheses, "rows": rows, "fit": fit}
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()

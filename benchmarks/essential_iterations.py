"""Pose accuracy and estimator time against PoseLib's hypothesis budget (not in CI, not a test).

The service's PROSAC estimator (``poselib_prosac`` at p >= 0.05) runs PoseLib with at least 1,000 and at most
10,000 hypotheses (PoseLib's minimum, ``hdcore.pipelines.essential.RANSAC_ITERATIONS``). On COLMAP databases the
estimator is most of the verification time (``docs/results/sfm.md``), so this measures what a smaller budget
costs: for each (min, max) budget, PoseLib PROSAC on the network's p >= 0.05 matches ordered by p, pose AUC at
5 / 10 / 20 degrees of max(rotation, translation-direction) error and the mean estimator time per pair::

    python benchmarks/essential_iterations.py --model checkpoints/essential-sc.json --regime ratio \\
        --data data_cache/essential_nn/train_00300.npz:-30 data_cache/essential_val/train_00800.npz:100

``--first-rows M ...`` adds rows for today's budget with the search on the M most probable matches only and the
pose refined on all of them (``estimate_relative_pose(searches=[range(M)])``); ``--search-inliers E ...`` rows
with the pipelines' subset search (``estimate_matches(search_inliers=E)``: two interleaved subsets spread over
the ranking, each expected to hold E inliers, where the probabilities expect at least 2E; ``probability_searches``),
each search at least ``--subset-min-iterations M ...`` hypotheses (one row per M; default the pipelines'
``SUBSET_MIN_ITERATIONS``).
``--full-searches K ...`` rows with K searches on every row (PoseLib seeds ``seed + 1000 k``), each refined, the one
of lowest MSAC cost over the rows kept (``estimate_relative_pose(searches=[range(N)] * K)``): whether more searches
under the pipeline's own score help. ``--refine-probability P ...`` rows with today's search and a final refinement
of its pose on the consensus matches with p >= P only (``estimate_matches(refine_probability=P)``,
``refine_on_rows``). ``--prosac-threshold P`` changes the probability a match needs to reach PoseLib (default
the pipelines' 0.05; a checkpoint's ``estimator_thresholds`` sets it in the service). ``--seeds K`` repeats every
row with PoseLib seeds S..S+K-1 (``--first-seed S``, default 0) and reports the mean (one seed's AUC moves by up to
2 points on 130 pairs).

``--data`` takes ``PATH:N`` items, the first N pairs (or the last -N) of each file (validation pairs: the 30 that
training holds out and the 100 of ``hdconv data essential --split train --start 800 --pairs 100 --out
data_cache/essential_val``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _common import pairs_item
from tqdm import tqdm

from hdcore.checkpoints import load_checkpoint
from hdcore.data.essential import REGIMES, regime_view
from hdcore.data.essential_io import load_pairs
from hdcore.eval.essential import network_input
from hdcore.geometry.epipolar import pose_auc, pose_errors
from hdcore.geometry.estimators.poselib_essential import (
    estimate_relative_pose,
    probability_searches,
    refine_on_rows,
)
from hdcore.pipelines.essential import PROSAC_THRESHOLD, RANSAC_THRESHOLDS, SUBSET_MIN_ITERATIONS

BUDGETS = ((1000, 10000), (100, 10000), (20, 10000), (1000, 2000), (100, 2000), (20, 1000))
DEFAULT_BUDGET = BUDGETS[0]  # the pipelines' (PoseLib's minimum, RANSAC_ITERATIONS)


def _pairs(items: list[str]) -> list:
    return [pair for item in items for pair in pairs_item(item, load_pairs)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="checkpoints/essential-sc.json")
    parser.add_argument("--regime", default="ratio", choices=REGIMES)
    parser.add_argument("--data", nargs="+", default=["data_cache/essential_nn/train_00300.npz:-30",
                                                      "data_cache/essential_val/train_00800.npz:100"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--first-rows", type=int, nargs="*", default=[],
                        help="also: today's budget with the search on the first M rows (most probable) only")
    parser.add_argument("--subset-min-iterations", type=int, nargs="+", default=[SUBSET_MIN_ITERATIONS],
                        help="hypotheses at least per subset search of the --search-inliers rows (one row each; "
                             "default the pipelines')")
    parser.add_argument("--search-inliers", type=int, nargs="*", default=[],
                        help="also: today's budget with the pipelines' two-subset search sized for E inliers")
    parser.add_argument("--full-searches", type=int, nargs="*", default=[],
                        help="also: today's budget with K searches on all rows, the lowest MSAC cost kept")
    parser.add_argument("--refine-probability", type=float, nargs="*", default=[],
                        help="also: today's budget with a final refinement on the consensus matches at p >= P")
    parser.add_argument("--prosac-threshold", type=float, default=PROSAC_THRESHOLD,
                        help="network probability a match needs to reach PROSAC (default the pipelines')")
    parser.add_argument("--seeds", type=int, default=1, help="PoseLib seeds per row (mean reported)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds run: first-seed .. first-seed + seeds - 1")
    parser.add_argument("--budgets", choices=("all", "default"), default="all",
                        help="default: only today's budget (with --first-rows / --search-inliers: the comparison)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    predictor = load_checkpoint(args.model).predictor
    pairs = [regime_view(pair, args.regime) for pair in _pairs(args.data)]
    rows = [(*budget, "all", 0) for budget in (BUDGETS if args.budgets == "all" else [DEFAULT_BUDGET])]
    rows += [(*DEFAULT_BUDGET, "first", m) for m in args.first_rows]
    rows += [(m, DEFAULT_BUDGET[1], "subsets", e) for e in args.search_inliers for m in args.subset_min_iterations]
    rows += [(*DEFAULT_BUDGET, "repeat", k) for k in args.full_searches]
    rows += [(*DEFAULT_BUDGET, "refine", q) for q in args.refine_probability]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    errors = {(row, seed): [] for row in rows for seed in seeds}
    seconds = {row: [] for row in rows}
    threshold = RANSAC_THRESHOLDS["poselib_prosac"]
    for pair in tqdm(pairs, desc="pairs"):
        p = np.asarray(predictor.predict([network_input(predictor, pair)])[0], np.float64)
        kept = np.flatnonzero(p >= args.prosac_threshold)
        order = kept[np.argsort(-p[kept], kind="stable")]
        for row in rows:
            kind, size = row[2], row[3]
            searches = ([np.arange(min(size, len(order)))] if kind == "first" and len(order) >= 5 else
                        probability_searches(p[order], size) if kind == "subsets" else
                        [np.arange(len(order))] * size if kind == "repeat" and len(order) >= 5 else None)
            for seed in seeds:
                started = time.perf_counter()
                # a subsets row's minimum is its subset searches' (a pair left with one full search keeps
                # PoseLib's, as in the pipelines)
                least = DEFAULT_BUDGET[0] if kind == "subsets" and searches is None else row[0]
                R, t, consensus = estimate_relative_pose(pair.x1[order], pair.x2[order], threshold,
                                                         iterations=row[1], progressive=True, min_iterations=least,
                                                         seed=seed, searches=searches)
                if kind == "refine" and R is not None:
                    R, t = refine_on_rows(pair.x1[order], pair.x2[order], R, t, consensus & (p[order] >= size),
                                          threshold)
                seconds[row].append(time.perf_counter() - started)
                errors[row, seed].append(180.0 if R is None else max(pose_errors(R, t, pair.R, pair.t)))
    print(f"{args.model}, regime {args.regime}, {len(pairs)} pairs, mean of PoseLib seeds {seeds.start}-{seeds.stop - 1}"
          "\n")
    print("| min / max hypotheses | searched rows | AUC@5 | AUC@10 | AUC@20 | estimator ms per pair |\n"
          "| --- | --- | ---: | ---: | ---: | ---: |")
    for row in rows:
        auc = {k: np.mean([pose_auc(np.asarray(errors[row, seed]), (k,))[k] for seed in seeds])
               for k in (5, 10, 20)}
        searched = {"all": "all", "first": f"first {row[3]:,}", "subsets": f"2 subsets of E = {row[3]:,}",
                    "repeat": f"all, {row[3]} searches, lowest MSAC kept",
                    "refine": f"all, refined on the consensus at p >= {row[3]:g}"}[row[2]]
        print(f"| {row[0]:,} / {row[1]:,} | {searched} | {auc[5]:.3f} | {auc[10]:.3f} | {auc[20]:.3f} | "
              f"{1e3 * np.mean(seconds[row]):.1f} |")


if __name__ == "__main__":
    main()

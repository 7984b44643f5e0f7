"""How far an estimator that returns the best-scoring relative pose can get on the synthetic pairs (not in CI).

An experiment behind the image-correspondence issue's closing note, kept so its numbers can be reproduced.
RANSAC, MAGSAC and PoseLib return the pose that maximizes a consensus score: the number of matches within a
Sampson threshold, or a truncated-quadratic (MSAC) version of it; a network can enter that score as a weight per
match. For every pair this script collects candidate poses:

- the ground truth, and PoseLib on the ground-truth inliers (the best near-truth pose the data give);
- PoseLib (the pipeline's call) on all matches with seeds 0, 1, 2;
- PoseLib PROSAC on the network's p >= 0.05, ordered by p, seeds 0 and 1 (the pipeline's best estimator);
- PoseLib on the network's p >= 0.2 and p >= 0.5;

and, for each score, reports the pose mAP of the best-scoring candidate. Since the truth is a candidate, an
estimator that maximizes the score does no better on a pair whose best-scoring candidate is wrong (a larger search
only finds higher-scoring poses, and near-truth poses are represented by the truth and its refinement); so each
row is, up to that caveat, an upper bound for such an estimator, whatever filter ran before. Sampling estimators
can exceed it only by failing to find the wrong pose. The label-weighted row is what a perfect classifier's
weights would give.

A pair is *ambiguous* under a score when its best-scoring candidate is more than 10° off (max of rotation and
translation-direction error); *degenerate* when that wrong pose also fits at least 90 % of the true inliers that
the truth fits (small parallax or a dominant plane: no inlier classifier can help), otherwise a *second
geometry* (matches that a wrong motion explains at least as well, e.g. repeated texture).

    python benchmarks/essential_ambiguity.py [--model checkpoints/essential-sc.json] [--pairs 300] [--seeds 5]
        [--data data_cache/essential/test.npz] [--regime ratio|nn|mutual_nn] [--name essential_ambiguity]
        [--out docs/results]

writes ``<name>.md``, ``.json`` and ``.png`` under ``--out``. ``--regime`` picks the stored matches the network
and the estimators see (``hdcore.data.essential.regime_view``; a network that takes the SIFT ratio gets it).
Both pose mAP (YFCC) and pose AUC (SuperGlue) are reported.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
from _common import model_and_pairs
from matplotlib.figure import Figure
from tqdm import tqdm

from hdcore.data.essential import REGIMES, regime_view
from hdcore.data.essential_io import load_pairs
from hdcore.eval.essential import estimate_pose_errors, network_input
from hdcore.geometry.epipolar import essential_from_pose, pose_auc, pose_map, sampson_distances
from hdcore.pipelines.essential import (
    PROSAC_THRESHOLD,
    RANSAC_THRESHOLDS,
    estimate_essential,
)

THRESHOLD = RANSAC_THRESHOLDS["poselib"]  # the pipeline's Sampson threshold, normalized units
SCORE_THRESHOLDS = (5e-4, 1e-3, 2e-3, 4e-3)
WRONG_DEG = 10.0  # a best-scoring pose this far off counts against mAP@10 in both of its bins
DEGENERATE_SHARE = 0.9  # share of the truth's inliers that a wrong pose also fits to call the pair degenerate
LABEL_SCORE = "label-weighted MSAC @ 0.002 (a perfect classifier)"
ORACLE_CANDIDATES = ("truth", "PoseLib on the true inliers")  # candidates that need the ground truth
PIPELINE_SCORES = ("MSAC @ 0.002", "p-weighted MSAC @ 0.002")  # PoseLib's own score, and with the network's weights


def _scores(sampson: np.ndarray, p: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
    """Consensus scores [C] of C candidates from their squared Sampson distances [C, N]."""
    scores = {}
    for tau in SCORE_THRESHOLDS:
        inside = sampson < tau**2
        msac = np.maximum(0.0, 1.0 - sampson / tau**2)
        scores[f"count @ {tau:g}"] = inside.sum(1)
        scores[f"MSAC @ {tau:g}"] = msac.sum(1)
        scores[f"p-weighted count @ {tau:g}"] = (inside * p).sum(1)
        scores[f"p-weighted MSAC @ {tau:g}"] = (msac * p).sum(1)
    scores[LABEL_SCORE] = (
        np.maximum(0.0, 1.0 - sampson / THRESHOLD**2) * labels).sum(1)
    return scores


def analyse(pair, predictor, seeds: int) -> dict:
    """One pair: candidate errors, the best-scoring candidate per score, and the seed spread of two pipelines."""
    x1, x2, labels = pair.x1, pair.x2, pair.labels
    p = np.asarray(predictor.predict([network_input(predictor, pair)])[0], np.float64)

    def run(probability, estimator, threshold, seed=0):
        return estimate_essential(x1, x2, probability, estimator=estimator, threshold=threshold, seed=seed)

    # Each pipeline once per seed: the first seeds are candidates, all of them give the seed spread.
    poselib_runs = [run(np.ones(len(x1)), "poselib", 0.0, s) for s in range(max(seeds, 3))]
    prosac_runs = [run(p, "poselib_prosac", PROSAC_THRESHOLD, s) for s in range(max(seeds, 2))]
    estimates = {"PoseLib on the true inliers": run(labels.astype(np.float64), "poselib", 0.5)}
    estimates.update({f"PoseLib, seed {s}": poselib_runs[s] for s in range(3)})
    estimates.update({f"PROSAC p >= 0.05, seed {s}": prosac_runs[s] for s in range(2)})
    for tau in (0.2, 0.5):
        estimates[f"PoseLib p >= {tau}"] = run(p, "poselib", tau)
    found = {name: e for name, e in estimates.items() if e.essential is not None}
    names = ["truth", *found]
    errors = np.array([0.0, *(max(estimate_pose_errors(pair, e)) for e in found.values())])
    essentials = np.stack([essential_from_pose(pair.R, pair.t), *(e.essential for e in found.values())])
    sampson = sampson_distances(x1, x2, essentials)
    fits = sampson < THRESHOLD**2
    true_fit = fits[0] & labels  # the true inliers that the truth itself fits
    estimated = np.array([n not in ORACLE_CANDIDATES for n in names])
    best, best_estimated = {}, {}
    for score, values in _scores(sampson, p, labels).items():
        if estimated.any():  # what selecting among the estimators' own poses by this score gives
            best_estimated[score] = round(float(errors[estimated][np.argmax(values[estimated])]), 3)
        else:
            best_estimated[score] = 180.0
        k = int(np.argmax(values))  # ties go to the earlier candidate, i.e. to the truth
        shared = float((fits[k] & true_fit).sum() / max(true_fit.sum(), 1))
        best[score] = {"candidate": names[k], "error_deg": round(float(errors[k]), 3),
                       "shared_true_inliers": round(shared, 3)}
    return {"pair": pair.name, "kind": pair.kind, "matches": len(x1), "true_inliers": int(labels.sum()),
            "candidates": dict(zip(names, errors.round(3).tolist(), strict=False)), "best": best,
            "best_estimated": best_estimated,
            # The seed spread of PoseLib alone and of the pipeline's best estimator (PROSAC by p on p >= 0.05).
            "poselib_errors": [round(max(estimate_pose_errors(pair, e)), 3) for e in poselib_runs[:seeds]],
            "pipeline_errors": [round(max(estimate_pose_errors(pair, e)), 3) for e in prosac_runs[:seeds]]}


def _map10(errors) -> float:
    return pose_map(np.asarray(errors, float), (10,))[10]


def _auc10(errors) -> float:
    return pose_auc(np.asarray(errors, float), (10,))[10]


def _summary(rows: list[dict]) -> dict:
    """Per score: mAP of the best-scoring candidate, ambiguous / degenerate counts, mAP@10 among the estimated
    candidates only; per pipeline: mAP@10 per seed."""
    per_score = {}
    for score in rows[0]["best"]:
        wrong = [r for r in rows if r["best"][score]["error_deg"] > WRONG_DEG]
        per_score[score] = {
            "map": pose_map(np.array([r["best"][score]["error_deg"] for r in rows]), (5, 10, 20)),
            "auc10": _auc10([r["best"][score]["error_deg"] for r in rows]),
            "ambiguous": len(wrong),
            "degenerate": sum(r["best"][score]["shared_true_inliers"] >= DEGENERATE_SHARE for r in wrong),
            "estimated_map10": _map10([r["best_estimated"][score] for r in rows]),
        }
    seeds = {key: [_map10([r[key][s] for r in rows]) for s in range(len(rows[0][key]))]
             for key in ("poselib_errors", "pipeline_errors")}
    seeds_auc = {key: [_auc10([r[key][s] for r in rows]) for s in range(len(rows[0][key]))]
                 for key in ("poselib_errors", "pipeline_errors")}
    return {"scores": per_score, "seeds": seeds, "seeds_auc10": seeds_auc}


def _report(rows: list[dict], summary: dict, command: str, regime: str) -> str:
    lines = [("| score | mAP@5° | mAP@10° | mAP@20° | AUC@10° | ambiguous (> 10°) | of which degenerate | "
             "mAP@10°, estimated candidates only |"),
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for score, v in summary["scores"].items():
        m = v["map"]
        lines.append(f"| {score} | {m[5]:.3f} | {m[10]:.3f} | {m[20]:.3f} | {v['auc10']:.3f} | {v['ambiguous']} | "
                     f"{v['degenerate']} | {v['estimated_map10']:.3f} |")
    kinds = Counter(r["kind"] for r in rows)
    by_kind = ["| scene kind | pairs | " + " | ".join(f"ambiguous, {s}" for s in PIPELINE_SCORES) + " |",
               "| --- | ---: | ---: | ---: |"]
    for kind in [*sorted(kinds), "all"]:
        group = [r for r in rows if kind in ("all", r["kind"])]
        counts = [sum(r["best"][s]["error_deg"] > WRONG_DEG for r in group) for s in PIPELINE_SCORES]
        by_kind.append(f"| {kind} | {len(group)} | " + " | ".join(map(str, counts)) + " |")
    spread = []
    for key, label in (("poselib_errors", f"SIFT + PoseLib (all {regime} matches)"),
                       ("pipeline_errors", "SIFT + Ours+SC + PoseLib PROSAC by p, p >= 0.05")):
        per_seed, per_seed_auc = summary["seeds"][key], summary["seeds_auc10"][key]
        spread.append(f"| {label} | {len(per_seed)} | {np.mean(per_seed):.3f} | {min(per_seed):.3f} | "
                      f"{max(per_seed):.3f} | {np.mean(per_seed_auc):.3f} |")
    return (f"# Image correspondences: pairs where the best-scoring pose is wrong\n\nGenerated by `{command}` "
            f"({len(rows)} synthetic test pairs). See the script's docstring for the definitions.\n\n"
            "## Best-scoring candidate per consensus score\n\n" + "\n".join(lines) +
            "\n\n## Ambiguous pairs by scene kind\n\n" + "\n".join(by_kind) +
            "\n\n## Seed spread of the two pipelines (RANSAC seed only)\n\n"
            "| pipeline | seeds | mean mAP@10° | min | max | mean AUC@10° |\n| --- | ---: | ---: | ---: | ---: | ---: |\n" +
            "\n".join(spread) + "\n")


def _plot(summary: dict, path: Path) -> None:
    """Bar chart: mAP@10 of the best-scoring candidate per score, with and without the truth among the candidates,
    against the seed means of the two pipelines and the target (PoseLib seed 0 + 5 points)."""
    scores = list(summary["scores"])
    bound = [summary["scores"][s]["map"][10] for s in scores]
    practical = [summary["scores"][s]["estimated_map10"] for s in scores]
    poselib, ours = summary["seeds"]["poselib_errors"], summary["seeds"]["pipeline_errors"]
    fig = Figure(figsize=(9, 7.5), tight_layout=True)
    ax = fig.add_subplot()
    y = np.arange(len(scores))
    ax.barh(y + 0.2, bound, 0.4, label="best-scoring candidate, truth among them (bound)", color="tab:blue")
    ax.barh(y - 0.2, practical, 0.4, label="best-scoring estimated candidate", color="tab:gray")
    ax.axvline(np.mean(poselib), color="tab:orange", ls="--", label=f"SIFT + PoseLib, {len(poselib)}-seed mean {np.mean(poselib):.3f}")
    ax.axvline(np.mean(ours), color="tab:green", ls="--", label=f"Ours+SC + PROSAC, {len(ours)}-seed mean {np.mean(ours):.3f}")
    ax.axvline(poselib[0] + 0.05, color="tab:red", label=f"target: PoseLib (seed 0) + 0.05 = {poselib[0] + 0.05:.3f}")
    ax.set_yticks(y, scores, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(min(0.7, min(practical) - 0.05, np.mean(poselib) - 0.05), 1.0)
    ax.set_xlabel("pose mAP@10° on the synthetic test pairs")
    ax.set_title("Essential matrices: the best-scoring pose per consensus score", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.4, -0.08), ncol=2)
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="checkpoints/essential-sc.json", help="the bundled Ours+SC by default")
    parser.add_argument("--data", default="data_cache/essential/test.npz")
    parser.add_argument("--pairs", type=int, default=300)
    parser.add_argument("--seeds", type=int, default=5, help="RANSAC seeds for the pipelines' seed spread")
    parser.add_argument("--regime", default="ratio", choices=REGIMES, help="which stored matches (regime_view)")
    parser.add_argument("--name", default="essential_ambiguity", help="output file stem under --out")
    args, predictor, pairs = model_and_pairs(parser, load_pairs)
    pairs = [regime_view(pair, args.regime) for pair in pairs]
    rows = [analyse(pair, predictor, args.seeds) for pair in tqdm(pairs, desc="pairs")]
    command = "python benchmarks/essential_ambiguity.py " + " ".join(
        f"--{k} {v}" for k, v in (("model", args.model), ("data", args.data), ("regime", args.regime),
                                   ("pairs", args.pairs), ("seeds", args.seeds), ("name", args.name)))
    summary = _summary(rows)
    text = _report(rows, summary, command, args.regime)
    out = Path(args.out)
    (out / f"{args.name}.md").write_text(text)
    _plot(summary, out / f"{args.name}.png")
    # Per pair, the JSON keeps the pipeline's two scores and the perfect classifier's (the table has them all).
    kept = (*PIPELINE_SCORES, LABEL_SCORE)
    slim = [{**r, "best": {s: r["best"][s] for s in kept}, "best_estimated": {s: r["best_estimated"][s] for s in kept}}
            for r in rows]
    (out / f"{args.name}.json").write_text(json.dumps({"command": command, "markdown": text, "pairs": slim}))
    print(text)


if __name__ == "__main__":
    main()

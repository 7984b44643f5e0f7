"""Putative-match regimes for two-view geometry (not in CI): how many true matches each keeps, and at what ratio.

For every pair (the real dev ``pairs2d``, or freshly rendered synthetic validation pairs: training-split seeds
beyond any training chunk, never the test split), SIFT is run once per keypoint setting and matched by each
regime (``hdcore.geometry.matching.MATCHERS``). Reported per regime, medians over pairs unless stated:

- matches, ground-truth inliers (squared symmetric epipolar distance < 1e-4) and the inlier ratio;
- recall: the regime's true matches over the true matches of plain NN at 8,000 keypoints (same pairs);
- pose AUC@5/10/20 of PoseLib on all of the regime's matches (``estimate_essential(..., "poselib")``, what a
  classical pipeline gets from it), and of PoseLib on its ground-truth inliers only: the ceiling of a perfect
  inlier filter on that regime.

    python benchmarks/essential_regimes.py --data real|synthetic [--pairs 40] [--out docs/results/essential_regimes]

Writes ``<out>_<data>.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from hdcore.data.essential import REAL_ROOT, SPLITS, _pair_seed, load_real_pairs, make_match_pair
from hdcore.data.image_pairs import render_pair
from hdcore.data.textures import DEFAULT_BASE_SEED
from hdcore.eval.essential import estimate_pose_errors
from hdcore.geometry.epipolar import pose_auc
from hdcore.pipelines.essential import estimate_essential

# label: (max_features, matcher, contrast_threshold, rootsift)
REGIMES = {
    "ratio 0.8, 2,000 kp (old default)": (2000, "ratio", 0.04, False),
    "ratio 0.8, 8,000 kp": (8000, "ratio", 0.04, False),
    "mutual + ratio 0.8, 8,000 kp": (8000, "mutual_ratio", 0.04, False),
    "NN, 2,000 kp": (2000, "nn", 0.04, False),
    "NN, 8,000 kp": (8000, "nn", 0.04, False),
    "mutual NN, 8,000 kp": (8000, "mutual_nn", 0.04, False),
    "top-2 NN, 8,000 kp": (8000, "top2", 0.04, False),
    "NN, 8,000 kp, contrast 0.01": (8000, "nn", 0.01, False),
    "RootSIFT NN, 8,000 kp": (8000, "nn", 0.04, True),
    "RootSIFT ratio 0.8, 8,000 kp": (8000, "ratio", 0.04, True),
}
REFERENCE = "NN, 8,000 kp"
VALIDATION_START = 5000  # training-split indices from here on: rendered for validation, beyond any training chunk
THRESHOLDS = (5, 10, 20)


def _real_pairs(regime):
    max_features, matcher, contrast, rootsift = regime
    return load_real_pairs(REAL_ROOT, max_features=max_features, matcher=matcher, contrast_threshold=contrast,
                           rootsift=rootsift, keep_images=False)


def _synthetic_pairs(count: int):
    rendered = [render_pair(_pair_seed("train", VALIDATION_START + i, 0, DEFAULT_BASE_SEED), bank=SPLITS["train"])
                for i in range(count)]

    def match(regime):
        max_features, matcher, contrast, rootsift = regime
        return [make_match_pair(r, max_features=max_features, matcher=matcher, contrast_threshold=contrast,
                                rootsift=rootsift) for r in rendered]

    return match


def _pose(pairs, oracle: bool):
    errors = []
    for pair in pairs:
        keep = pair.labels if oracle else np.ones(len(pair), bool)
        if keep.sum() < 5:
            errors.append(np.inf)
            continue
        estimate = estimate_essential(pair.x1[keep], pair.x2[keep], np.ones(int(keep.sum())), estimator="poselib",
                                      threshold=0.0)
        errors.append(max(estimate_pose_errors(pair, estimate)))
    return pose_auc(errors, THRESHOLDS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", choices=["real", "synthetic"], default="real")
    parser.add_argument("--pairs", type=int, default=40, help="synthetic validation pairs rendered")
    parser.add_argument("--out", default="docs/results/essential_regimes")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    started = time.perf_counter()
    matcher = _synthetic_pairs(args.pairs) if args.data == "synthetic" else _real_pairs
    by_regime = {label: matcher(regime) for label, regime in REGIMES.items()}
    reference = {p.name: int(p.labels.sum()) for p in by_regime[REFERENCE]}
    groups = {"all": lambda p: True}
    if args.data == "real":
        groups = {"not gt_suspect": lambda p: not p.gt_suspect, "gt_suspect": lambda p: p.gt_suspect}
    results = {}
    for group, member in groups.items():
        results[group] = {}
        for label, pairs in by_regime.items():
            pairs = [p for p in pairs if member(p)]
            inliers = np.array([p.labels.sum() for p in pairs])
            recall = np.array([p.labels.sum() / max(reference[p.name], 1) for p in pairs])
            results[group][label] = {
                "pairs": len(pairs), "matches": float(np.median([len(p) for p in pairs])),
                "true_matches": float(np.median(inliers)),
                "inlier_ratio": float(np.median([p.inlier_ratio for p in pairs])),
                "recall_vs_nn8000": float(np.median(recall)),
                "auc_poselib_all": _pose(pairs, oracle=False), "auc_poselib_oracle": _pose(pairs, oracle=True)}
    seconds = time.perf_counter() - started
    command = f"python benchmarks/essential_regimes.py --data {args.data}" + (
        f" --pairs {args.pairs}" if args.data == "synthetic" else "")
    lines = [f"# Putative-match regimes: {args.data} pairs", "", f"Generated by `{command}` ({seconds:.0f} s, "
             f"{args.threads} thread(s), a shared, loaded machine); definitions in the script's docstring.", ""]
    for group, table in results.items():
        lines += [f"## {group} ({next(iter(table.values()))['pairs']} pairs)", "",
                  "| regime | matches | true matches | inlier ratio | recall vs NN 8k | PoseLib AUC@5/10/20 (all) | "
                  "PoseLib AUC@5/10/20 (true matches only: a perfect filter) |", "| --- | ---: | ---: | ---: | ---: | --- | --- |"]
        for label, row in table.items():
            a, o = row["auc_poselib_all"], row["auc_poselib_oracle"]
            lines.append(f"| {label} | {row['matches']:.0f} | {row['true_matches']:.0f} | {row['inlier_ratio']:.3f} | "
                         f"{row['recall_vs_nn8000']:.2f} | {a[5]:.3f} / {a[10]:.3f} / {a[20]:.3f} | "
                         f"{o[5]:.3f} / {o[10]:.3f} / {o[20]:.3f} |")
        lines.append("")
    out = Path(f"{args.out}_{args.data}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text("\n".join(lines))
    out.with_suffix(".json").write_text(json.dumps({"command": command, "seconds": seconds, "results": results},
                                                   indent=1, default=str))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

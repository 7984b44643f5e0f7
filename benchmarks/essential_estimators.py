"""Estimators on a network's probabilities, chosen on validation pairs (not in CI; never the test split or real).

One forward per held-out training pair (the last ``--val-pairs`` of ``--data``'s ``train*.npz``, as ``hdconv
train essential --val-pairs`` holds them out), then every (estimator, probability threshold) of ``CONFIGS``
through ``estimate_essential``; reported: pose AUC@5/10/20 and mAP@10. PROSAC orders the kept matches by p;
the threshold decides which doubtful ones it may still use.

    python benchmarks/essential_estimators.py --model runs/ckpt-nn/essential-nn-sc.json \\
        [--data data_cache/essential_nn] [--val-pairs 30]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.eval.essential import estimate_pose_errors, network_input, regime_view
from hdcore.geometry.epipolar import pose_auc, pose_map
from hdcore.pipelines.essential import estimate_essential
from hdcore.training.essential import load_training_pairs, split_validation

CONFIGS = [("poselib_prosac", t) for t in (0.02, 0.05, 0.1, 0.2, 0.35, 0.5)] + [
    ("poselib", 0.2), ("poselib", 0.5), ("magsac", 0.5), ("weighted8pt", 0.5)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", required=True, help="checkpoint JSON")
    parser.add_argument("--data", default="data_cache/essential_nn")
    parser.add_argument("--val-pairs", type=int, default=30)
    parser.add_argument("--regime", default="nn", help="matches the network gets (hdcore.eval.essential.REGIMES)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    pairs = [regime_view(p, args.regime) for p in split_validation(load_training_pairs(Path(args.data)),
                                                                     args.val_pairs)[1]]
    predictor = load_checkpoint(args.model).predictor
    probabilities = [np.asarray(predictor.predict([network_input(predictor, p)])[0], np.float64) for p in pairs]
    print(f"{len(pairs)} validation pairs of {args.data}, regime {args.regime}, model {args.model}")
    print("| estimator | p >= | AUC@5 | AUC@10 | AUC@20 | mAP@10 |\n| --- | ---: | ---: | ---: | ---: | ---: |")
    for estimator, threshold in CONFIGS:
        errors = [max(estimate_pose_errors(pair, estimate_essential(pair.x1, pair.x2, p, estimator=estimator,
                                                                    threshold=threshold)))
                  for pair, p in zip(pairs, probabilities, strict=True)]
        auc, m = pose_auc(errors), pose_map(errors)
        print(f"| {estimator} | {threshold} | {auc[5]:.3f} | {auc[10]:.3f} | {auc[20]:.3f} | {m[10]:.3f} |",
              flush=True)
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()

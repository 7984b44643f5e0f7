"""Which matches to give PoseLib (not in CI): all, the network's p >= tau, PROSAC order by p, or an oracle.

An experiment behind the essential-matrix issue's closing note, kept so its numbers can be reproduced. For every
pair of the synthetic test split (or the real ``pairs2d``), the committed network scores the SIFT matches once;
the pipeline's ``estimate_essential`` with estimator ``poselib`` or ``poselib_prosac`` (PoseLib on normalized
coordinates, the pipeline's Sampson threshold and iteration budget) then runs on each selection, and the
YFCC-style pose mAP is reported per selection.

    python benchmarks/essential_selection.py [--data synthetic|validation|real] [--pairs 300]
        [--model essential-sc | path/to/checkpoint.json]

``validation`` is the last ``--val-pairs`` pairs of the training data (``train.npz`` and its chunks, see
``hdcore.training.essential.load_training_pairs``); none of them was trained on by a net trained with at least that
many held out, or by the bundled nets (trained on ``train.npz`` alone) when chunks exist. It is the split on which a
selection should be chosen; ``synthetic`` is the test split.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.data.essential import load_real_pairs
from hdcore.data.essential_io import load_pairs
from hdcore.eval.essential import estimate_pose_errors
from hdcore.geometry.epipolar import pose_map
from hdcore.pipelines.essential import correspondence_input, estimate_essential
from hdcore.training.essential import load_training_pairs, split_validation

# name: (estimator, probability threshold). "ground-truth inliers" is an oracle, not a method: the labels stand in
# for the network's probabilities, the best any inlier classifier could hand PoseLib.
SELECTIONS = {
    "all": ("poselib", 0.0),
    "p >= 0.5": ("poselib", 0.5),
    "p >= 0.2": ("poselib", 0.2),
    "p >= 0.05": ("poselib", 0.05),
    "all, PROSAC by p": ("poselib_prosac", 0.0),
    "p >= 0.05, PROSAC by p": ("poselib_prosac", 0.05),
    "ground-truth inliers (oracle)": ("poselib", 0.5),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", choices=["synthetic", "validation", "real"], default="synthetic")
    parser.add_argument("--pairs", type=int, default=300, help="first N synthetic test pairs")
    parser.add_argument("--model", default="essential-sc", help="a name under checkpoints/, or a checkpoint JSON path")
    parser.add_argument("--val-pairs", type=int, default=200,
                        help="validation: the last N pairs of train.npz + its chunks (hdconv train --val-pairs)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.data == "synthetic":
        pairs = load_pairs("data_cache/essential/test.npz")[: args.pairs]
    elif args.data == "validation":
        pairs = split_validation(load_training_pairs(), args.val_pairs)[1]
    else:
        pairs = load_real_pairs()
    model = args.model if args.model.endswith(".json") else f"checkpoints/{args.model}.json"
    predictor = load_checkpoint(model).predictor
    errors: dict[str, list[float]] = {name: [] for name in SELECTIONS}
    for pair in pairs:
        p = np.asarray(predictor.predict([correspondence_input(pair.x1, pair.x2)])[0], np.float64)
        for name, (estimator, threshold) in SELECTIONS.items():
            probability = pair.labels.astype(np.float64) if "oracle" in name else p
            estimate = estimate_essential(pair.x1, pair.x2, probability, estimator=estimator, threshold=threshold)
            errors[name].append(max(estimate_pose_errors(pair, estimate)))
    print(f"{args.data}: {len(pairs)} pairs, model {args.model}")
    for name in SELECTIONS:
        m = pose_map(np.array(errors[name]), (5, 10, 20))
        print(f"  {name:24s} mAP@5 {m[5]:.3f}  mAP@10 {m[10]:.3f}  mAP@20 {m[20]:.3f}")


if __name__ == "__main__":
    main()

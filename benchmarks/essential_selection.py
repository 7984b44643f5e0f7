"""Which matches to give PoseLib (not in CI): all, the network's p >= tau, PROSAC order by p, or an oracle.

An experiment behind the essential-matrix issue's closing note, kept so its numbers can be reproduced. For every
pair of the synthetic test split (or the real ``pairs2d``), the committed network scores the SIFT matches once;
PoseLib's ``estimate_relative_pose`` (identity cameras on normalized coordinates, the pipeline's threshold and
iteration budget) then runs on each selection, and the YFCC-style pose mAP is reported per selection.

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
from hdcore.data.essential import load_pairs, load_real_pairs
from hdcore.geometry.epipolar import pose_errors, pose_map
from hdcore.pipelines.essential import RANSAC_THRESHOLDS, correspondence_input
from hdcore.pipelines.essential import _poselib as poselib_pose
from hdcore.training.essential import load_training_pairs, split_validation


def _poselib(x1: np.ndarray, x2: np.ndarray, progressive: bool):
    """(R, unit t) or None, from the pipeline's PoseLib call; ``progressive`` samples in row order (PROSAC)."""
    if len(x1) < 5:
        return None
    R, t, _ = poselib_pose(x1, x2, RANSAC_THRESHOLDS["poselib"], progressive)
    return None if R is None else (R, t)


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
    # "ground-truth inliers" is an oracle, not a method: the best any inlier classifier could hand PoseLib.
    selections = ("all", "p >= 0.5", "p >= 0.2", "p >= 0.05", "all, PROSAC by p", "p >= 0.05, PROSAC by p",
                  "ground-truth inliers (oracle)")
    errors: dict[str, list[float]] = {name: [] for name in selections}
    for pair in pairs:
        p = np.asarray(predictor.predict([correspondence_input(pair.x1, pair.x2)])[0], np.float64)
        order = np.argsort(-p, kind="stable")
        confident = order[p[order] >= 0.05]
        estimates = {
            "all": _poselib(pair.x1, pair.x2, False),
            "p >= 0.5": _poselib(pair.x1[p >= 0.5], pair.x2[p >= 0.5], False),
            "p >= 0.2": _poselib(pair.x1[p >= 0.2], pair.x2[p >= 0.2], False),
            "p >= 0.05": _poselib(pair.x1[p >= 0.05], pair.x2[p >= 0.05], False),
            "all, PROSAC by p": _poselib(pair.x1[order], pair.x2[order], True),
            "p >= 0.05, PROSAC by p": _poselib(pair.x1[confident], pair.x2[confident], True),
            "ground-truth inliers (oracle)": _poselib(pair.x1[pair.labels], pair.x2[pair.labels], False),
        }
        for name, estimate in estimates.items():
            errors[name].append(180.0 if estimate is None else max(pose_errors(*estimate, pair.R, pair.t)))
    print(f"{args.data}: {len(pairs)} pairs, model {args.model}")
    for name in selections:
        m = pose_map(np.array(errors[name]), (5, 10, 20))
        print(f"  {name:24s} mAP@5 {m[5]:.3f}  mAP@10 {m[10]:.3f}  mAP@20 {m[20]:.3f}")


if __name__ == "__main__":
    main()

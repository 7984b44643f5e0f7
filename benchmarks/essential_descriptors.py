"""SIFT against RootSIFT for the ``/v1/essential/images`` pipeline, over PoseLib seeds (not in CI, not a test).

The same pairs matched twice (``hdconv data essential ...`` with and without ``--rootsift``: same scenes, poses and
keypoints, other descriptors), and the real dev pairs matched both ways. Rows: per descriptor, the ratio test + PoseLib (the issue's classical
baseline on SIFT) and mutual NN + that descriptor's network + PoseLib PROSAC at p >= 0.05 (the service's default
estimator); and the SIFT-trained network on the RootSIFT mutual matches (how much of a difference is the
descriptor, how much the retraining). Each row runs with PoseLib seeds 0 .. ``--seeds``-1 and reports the
mean pose AUC@5/10/20 of max(rotation, translation-direction) error, the AUC@10 of every seed and the smallest:
one seed's AUC moves by up to 6 points on the 19 real pairs, so a single-seed comparison (``hdconv eval essential``
runs seed 0) can flip.

    python benchmarks/essential_descriptors.py --sift data_cache/essential_nn/test.npz \\
        --rootsift data_cache/essential_nn_rootsift/test.npz --seeds 3          # synthetic test
    python benchmarks/essential_descriptors.py --real --seeds 5                  # real dev pairs, both groups

The RootSIFT matches of the real pairs use ``--rootsift-contrast`` (default ``/v1/essential/images``' SIFT contrast
threshold), the SIFT ones OpenCV's 0.04; a stored ``--rootsift`` split was matched at the threshold it was made with.

``--sift`` / ``--rootsift`` take ``PATH[:N]`` (the first N pairs, or the last -N). The networks are
``--sift-model`` (default the SIFT hybrid) and ``--rootsift-model`` (default the served RootSIFT hybrid).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from _common import pairs_item
from tqdm import tqdm

from hdcore.checkpoints import load_checkpoint
from hdcore.data.essential import load_real_pairs, regime_view
from hdcore.data.essential_io import load_pairs
from hdcore.eval.essential import estimate_pose_errors, network_input, split_suspect
from hdcore.geometry.epipolar import pose_auc
from hdcore.pipelines.essential import (
    DEFAULT_IMAGE_CONTRAST_THRESHOLD,
    PROSAC_THRESHOLD,
    estimate_essential,
    estimator_options,
)


def _aucs(pairs, regime: str, predictor, seeds: int, options: dict | None = None) -> np.ndarray:
    """[seeds, 3] pose AUC@5/10/20 of one row: PoseLib on the ratio test (no predictor), else PROSAC by p with the
    network's measured settings ``options`` (``estimator_options``, as the service runs them)."""
    views = [regime_view(pair, regime) for pair in pairs]
    probabilities = [np.ones(len(v)) if predictor is None else
                     np.asarray(predictor.predict([network_input(predictor, v)])[0], np.float64) for v in views]
    estimator, threshold = ("poselib", 0.0) if predictor is None else ("poselib_prosac", PROSAC_THRESHOLD)
    out = []
    for seed in range(seeds):
        errors = [max(estimate_pose_errors(v, estimate_essential(v.x1, v.x2, p, estimator=estimator,
                                                                 threshold=threshold, seed=seed,
                                                                 **(options or {}))))
                  for v, p in zip(views, probabilities, strict=True)]
        out.append([pose_auc(np.asarray(errors), (k,))[k] for k in (5, 10, 20)])
    return np.asarray(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sift", help="SIFT-matched pairs, PATH[:N]")
    parser.add_argument("--rootsift", help="the same pairs matched with RootSIFT, PATH[:N]")
    parser.add_argument("--real", action="store_true", help="the real dev pairs instead (trusted and gt_suspect)")
    parser.add_argument("--sift-model", default="checkpoints/essential-mnn-sc-hybrid.json")
    parser.add_argument("--rootsift-model", default="checkpoints/essential-mnn-sc-hybrid-rootsift.json")
    parser.add_argument("--rootsift-contrast", type=float, default=DEFAULT_IMAGE_CONTRAST_THRESHOLD,
                        help="with --real: SIFT contrast threshold of the RootSIFT matches (default /images' own; the "
                             "SIFT rows keep OpenCV's 0.04)")
    parser.add_argument("--seeds", type=int, default=3, help="PoseLib seeds per row")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.real == bool(args.sift or args.rootsift) or (not args.real and not (args.sift and args.rootsift)):
        parser.error("give --sift and --rootsift, or --real")
    torch.set_num_threads(args.threads)
    if args.real:
        groups = {"sift": split_suspect(load_real_pairs(matcher="nn"), "real"),
                  "rootsift": split_suspect(load_real_pairs(matcher="nn", rootsift=True,
                                                            contrast_threshold=args.rootsift_contrast), "real")}
    else:
        groups = {"sift": {"synthetic": pairs_item(args.sift, load_pairs)},
                  "rootsift": {"synthetic": pairs_item(args.rootsift, load_pairs)}}
    models = {"sift": load_checkpoint(args.sift_model), "rootsift": load_checkpoint(args.rootsift_model)}
    for descriptor, model in models.items():
        trained = model.meta.get("descriptor") or "sift"
        if trained != descriptor:
            parser.error(f"--{descriptor}-model {model.name} was trained on {trained} matches")
    print(f"PoseLib seeds 0..{args.seeds - 1}; PROSAC rows at p >= {PROSAC_THRESHOLD}\n")
    print("| pairs | row | AUC@5 / 10 / 20 (mean) | AUC@10 per seed | smallest AUC@10 |\n| --- | --- | --- | --- | ---: |")
    for group in groups["sift"]:
        sift, root = groups["sift"][group], groups["rootsift"][group]
        if len(sift) != len(root):
            raise SystemExit(f"{group}: {len(sift)} SIFT pairs but {len(root)} RootSIFT pairs")
        rows = [("SIFT + ratio + PoseLib", sift, "ratio", None),
                ("RootSIFT + ratio + PoseLib", root, "ratio", None),
                (f"SIFT mutual NN + {models['sift'].name} + PROSAC", sift, "mutual_nn", models["sift"]),
                (f"RootSIFT mutual NN + {models['sift'].name} + PROSAC", root, "mutual_nn", models["sift"]),
                (f"RootSIFT mutual NN + {models['rootsift'].name} + PROSAC", root, "mutual_nn", models["rootsift"])]
        for label, pairs, regime, model in tqdm(rows, desc=group, leave=False):
            options = None if model is None else estimator_options("poselib_prosac", model.meta)
            if options and options["refine_probability"] is not None:
                label += f", refined on p >= {options['refine_probability']:g}"
            a = _aucs(pairs, regime, None if model is None else model.predictor, args.seeds, options)
            mean = " / ".join(f"{v:.3f}" for v in a.mean(0))
            print(f"| {group} ({len(sift)}) | {label} | {mean} | {' '.join(f'{v:.3f}' for v in a[:, 1])} | "
                  f"{a[:, 1].min():.3f} |", flush=True)


if __name__ == "__main__":
    main()

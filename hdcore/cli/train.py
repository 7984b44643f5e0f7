"""``hdconv train TASK``: train a network; writes ``runs/<name>/`` and ``checkpoints/<name>.*``."""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from hdcore.checkpoints import (
    DERIVED_KEYS,
    CheckpointMeta,
    load_checkpoint,
    reproduce_command,
    save_checkpoint,
)
from hdcore.data.essential import REGIMES, regime_view
from hdcore.inference import DEFAULT_SHIFT_SPAN
from hdcore.models import build_model
from hdcore.pipelines.essential import KEYPOINT_FEATURES
from hdcore.tasks import DESCRIPTOR_LABELS, SUBSPACE_DIMS, TASKS
from hdcore.training import essential, registration
from hdcore.training.correspondence import fit
from hdcore.training.loop import TrainConfig, distributed_context, train
from hdcore.training.plots import plot_training_curves
from hdcore.training.subspace import (
    TRAIN_SEED,
    VALIDATION_SEED,
    calibrate_logit_bias,
    checkpoint_domain,
    checkpoint_name,
    default_architecture,
    default_inference,
    default_input_features,
    default_placement,
    spec_counts,
    subspace_batches,
    subspace_validator,
)

__all__ = ["add_parser", "subspace_checkpoint_dir"]


def subspace_checkpoint_dir(checkpoints: str | Path, method: str) -> Path:
    """Where a line / plane checkpoint of ``method`` lives: the folder itself for ours, ``baselines/`` otherwise."""
    return Path(checkpoints) / ("baselines" if method != "ours" else "")


def _config(args: argparse.Namespace) -> TrainConfig:
    return TrainConfig(steps=args.steps, lr=args.lr, steps_per_epoch=args.steps_per_epoch, seed=args.seed)


def _recalibrated(meta: CheckpointMeta, calibration: dict[str, Any], argv: list[str]) -> dict[str, Any]:
    """The metadata a re-save after calibration keeps: all but the derived keys, with the new calibration."""
    keep = {k: v for k, v in meta.items() if k not in DERIVED_KEYS}
    keep["calibration"] = {**calibration, "applied_after_training_by": reproduce_command(argv)}
    return keep


def _train_subspace(args: argparse.Namespace) -> None:
    if args.dim is None:
        raise SystemExit("hdconv train line|plane needs --dim")
    if args.calibrate_only:
        _calibrate_subspace_checkpoint(args)
        return
    rank, world = distributed_context()
    architecture = default_architecture(args.task, args.dim, args.method)
    model = build_model(architecture)
    inliers, total = spec_counts(args.task, args.dim)
    num_points = args.train_points or total
    name = checkpoint_name(args.task, args.dim, args.method)
    out = Path(args.out or f"runs/{name}")
    config = _config(args)
    features = default_input_features(args.task, args.dim, args.method)
    placement = args.placement or default_placement(args.task, args.dim, args.method)
    data = {"in_channels": architecture["in_channels"], "features": features, "placement": placement}
    batches = subspace_batches(args.task, args.dim, args.batch_size, seed=TRAIN_SEED, world_size=world,
                               num_points=num_points, num_inliers=inliers, **data)
    validate = subspace_validator(args.task, args.dim, args.val_samples, **data)
    began = time.monotonic()
    history = train(model, batches, validate, config, out)
    if rank:
        return
    inference = _inference_settings(args, default_inference(args.task, args.dim, args.method))
    calibration = calibrate_logit_bias(model, args.task, args.dim, **data, **inference)
    print(f"calibrated the logit bias by {calibration['bias']:+.2f}: validation F1 {calibration['f1_before']:.3f}"
          f" -> {calibration['f1_after']:.3f}")
    meta = {
        "task": args.task,
        "dimension": args.dim,
        "method": args.method,
        "training": {
            "data": f"DESIGN.md synthetic {args.task} spec, D={args.dim}, {inliers} inliers / {num_points} points "
                    f"per training sample (test spec: {inliers} / {total}), placement {placement!r}",
            "placement": placement,
            "train_seed": TRAIN_SEED, "validation_seed": VALIDATION_SEED,
            "steps": args.steps, "batch_size": args.batch_size, "world_size": world, "lr": args.lr,
            "wall_s_this_run": round(time.monotonic() - began, 1),
            "wall_s_total": round(history[-1]["wall_s"], 1) if history else None,
            "loss": "balanced binary cross-entropy", "optimizer": "AdamW, cosine decay",
        },
        "metrics": {"validation": history[-1] if history else None},
        # The validation metrics above are before calibration; "calibration" has F1 before and after.
        "calibration": calibration,
        "inference": inference,
        "domain": checkpoint_domain(args.task, args.dim, num_points, placement),
        "reproduce": reproduce_command(args.argv),
    }
    if features is not None:
        meta["input_features"] = features
    path = save_checkpoint(model, meta, subspace_checkpoint_dir(args.checkpoints, args.method), name)
    print(f"saved {path}")
    if history:
        plot_training_curves({args.method: history}, out / "curves.png")


def _inference_settings(args: argparse.Namespace, default: dict) -> dict:
    """The Predictor settings to store: ``default_inference`` unless ``--grid-shifts`` overrides it."""
    if args.grid_shifts is None:
        return dict(default)
    return {"grid_shifts": args.grid_shifts, "shift_span": default.get("shift_span", DEFAULT_SHIFT_SPAN)}


def _calibrate_subspace_checkpoint(args: argparse.Namespace) -> None:
    """Calibrate a committed checkpoint after training; other metadata kept.

    Without ``--grid-shifts`` it calibrates a checkpoint trained before calibration was part of training (and
    refuses a calibrated one). With it, the checkpoint's inference switches to that many grids and the bias is
    calibrated again for the ensemble, on top of the earlier one (kept under ``calibration.previous``).
    """
    name = checkpoint_name(args.task, args.dim, args.method)
    directory = subspace_checkpoint_dir(args.checkpoints, args.method)
    loaded = load_checkpoint(directory / f"{name}.json")
    if "calibration" in loaded.meta and args.grid_shifts is None:
        raise SystemExit(f"{name} is already calibrated (bias {loaded.meta['calibration']['bias']:+.2f}); "
                         "pass --grid-shifts to recalibrate for a grid-shift ensemble")
    inference = _inference_settings(args, loaded.meta.get("inference", {"grid_shifts": 1}))
    model = loaded.predictor.model
    calibration = calibrate_logit_bias(model, args.task, args.dim, in_channels=loaded.predictor.in_channels,
                                       features=loaded.predictor.input_features,
                                       placement=loaded.meta.get("training", {}).get("placement", "spec"), **inference)
    keep = _recalibrated(loaded.meta, calibration, args.argv)
    if "calibration" in loaded.meta:
        keep["calibration"]["previous"] = loaded.meta["calibration"]
    keep["inference"] = inference
    print(f"{name}: logit bias {calibration['bias']:+.2f}, validation F1 {calibration['f1_before']:.3f} -> "
          f"{calibration['f1_after']:.3f} with {inference['grid_shifts']} grid(s); "
          f"saved {save_checkpoint(model, keep, directory, name)}")


def _calibrate_registration_checkpoint(args: argparse.Namespace, name: str, val_pairs) -> None:
    """``--calibrate-only``: calibrate the committed checkpoint ``name`` in ``args.checkpoints``, other metadata kept."""
    directory = Path(args.checkpoints)
    loaded = load_checkpoint(directory / f"{name}.json")
    if "calibration" in loaded.meta:
        raise SystemExit(f"{name} is already calibrated (T {loaded.meta['calibration']['temperature']:.3g}, "
                         f"b {loaded.meta['calibration']['shift']:+.3g})")
    calibration = registration.calibrate_registration(loaded.predictor, val_pairs)
    path = save_checkpoint(loaded.predictor.model, _recalibrated(loaded.meta, calibration, args.argv), directory, name)
    print(f"{name}: T {calibration['temperature']:.3f}, b {calibration['shift']:+.3f}, threshold "
          f"{calibration['threshold']:.2f}; validation ECE {calibration['ece_before']:.3f} -> "
          f"{calibration['ece_after']:.3f}, F1 {calibration['f1_at_0.5_before']:.3f} (p >= 0.5) -> "
          f"{calibration['f1_at_threshold_after']:.3f}; saved {path}")


def _fit_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The ``training.correspondence.fit`` arguments every correspondence task takes from the command line."""
    return {"config": _config(args), "batch_size": args.batch_size, "method": args.method,
            "checkpoints": args.checkpoints, "out": args.out, "init": args.init,
            "essential_weight": args.essential_loss, "reproduce": reproduce_command(args.argv)}


def _train_registration(args: argparse.Namespace) -> None:
    """``hdconv train registration [--method ours|ours-cross|yi] [--data DIR] [--calibrate-only]``."""
    data = Path(args.data) if args.data else registration.DATA_DIR
    name = registration.checkpoint_name(args.method)
    if args.calibrate_only:
        # The validation pairs alone (the last VALIDATION_PAIRS of the training split) suffice.
        validation = data / "validation.npz"
        val_pairs = (registration.load_split(validation) if validation.exists()
                     else registration.load_split(data / "train.npz")[-registration.VALIDATION_PAIRS:])
        _calibrate_registration_checkpoint(args, name, val_pairs)
        return
    pairs = registration.load_split(data / "train.npz")
    held_out = registration.VALIDATION_PAIRS
    train_pairs, val_pairs = pairs[:-held_out], pairs[-held_out:]
    feature_name = args.features or "coords"
    if feature_name not in registration.FEATURES:
        raise SystemExit(f"hdconv train registration: --features must be one of {list(registration.FEATURES)}, "
                         f"got {feature_name!r}")
    features = registration.FEATURES[feature_name]
    make_sample = functools.partial(registration.registration_sample, features=features)
    val = [make_sample(p, None) for p in val_pairs]
    ratios = [p.inlier_ratio for p in train_pairs]
    architecture = registration.default_architecture(args.method, feature_name)
    path = fit(task="registration", name=name, dimension=6, architecture=architecture,
               train_pairs=train_pairs, val_samples=val, make_sample=make_sample,
               data_description=(f"{data / 'train.npz'}: {len(train_pairs)} synthetic scan pairs "
                                 f"(hdcore.data.registration), FPFH correspondences, median inlier ratio "
                                 f"{np.median(ratios):.3f}; last {held_out} pairs held out for validation"),
               extra_meta={"features": feature_name, **({"input_features": features} if features else {})},
               **_fit_arguments(args))
    if path is not None:
        print(f"saved {path}")


def _train_essential(args: argparse.Namespace) -> None:
    """``hdconv train essential [--method ours|ours-sc|ours-sc-cross|ours-sc-hybrid|ours-sc-hybrid1|yi] [--data DIR] [--features coords|coords+ratio|coords+ratio+orientation+scale]
    [--train-points N] [--name NAME]``."""
    data = Path(args.data) if args.data else essential.DATA_DIR
    pairs = essential.load_training_pairs(data)
    if args.regime is not None:  # a subset of nearest-neighbour data: the mutual ones, or the ratio test's
        pairs = [regime_view(p, args.regime) for p in pairs]
    train_pairs, val_pairs = essential.split_validation(pairs, args.val_pairs)
    held_out = len(val_pairs)
    features = args.features or "coords"
    if features not in essential.FEATURES:
        raise SystemExit(f"hdconv train essential: --features must be one of {list(essential.FEATURES)}, "
                         f"got {features!r}")
    architecture = essential.default_architecture(args.method, features)
    with_ratios = features != "coords"
    max_matches = args.train_points or essential.MAX_TRAIN_MATCHES
    make_sample = functools.partial(essential.essential_sample, max_matches=max_matches, with_ratios=with_ratios,
                                    with_changes=features == KEYPOINT_FEATURES)
    val = [make_sample(p, None) for p in val_pairs]
    name = args.name or essential.CHECKPOINT_NAMES.get(args.method, f"essential-{args.method}")
    ratios = [p.inlier_ratio for p in train_pairs]
    config = {}
    summary = data / "train_summary.json"
    if summary.exists():
        config = json.loads(summary.read_text())
    stored = config.get("matcher") or "ratio"  # what the data was matched with; a --regime trains on a subset
    matcher = args.regime or stored
    descriptor = "rootsift" if config.get("rootsift") else "sift"  # the service computes the same for this net
    subset = f", the {args.regime!r} subset" if args.regime else ""
    path = fit(task="essential", name=name, dimension=4, architecture=architecture,
               train_pairs=train_pairs, val_samples=val, make_sample=make_sample,
               data_description=(f"{data / 'train*.npz'}: {len(train_pairs)} rendered calibrated image pairs "
                                 f"(hdcore.data.essential), {config.get('max_features', 2000)} {DESCRIPTOR_LABELS[descriptor]} keypoints, "
                                 f"matcher {stored!r}{subset}, hard fraction {config.get('hard_fraction', 0.0)}, median "
                                 f"inlier ratio {np.median(ratios):.3f}; last {held_out} pairs held out for "
                                 f"validation; at most {max_matches} matches per training sample"),
               extra_meta={"features": features, "matcher": matcher, "descriptor": descriptor},
               **_fit_arguments(args))
    if path is not None:
        print(f"saved {path}")


_HANDLERS = {"line": _train_subspace, "plane": _train_subspace, "registration": _train_registration,
             "essential": _train_essential}


def _train(args: argparse.Namespace) -> None:
    try:
        _HANDLERS[args.task](args)
    except FileNotFoundError as error:  # no training data: the message names the command that writes it
        raise SystemExit(str(error)) from error


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train TASK`` to the ``hdconv`` sub-commands."""
    train_parser = subparsers.add_parser("train", help="train a network; writes runs/<name>/ and checkpoints/<name>.*")
    train_parser.add_argument("task", choices=list(TASKS))
    train_parser.add_argument("--dim", type=int, choices=SUBSPACE_DIMS, help="D (line / plane)")
    train_parser.add_argument("--method", default="ours", help="ours | pointnet | deepsets_bn | deepsets_in | yi | ...")
    train_parser.add_argument("--steps", type=int, default=600)
    train_parser.add_argument("--batch-size", type=int, default=2)
    train_parser.add_argument("--lr", type=float, default=2e-3)
    train_parser.add_argument("--steps-per-epoch", type=int, default=50)
    train_parser.add_argument("--val-samples", type=int, default=6)
    train_parser.add_argument("--train-points", type=int, default=None,
                              help="points per training sample (default: the test spec's count)")
    train_parser.add_argument("--data", default=None, help="training data folder (registration / essential)")
    train_parser.add_argument("--seed", type=int, default=0)
    train_parser.add_argument("--out", default=None, help="run folder (default runs/<name>)")
    train_parser.add_argument("--checkpoints", default="checkpoints")
    train_parser.add_argument("--init", default=None,
                              help="registration / essential: checkpoint JSON whose weights start the run (fine-tuning)")
    train_parser.add_argument("--val-pairs", type=int, default=40,
                              help="essential: training pairs held out for validation, the last ones (at most 1/8)")
    train_parser.add_argument("--features", default=None,
                              choices=sorted(set(essential.FEATURES) | set(registration.FEATURES)),
                              help="registration / essential: network input features (default coords; "
                                   "coords+ratio adds the SIFT ratio and coords+ratio+orientation+scale the "
                                   "keypoints' SIFT orientation and scale change too (essential), coords+consistency "
                                   "the pairwise length-consistency counts (registration))")
    train_parser.add_argument("--name", default=None, help="essential: checkpoint name (default from --method)")
    train_parser.add_argument("--regime", default=None, choices=list(REGIMES),
                              help="essential: train on this subset of nearest-neighbour data (mutual_nn: the mutual "
                                   "nearest neighbours; ratio: the ratio test's); default all stored matches")
    train_parser.add_argument("--essential-loss", type=float, default=0.0,
                              help="essential: weight of Yi et al.'s essential-matrix loss beside the balanced BCE")
    train_parser.add_argument("--calibrate-only", action="store_true",
                              help="line / plane / registration: calibrate the committed checkpoint, no training")
    train_parser.add_argument("--placement", default=None, choices=["spec", "wide", "corner", "mixed"],
                              help="line / plane: where training samples place the subspace (default: mixed for "
                                   "the nets with neighbour features, else spec)")
    train_parser.add_argument("--grid-shifts", type=int, default=None,
                              help="line / plane: quantization grids the checkpoint's predictor averages "
                                   "(default: 4 below 1 %% inliers for ours, else 1); with --calibrate-only, switch "
                                   "a committed checkpoint to it and recalibrate")
    train_parser.set_defaults(run=_train)

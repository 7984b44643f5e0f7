"""``hdconv``: serve | train TASK | eval TASK | bench | data DATASET.

TASK is one of line, plane, registration, essential (DESIGN.md, "Command line"). Each command prints progress
and writes its results under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import runpy
import shlex
import sys
import time
from pathlib import Path

from hdcore.cli import data as data_cli
from hdcore.tasks import SUBSPACE_DIMS

__all__ = ["main"]

REPO = Path(__file__).resolve().parent.parent.parent


def _threads(n: int | None) -> None:
    import torch

    if n:
        torch.set_num_threads(n)


def _subspace_checkpoint_dir(checkpoints: str | Path, method: str) -> Path:
    """Where a line / plane checkpoint of ``method`` lives: the folder itself for ours, ``baselines/`` otherwise."""
    return Path(checkpoints) / ("baselines" if method != "ours" else "")


def _train_subspace(args: argparse.Namespace) -> None:
    from hdcore.checkpoints import save_checkpoint
    from hdcore.models import build_model
    from hdcore.training.loop import TrainConfig, distributed_context, train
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
    config = TrainConfig(steps=args.steps, lr=args.lr, steps_per_epoch=args.steps_per_epoch, seed=args.seed)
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
        "reproduce": "hdconv " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
    }
    if features is not None:
        meta["input_features"] = features
    path = save_checkpoint(model, meta, _subspace_checkpoint_dir(args.checkpoints, args.method), name)
    print(f"saved {path}")
    if history:
        from hdcore.eval.subspace import plot_training_curves

        plot_training_curves({args.method: history}, out / "curves.png")


def _inference_settings(args: argparse.Namespace, default: dict) -> dict:
    """The Predictor settings to store: ``default_inference`` unless ``--grid-shifts`` overrides it."""
    if args.grid_shifts is None:
        return dict(default)
    from hdcore.inference import DEFAULT_SHIFT_SPAN

    return {"grid_shifts": args.grid_shifts, "shift_span": default.get("shift_span", DEFAULT_SHIFT_SPAN)}


def _calibrate_subspace_checkpoint(args: argparse.Namespace) -> None:
    """Calibrate a committed checkpoint after training; other metadata kept.

    Without ``--grid-shifts`` it calibrates a checkpoint trained before calibration was part of training (and
    refuses a calibrated one). With it, the checkpoint's inference switches to that many grids and the bias is
    calibrated again for the ensemble, on top of the earlier one (kept under ``calibration.previous``).
    """
    from hdcore.checkpoints import load_checkpoint, save_checkpoint
    from hdcore.training.subspace import calibrate_logit_bias, checkpoint_name

    name = checkpoint_name(args.task, args.dim, args.method)
    directory = _subspace_checkpoint_dir(args.checkpoints, args.method)
    loaded = load_checkpoint(directory / f"{name}.json")
    if "calibration" in loaded.meta and args.grid_shifts is None:
        raise SystemExit(f"{name} is already calibrated (bias {loaded.meta['calibration']['bias']:+.2f}); "
                         "pass --grid-shifts to recalibrate for a grid-shift ensemble")
    inference = _inference_settings(args, loaded.meta.get("inference", {"grid_shifts": 1}))
    model = loaded.predictor.model
    calibration = calibrate_logit_bias(model, args.task, args.dim, in_channels=loaded.predictor.in_channels,
                                       features=loaded.predictor.input_features,
                                       placement=loaded.meta.get("training", {}).get("placement", "spec"), **inference)
    keep = {k: v for k, v in loaded.meta.items()
            if k not in ("name", "weights", "num_parameters", "architecture", "kernel", "channels", "sha256")}
    keep["calibration"] = {**calibration,
                           "applied_after_training_by": "hdconv " + " ".join(shlex.quote(a) for a in sys.argv[1:])}
    if "calibration" in loaded.meta:
        keep["calibration"]["previous"] = loaded.meta["calibration"]
    keep["inference"] = inference
    print(f"{name}: logit bias {calibration['bias']:+.2f}, validation F1 {calibration['f1_before']:.3f} -> "
          f"{calibration['f1_after']:.3f} with {inference['grid_shifts']} grid(s); "
          f"saved {save_checkpoint(model, keep, directory, name)}")


def _eval_subspace(args: argparse.Namespace) -> None:
    from hdcore.checkpoints import load_checkpoint
    from hdcore.eval.subspace import evaluate, plot_training_curves
    from hdcore.inference import Predictor
    from hdcore.training.subspace import checkpoint_name

    dims = args.dims or SUBSPACE_DIMS
    predictors: dict[str, dict[int, object]] = {}
    logs: dict[str, list] = {}
    methods = args.methods or ["ours", "pointnet", "deepsets_bn", "deepsets_in", "yi"]
    for method in methods:
        for d in dims:
            name = checkpoint_name(args.task, d, "ours" if method == "paper" else method)
            folder = args.paper_checkpoints if method == "paper" else _subspace_checkpoint_dir(args.checkpoints, method)
            path = Path(folder) / f"{name}.json"
            if path.exists():
                predictor = load_checkpoint(path).predictor
                if method == "paper":  # the paper's protocol: occupancy only, the plain grid
                    if predictor.in_channels != 1 or predictor.input_features is not None:
                        raise SystemExit(f"{path}: a paper-protocol net takes occupancy only (in_channels 1)")
                    predictor = Predictor(predictor.model, task=predictor.task, dimension=predictor.dimension,
                                          in_channels=1, device=predictor.device)
                predictors.setdefault(method, {})[d] = predictor
                if predictor.grid_shifts > 1 and method != "paper":  # the same network on the plain grid alone
                    predictors.setdefault(f"{method}_1grid", {})[d] = Predictor(
                        predictor.model, task=predictor.task, dimension=predictor.dimension,
                        in_channels=predictor.in_channels, device=predictor.device,
                        input_features=predictor.input_features)
                log = Path("runs") / name / "log.json"
                if d == args.curve_dim and log.exists():
                    logs[method] = json.loads(log.read_text())
            else:
                print(f"no checkpoint {path}: {method} left out at D={d}")
    command = "hdconv " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    shifted = args.samples if args.shifted_samples is None else args.shifted_samples
    result = evaluate(args.task, dims, predictors, samples=args.samples, out_dir=args.out, command=command,
                      merge=args.merge, shifted_samples=shifted)
    print(f"wrote {result.markdown_path}")
    if logs:
        path = Path(args.out) / f"{args.task}_fig4_training_d{args.curve_dim}.png"
        plot_training_curves(logs, path)
        print(f"wrote {path}")


def _task_module(task: str):
    import importlib

    return importlib.import_module(f"hdcore.training.{task}")


def _serve(args: argparse.Namespace) -> None:
    from service.main import serve
    from service.settings import Settings

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port),
                                   ("checkpoint_dir", args.checkpoints)) if v is not None}
    serve(Settings(**overrides))


def _bench(args: argparse.Namespace) -> None:
    script = REPO / "benchmarks" / f"{args.what}.py"
    if not script.exists():
        raise SystemExit(f"no benchmark {script}")
    sys.argv = [str(script), *args.rest]
    runpy.run_path(str(script), run_name="__main__")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hdconv", description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    sub = parser.add_subparsers(dest="command", required=True)

    serve = sub.add_parser("serve", help="run the HTTP service (configuration also from HDCONV_* variables)")
    serve.add_argument("--host")
    serve.add_argument("--port", type=int)
    serve.add_argument("--checkpoints", help="checkpoint folder (HDCONV_CHECKPOINT_DIR)")
    serve.set_defaults(run=_serve)

    train = sub.add_parser("train", help="train a network; writes runs/<name>/ and checkpoints/<name>.*")
    train.add_argument("task", choices=["line", "plane", "registration", "essential"])
    train.add_argument("--dim", type=int, choices=SUBSPACE_DIMS, help="D (line / plane)")
    train.add_argument("--method", default="ours", help="ours | pointnet | deepsets_bn | deepsets_in | yi | ...")
    train.add_argument("--steps", type=int, default=600)
    train.add_argument("--batch-size", type=int, default=2)
    train.add_argument("--lr", type=float, default=2e-3)
    train.add_argument("--steps-per-epoch", type=int, default=50)
    train.add_argument("--val-samples", type=int, default=6)
    train.add_argument("--train-points", type=int, default=None,
                       help="points per training sample (default: the test spec's count)")
    train.add_argument("--data", default=None, help="training data folder (registration / essential)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", default=None, help="run folder (default runs/<name>)")
    train.add_argument("--checkpoints", default="checkpoints")
    train.add_argument("--init", default=None,
                       help="registration / essential: checkpoint JSON whose weights start the run (fine-tuning)")
    train.add_argument("--val-pairs", type=int, default=40,
                       help="essential: training pairs held out for validation, the last ones (at most 1/8)")
    train.add_argument("--features", default=None, choices=["coords", "coords+ratio"],
                       help="essential: network input features (default coords; coords+ratio adds the SIFT ratio)")
    train.add_argument("--name", default=None, help="essential: checkpoint name (default from --method)")
    train.add_argument("--essential-loss", type=float, default=0.0,
                       help="essential: weight of Yi et al.'s essential-matrix loss beside the balanced BCE")
    train.add_argument("--calibrate-only", action="store_true",
                       help="line / plane: calibrate the logit bias of the committed checkpoint, no training")
    train.add_argument("--placement", default=None, choices=["spec", "wide", "corner", "mixed"],
                       help="line / plane: where training samples place the subspace (default: mixed for the nets "
                            "with neighbour features, else spec)")
    train.add_argument("--grid-shifts", type=int, default=None,
                       help="line / plane: quantization grids the checkpoint's predictor averages "
                            "(default: 4 below 1 %% inliers for ours, else 1); with --calibrate-only, switch a "
                            "committed checkpoint to it and recalibrate")
    train.set_defaults(run=lambda a: _train_subspace(a) if a.task in ("line", "plane")
                       else _task_module(a.task).train_cli(a))

    ev = sub.add_parser("eval", help="evaluate committed checkpoints; writes docs/results/<task>.md + JSON + PNG")
    ev.add_argument("task", choices=["line", "plane", "registration", "essential"])
    ev.add_argument("--dims", type=int, nargs="*", choices=SUBSPACE_DIMS)
    ev.add_argument("--samples", type=int, default=100,
                    help="line / plane: spec test samples per D (0 with --merge: keep the spec results)")
    ev.add_argument("--methods", nargs="*", default=None,
                    choices=["ours", "paper", "pointnet", "deepsets_bn", "deepsets_in", "yi"],
                    help="line / plane: methods to evaluate (default: ours and the baselines; with --merge the "
                         "others keep their rows); paper: the occupancy-only nets of --paper-checkpoints")
    ev.add_argument("--paper-checkpoints", default="runs/paper",
                    help="line / plane: folder of the occupancy-only 'paper protocol' nets "
                         "(scripts/paper_protocol_checkpoints.sh extracts them from git history)")
    ev.add_argument("--shifted-samples", type=int, default=None,
                    help="line / plane: placement-shifted test samples per D (default: --samples; 0: none)")
    ev.add_argument("--curve-dim", type=int, default=16)
    ev.add_argument("--data", default=None, help="test data folder (registration / essential)")
    ev.add_argument("--checkpoints", default="checkpoints")
    ev.add_argument("--out", default="docs/results")
    ev.add_argument("--merge", action="store_true",
                    help="line / plane: re-evaluate only --dims and keep the other dimensions of <out>/<task>.json")
    ev.set_defaults(run=lambda a: _eval_subspace(a) if a.task in ("line", "plane")
                    else _task_module(a.task).eval_cli(a))

    bench = sub.add_parser("bench", help="run a benchmark script from benchmarks/")
    bench.add_argument("what", nargs="?", default="engine", choices=["engine", "service"])
    bench.add_argument("rest", nargs=argparse.REMAINDER)
    bench.set_defaults(run=_bench)

    data_cli.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Console entry point."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _threads(args.threads)
    if args.command == "train" and args.task in ("line", "plane") and args.dim is None:
        raise SystemExit("hdconv train line|plane needs --dim")
    args.run(args)


if __name__ == "__main__":
    main()

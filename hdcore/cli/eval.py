"""``hdconv eval TASK``: evaluate committed checkpoints; writes ``docs/results/<task>.md`` + JSON + PNG.

Each task has its own options (``hdconv eval registration --help``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hdcore.checkpoints import load_checkpoint, reproduce_command
from hdcore.data.essential import REAL_ROOT
from hdcore.eval import essential as essential_eval
from hdcore.eval import registration as registration_eval
from hdcore.eval import subspace as subspace_eval
from hdcore.eval.registration_results import METHODS
from hdcore.geometry.matching import DEFAULT_CONTRAST_THRESHOLD
from hdcore.inference import Predictor
from hdcore.pipelines.essential import DEFAULT_IMAGE_CONTRAST_THRESHOLD
from hdcore.tasks import SUBSPACE_DIMS
from hdcore.training import essential, registration
from hdcore.training.plots import plot_training_curves
from hdcore.training.subspace import checkpoint_name

from .train import subspace_checkpoint_dir

__all__ = ["add_parser"]

SUBSPACE_METHODS = ("ours", "paper", "pointnet", "deepsets_bn", "deepsets_in", "yi")


def _eval_subspace(args: argparse.Namespace) -> None:
    dims = args.dims or SUBSPACE_DIMS
    predictors: dict[str, dict[int, object]] = {}
    logs: dict[str, list] = {}
    methods = args.methods or ["ours", "pointnet", "deepsets_bn", "deepsets_in", "yi"]
    for method in methods:
        for d in dims:
            name = checkpoint_name(args.task, d, "ours" if method == "paper" else method)
            folder = args.paper_checkpoints if method == "paper" else subspace_checkpoint_dir(args.checkpoints, method)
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
    shifted = args.samples if args.shifted_samples is None else args.shifted_samples
    result = subspace_eval.evaluate(args.task, dims, predictors, samples=args.samples, out_dir=args.out,
                                    command=reproduce_command(args.argv), merge=args.merge, shifted_samples=shifted)
    print(f"wrote {result.markdown_path}")
    if logs:
        path = Path(args.out) / f"{args.task}_fig4_training_d{args.curve_dim}.png"
        plot_training_curves(logs, path)
        print(f"wrote {path}")


def _eval_registration(args: argparse.Namespace) -> None:
    """Table 3 on the synthetic test split and the real reg3d pairs."""
    predictor = baseline = meta = None
    if args.checkpoints:
        folder = Path(args.checkpoints)
        loaded = load_checkpoint(folder / f"{args.model}.json")
        predictor, meta = loaded.predictor, loaded.meta
        if (folder / "baselines" / "registration-yi.json").exists():
            baseline = load_checkpoint(folder / "baselines" / "registration-yi.json").predictor
    limits = {}
    for item in args.limit:
        name, _, count = item.partition("=")
        limits[name] = int(count)
    data = Path(args.data) if args.data else registration.DATA_DIR
    evaluation = registration_eval.main_with_predictors(
        predictor,
        baseline,
        test_path=args.test or data / "test.npz",
        out_dir=args.out,
        real_root=args.real,
        max_pairs=args.pairs,
        methods=args.methods,
        pair_limits=limits,
        command=reproduce_command(args.argv),
        meta=meta,
    )
    print(evaluation.markdown_path.read_text())


def _essential_checkpoints(checkpoints: Path) -> list[Path]:
    """The checkpoints Table 4 compares: ours, ours + SC (and its wide-trained version, the correspondence
    default), Yi et al., and every (mutual) nearest-neighbour-trained net, the service's image default among them."""
    names = ["essential", "essential-sc", "essential-sc-wide", "baselines/essential-yi"]
    for pattern in ("essential-nn*.json", "essential-mnn*.json"):
        names += sorted(p.stem for p in checkpoints.glob(pattern))
        names += sorted(f"baselines/{p.stem}" for p in (checkpoints / "baselines").glob(pattern))
    return [checkpoints / f"{n}.json" for n in names if (checkpoints / f"{n}.json").exists()]


def _eval_essential(args: argparse.Namespace) -> None:
    """Table 4 on the synthetic test split and the real dev pairs (8,000 SIFT keypoints, nearest-neighbour
    matches; the ratio rows use their ratio-test subset)."""
    data = Path(args.data) if args.data else essential.NN_DATA_DIR
    test = str(data / "test.npz") if args.test is None else args.test
    paths = args.checkpoint or _essential_checkpoints(Path(args.checkpoints))
    predictors, regimes, settings, descriptors = essential_eval.load_predictors(paths)
    datasets = _essential_datasets(args, test, Path(args.validation) if args.validation else None, rootsift=False)
    # Networks trained on RootSIFT matches run on the same pairs matched with RootSIFT (same scenes and keypoints).
    alternates, labels = {}, {}
    if "rootsift" in descriptors.values():
        contrast = args.rootsift_contrast_threshold
        alternates["rootsift"] = _essential_datasets(
            args, args.rootsift_test or str(data) + "_rootsift/test.npz",
            Path(args.rootsift_validation) if args.rootsift_validation else None, rootsift=True, contrast=contrast)
        labels["rootsift"] = "RootSIFT" if contrast == DEFAULT_CONTRAST_THRESHOLD else f"RootSIFT (contrast {contrast:g})"
    results = essential_eval.evaluate(datasets, predictors, args.out, name=args.name, regimes=regimes,
                                      estimator_settings=settings, descriptors=descriptors, alternates=alternates,
                                      alternate_labels=labels)
    print(Path(results["files"][0]).read_text())


def _essential_datasets(args: argparse.Namespace, test: str, validation: Path | None, *, rootsift: bool,
                        contrast: float = DEFAULT_CONTRAST_THRESHOLD) -> dict:
    """The evaluated datasets of one descriptor: the synthetic test split (or the held-out training pairs of
    ``validation`` with ``--validation``) and the real dev pairs, matched with SIFT or RootSIFT at SIFT contrast
    threshold ``contrast`` (the stored splits were matched when they were made)."""
    datasets = essential_eval.load_datasets("" if args.validation else test, args.real, pairs=args.pairs,
                                            figure_pairs=args.figure_pairs, max_features=args.max_features,
                                            matcher=args.matcher, rootsift=rootsift, contrast_threshold=contrast)
    if args.validation:
        if validation is None:
            raise SystemExit("hdconv eval essential: --validation with a RootSIFT network needs "
                             "--rootsift-validation (its training data folder)")
        held_out = essential.split_validation(essential.load_training_pairs(validation), args.val_pairs)[1]
        datasets = {"synthetic validation": held_out, **datasets}
    return datasets


def _add_subspace(sub: argparse._SubParsersAction, task: str) -> None:
    parser = sub.add_parser(task, help=f"Table {1 if task == 'line' else 2}: {task} detection for D in {SUBSPACE_DIMS}")
    parser.add_argument("--dims", type=int, nargs="*", choices=SUBSPACE_DIMS)
    parser.add_argument("--samples", type=int, default=100,
                        help="spec test samples per D (0 with --merge: keep the spec results)")
    parser.add_argument("--methods", nargs="*", default=None, choices=SUBSPACE_METHODS,
                        help="methods to evaluate (default: ours and the baselines; with --merge the others keep "
                             "their rows); paper: the occupancy-only nets of --paper-checkpoints")
    parser.add_argument("--paper-checkpoints", default="runs/paper",
                        help="folder of the occupancy-only 'paper protocol' nets "
                             "(scripts/paper_protocol_checkpoints.sh extracts them from git history)")
    parser.add_argument("--shifted-samples", type=int, default=None,
                        help="placement-shifted test samples per D (default: --samples; 0: none)")
    parser.add_argument("--curve-dim", type=int, default=16)
    parser.add_argument("--checkpoints", default="checkpoints")
    parser.add_argument("--out", default="docs/results")
    parser.add_argument("--merge", action="store_true",
                        help="re-evaluate only --dims and keep the other dimensions of <out>/<task>.json")
    parser.set_defaults(run=_eval_subspace)


def _add_registration(sub: argparse._SubParsersAction) -> None:
    methods = list(METHODS)
    parser = sub.add_parser("registration", help="Table 3: synthetic test split and the real reg3d pairs")
    parser.add_argument("--checkpoints", default="checkpoints",
                        help="folder with <model>.json (+ baselines/registration-yi.json); '' for the rows "
                             "without a network only")
    parser.add_argument("--model", default="registration",
                        help="checkpoint name evaluated as 'Ours' (e.g. registration-cube for the 3^6 variant)")
    parser.add_argument("--data", default=None, help=f"test data folder (default {registration.DATA_DIR})")
    parser.add_argument("--test", default=None, help="test split npz (default <data>/test.npz)")
    parser.add_argument("--real", default=None, help="real data root ('' to skip; default ../shared/data/real)")
    parser.add_argument("--pairs", type=int, default=None, help="first N test pairs only")
    parser.add_argument("--methods", nargs="*", default=methods, choices=methods)
    parser.add_argument("--limit", action="append", default=[], help="METHOD=K: run METHOD on K pairs only")
    parser.add_argument("--out", default="docs/results")
    parser.set_defaults(run=_eval_registration)


def _add_essential(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("essential", help="Table 4: synthetic test split and the real pairs2d")
    parser.add_argument("--checkpoints", default="checkpoints",
                        help="folder of the compared checkpoints (essential, essential-sc, baselines/essential-yi, "
                             "essential-nn*)")
    parser.add_argument("--checkpoint", action="append", default=[],
                        help="checkpoint JSON (repeatable): evaluate these instead of the --checkpoints set")
    parser.add_argument("--data", default=None, help=f"test data folder (default {essential.NN_DATA_DIR})")
    parser.add_argument("--test", default=None, help="test split npz (default <data>/test.npz; '' to skip)")
    parser.add_argument("--pairs", type=int, default=None, help="first N test pairs only")
    parser.add_argument("--validation", default="", help="training data folder: evaluate its held-out pairs "
                        "(the last --val-pairs of train*.npz) as 'synthetic validation' instead of the test split")
    parser.add_argument("--val-pairs", type=int, default=30)
    parser.add_argument("--real", default=str(REAL_ROOT), help="real data root ('' to skip)")
    parser.add_argument("--max-features", type=int, default=8000, help="SIFT keypoints per real image")
    parser.add_argument("--matcher", default="nn", help="matcher of the real pairs (the ratio rows use a subset)")
    parser.add_argument("--rootsift-test", default=None,
                        help="the test split matched with RootSIFT, for networks trained on RootSIFT matches (default "
                             "<data>_rootsift/test.npz: hdconv data essential ... --rootsift)")
    parser.add_argument("--rootsift-validation", default=None,
                        help="with --validation: the RootSIFT training data folder of those networks")
    parser.add_argument("--rootsift-contrast-threshold", type=float, default=DEFAULT_IMAGE_CONTRAST_THRESHOLD,
                        help="SIFT contrast threshold of the RootSIFT matches (default: /v1/essential/images' "
                             "default; pass a --rootsift-test split made with it)")
    parser.add_argument("--figure-pairs", type=int, default=2, help="synthetic test pairs re-rendered for the figure")
    parser.add_argument("--out", default="docs/results")
    parser.add_argument("--name", default="essential", help="output file stem")
    parser.set_defaults(run=_eval_essential)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``eval TASK`` to the ``hdconv`` sub-commands."""
    parser = subparsers.add_parser("eval", help="evaluate committed checkpoints; writes docs/results/<task>.md + "
                                                "JSON + PNG")
    sub = parser.add_subparsers(dest="task", required=True, metavar="TASK")
    _add_subspace(sub, "line")
    _add_subspace(sub, "plane")
    _add_registration(sub)
    _add_essential(sub)

"""``hdconv-client``: the hdconv service from a shell.

Usage::

    hdconv-client [--url URL] [--api-key KEY] [--timeout S] [--json] COMMAND ...
    hdconv-client register SOURCE TARGET --voxel-size V [--out T.txt]
    hdconv-client essential IMAGE1 IMAGE2 --K fx,fy,cx,cy [--K2 ...]
    hdconv-client correspondences FILE.npy --task registration|essential [--voxel-size V | --K ...]
    hdconv-client colmap verify DATABASE [--estimator E] [--min-inliers N] [--max-pairs-in-flight K] [--overwrite]
    hdconv-client models
    hdconv-client health

``--url`` defaults to ``$HDCONV_URL``, else ``http://127.0.0.1:8000``; ``--api-key`` to ``$HDCONV_API_KEY``.
Output is human-readable unless ``--json`` (before or after the command) asks for one JSON object on stdout.

Exit status: 0 success; 1 the server answered with an error (message and request id on stderr);
2 bad usage or input (a missing file, a malformed ``--K``, a COLMAP database that cannot be verified); 3 no answer (connection refused, timeout);
4 answered, but nothing could be estimated (``transform`` / ``essential`` null) or, for ``health``, alive
but not ready.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from typing import Any, TextIO

import numpy as np

from . import _constants as C
from ._sync import Client
from .batch import error_record
from .errors import APIConnectionError, HdconvError
from .io import parse_intrinsics, read_correspondences, read_point_cloud, write_transform
from .types import EssentialResult, ModelInfo, RegistrationResult

__all__ = ["EXIT_CONNECTION", "EXIT_NO_ESTIMATE", "EXIT_SERVER", "EXIT_USAGE", "build_parser", "main"]

EXIT_SERVER = 1  # the server answered with an error status (or a body breaking the contract)
EXIT_USAGE = 2  # argparse's own code for bad usage; also bad local input
EXIT_CONNECTION = 3  # no answer: connection refused, DNS, timeout
EXIT_NO_ESTIMATE = 4  # answered, but nothing could be estimated / not ready


def _intrinsics(value: str) -> np.ndarray:
    try:
        return parse_intrinsics(value)
    except (ValueError, OSError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive(value: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return number


_ESSENTIAL_ESTIMATORS = "poselib_prosac (default) | poselib | magsac | ransac | weighted8pt"


def _add_estimate_options(parser: argparse.ArgumentParser, estimators: str, *, threshold: bool = True) -> None:
    """``--estimator`` (the names ``estimators`` lists), ``--threshold`` (inlier probability) and ``--model``."""
    parser.add_argument("--estimator", help=estimators)
    if threshold:
        parser.add_argument("--threshold", type=float, help="inlier probability threshold in [0, 1]")
    parser.add_argument("--model", help="checkpoint name (see `models`)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="hdconv-client",
        description="Call an hdconv server: point-cloud registration, essential matrices, models, health.",
        epilog="Exit status: 0 ok, 1 server error, 2 bad usage/input, 3 no answer, 4 nothing estimated / not ready.",
    )
    parser.add_argument(
        "--url", default=None, help=f"server URL (default: ${C.ENV_URL}, else {C.DEFAULT_BASE_URL})"
    )
    parser.add_argument("--api-key", default=None, help=f"API key (default: ${C.ENV_API_KEY})")
    parser.add_argument(
        "--timeout",
        type=_positive,
        default=C.DEFAULT_TIMEOUT,
        help="seconds per request (default: %(default)s)",
    )
    parser.add_argument(
        "--json", action="store_true", default=False, help="print one JSON object (for scripts)"
    )
    # The same flag after the command: SUPPRESS keeps the subparser from resetting the global value.
    json_flag = argparse.ArgumentParser(add_help=False)
    json_flag.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print one JSON object"
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, description: str, into: Any = commands) -> argparse.ArgumentParser:
        return into.add_parser(name, parents=[json_flag], help=help, description=description)

    register = command("register", "register two point clouds (.ply/.pcd/.xyz/.npy)",
                       "Estimate T_target_source (x_target = R x_source + t, metres) from two raw point clouds.")
    register.add_argument("source", help="source point cloud file")
    register.add_argument("target", help="target point cloud file")
    register.add_argument(
        "--voxel-size", type=_positive, required=True, help="metres, e.g. 0.05 for indoor scans"
    )
    register.add_argument("--out", help="write T_target_source here as a 4x4 text matrix")
    _add_estimate_options(register, "procrustes (default) | ransac | fgr | none", threshold=False)
    register.add_argument("--refine", help="icp (default) | none")

    essential = command("essential", "relative pose from two images",
                        "Estimate E, R, t (x_cam2 = R x_cam1 + t, unit t) from two PNG/JPEG images.")
    essential.add_argument("image1")
    essential.add_argument("image2")
    essential.add_argument(
        "--K", type=_intrinsics, required=True, help="camera 1 (and 2): fx,fy,cx,cy | 9 numbers | file"
    )
    essential.add_argument("--K2", type=_intrinsics, help="camera 2 intrinsics when they differ from --K")
    essential.add_argument("--max-features", type=int, help="SIFT keypoints per image")
    _add_estimate_options(essential, _ESSENTIAL_ESTIMATORS)
    essential.add_argument(
        "--matcher", help="putative matches: mutual_nn (server default) | ratio | nn | mutual_ratio | top2"
    )
    essential.add_argument("--ratio", type=float, help="Lowe's ratio threshold in (0, 1]")
    essential.add_argument("--contrast-threshold", type=float, help="SIFT contrast threshold (> 0)")
    essential.add_argument("--descriptor", help="sift | rootsift (default: the served network's own)")

    corr = command("correspondences", "filter correspondences from a .npy/.npz file",
                   "registration: [N, 6] (x y z x' y' z', metres); essential: [N, 4] (x1 y1 x2 y2, pixels).")
    corr.add_argument("file", help=".npy ([N, 6] or [N, 4]) or .npz (source/target or points1/points2)")
    corr.add_argument("--task", choices=("registration", "essential"), required=True)
    corr.add_argument("--voxel-size", type=_positive, help="metres (registration, required)")
    corr.add_argument(
        "--K", type=_intrinsics, help="intrinsics (essential, required): fx,fy,cx,cy | 9 numbers | file"
    )
    corr.add_argument("--K2", type=_intrinsics, help="camera 2 intrinsics (essential)")
    _add_estimate_options(
        corr, f"registration: procrustes | ransac | fgr | none; essential: {_ESSENTIAL_ESTIMATORS}"
    )
    corr.add_argument("--out", help="registration: write T_target_source here as a 4x4 text matrix")

    colmap = commands.add_parser(
        "colmap",
        help="COLMAP integration (needs the colmap extra: pip install 'hdconv-client[colmap]')",
        description="Work on a COLMAP database.",
    )
    colmap_commands = colmap.add_subparsers(dest="colmap_command", required=True, metavar="COLMAP_COMMAND")
    verify = command(
        "verify",
        "write the two-view geometries of a COLMAP database from the service",
        "Geometric verification through the service: for every matched image pair of DATABASE "
        "(raw matches, e.g. from match_exhaustive with skip_geometric_verification), write the inlier "
        "matches, E, F and config CALIBRATED to two_view_geometries, so that COLMAP's mapper runs on them. "
        "Pairs already verified are skipped unless --overwrite.",
        into=colmap_commands,
    )
    verify.add_argument("database", help="COLMAP database (.db) with keypoints and matches")
    _add_estimate_options(verify, _ESSENTIAL_ESTIMATORS)
    verify.add_argument(
        "--min-inliers",
        type=int,
        default=C.COLMAP_MIN_INLIERS,
        help="pairs with fewer inliers get no geometry (default: %(default)s, COLMAP's)",
    )
    verify.add_argument(
        "--min-confident",
        type=int,
        default=C.COLMAP_MIN_CONFIDENT,
        help="the service estimates nothing for a pair (no geometry) unless at least this many of its matches have "
             "probability >= 0.5; 0: estimate every pair (default: %(default)s, measured to keep or improve "
             "reconstructions and to skip the futile searches on pairs without a geometry)",
    )
    verify.add_argument(
        "--confident-search",
        action=argparse.BooleanOptionalAction,
        default=C.COLMAP_CONFIDENT_SEARCH,
        help="where the service's full search would run and 32 to half of a pair's predicted inliers have "
             "probability >= 0.5, it searches those alone (default: on, measured faster on pairs seen from far apart "
             "with the benchmark sequence's reconstruction unchanged; --no-confident-search: one search on every "
             "predicted inlier)",
    )
    verify.add_argument(
        "--max-error",
        type=_positive,
        default=C.COLMAP_MAX_ERROR,
        help="pixels: inliers lie within this Sampson distance of E (default: %(default)s; COLMAP's own is 4, "
             "measured worse around the service's E: docs/results/sfm.md)",
    )
    verify.add_argument(
        "--max-pairs-in-flight",
        type=int,
        default=C.COLMAP_MAX_PAIRS_IN_FLIGHT,
        help="most pairs sent and not yet answered (default: %(default)s)",
    )
    verify.add_argument("--batch-size", type=int, default=C.COLMAP_BATCH_SIZE, help="pairs per request (default: %(default)s)")
    verify.add_argument(
        "--overwrite", action="store_true", help="re-verify pairs that already have a two-view geometry"
    )
    verify.add_argument("--no-progress", action="store_true", help="no progress bar")

    commands.add_parser("models", parents=[json_flag], help="list the loaded models")
    commands.add_parser("health", parents=[json_flag], help="liveness and readiness")
    return parser


# -- output -------------------------------------------------------------------------------------------------


def _matrix(matrix: np.ndarray) -> str:
    return "\n".join("  " + " ".join(f"{value:12.6f}" for value in row) for row in np.atleast_2d(matrix))


def _rotation_angle(rotation: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(rotation)) - 1.0) / 2.0))))


def _summary(result: RegistrationResult | EssentialResult) -> str:
    """The last line of an estimate: inliers (of the matches found), model and total time."""
    count = f" of {result.num_correspondences} matches" if result.num_correspondences is not None else ""
    total = result.timing_ms.get("total")
    timing = f"model {result.model}" + (f", {total:.1f} ms" if isinstance(total, (int, float)) else "")
    return f"inliers {result.num_inliers}{count}; {timing}"


def _print_estimate(estimate: np.ndarray | None, header: str, missing: str, reason: str | None, out: TextIO) -> None:
    """Print ``header`` and the matrix, or why there is none."""
    if estimate is None:
        print(f"{missing}: {reason or 'not estimated'}", file=out)
    else:
        print(header, file=out)
        print(_matrix(estimate), file=out)


def _print_registration(result: RegistrationResult, out: TextIO) -> None:
    header = "T_target_source (x_target = R x_source + t, metres):"
    _print_estimate(result.transform, header, "no transform", result.reason, out)
    if result.transform is not None:
        print(
            f"rotation {_rotation_angle(result.transform[:3, :3]):.3f} deg, "
            f"translation {np.linalg.norm(result.transform[:3, 3]):.4f} m",
            file=out,
        )
    print(_summary(result), file=out)


def _print_essential(result: EssentialResult, out: TextIO) -> None:
    header = "E (u2^T E u1 = 0, normalized coordinates):"
    _print_estimate(result.essential, header, "no estimate", result.reason, out)
    if result.essential is not None:
        if result.rotation is not None:
            print(f"R (x_cam2 = R x_cam1 + t), {_rotation_angle(result.rotation):.3f} deg:", file=out)
            print(_matrix(result.rotation), file=out)
        if result.translation is not None:
            print("t (unit norm):", file=out)
            print(_matrix(result.translation), file=out)
    print(_summary(result), file=out)


def _print_models(models: list[ModelInfo], out: TextIO) -> None:
    if not models:
        print("no models loaded", file=out)
        return
    header = f"{'name':<28} {'task':<13} {'D':>3} {'parameters':>11}  sha256"
    print(header, file=out)
    for model in models:
        params = f"{model.num_parameters:,}" if model.num_parameters is not None else "?"
        dimension = model.dimension if model.dimension is not None else "?"
        print(
            f"{model.name:<28} {model.task:<13} {dimension:>3} {params:>11}  {(model.sha256 or '?')[:12]}",
            file=out,
        )


def _emit_json(payload: Any, out: TextIO) -> None:
    json.dump(payload, out, indent=2)
    out.write("\n")


# -- commands -----------------------------------------------------------------------------------------------


def _write_out(path: str | None, result: RegistrationResult, out: TextIO, as_json: bool) -> None:
    if path is None or result.transform is None:
        return
    write_transform(path, result.transform)
    if not as_json:
        print(f"wrote {path}", file=out)


def _given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The named options as keyword arguments of a client call (argparse's dest names are the SDK's)."""
    return {name: getattr(args, name) for name in names}


def _answer_registration(result: RegistrationResult, args: argparse.Namespace, out: TextIO) -> int:
    _emit_json(result.to_dict(), out) if args.json else _print_registration(result, out)
    _write_out(args.out, result, out, args.json)
    return 0 if result.transform is not None else EXIT_NO_ESTIMATE


def _answer_essential(result: EssentialResult, args: argparse.Namespace, out: TextIO) -> int:
    _emit_json(result.to_dict(), out) if args.json else _print_essential(result, out)
    return 0 if result.essential is not None else EXIT_NO_ESTIMATE


def _run(args: argparse.Namespace, client: Client, out: TextIO) -> int:
    if args.command == "register":
        source, target = read_point_cloud(args.source), read_point_cloud(args.target)
        options = _given(args, "voxel_size", "estimator", "refine", "model")
        return _answer_registration(client.registration_pointclouds(source, target, **options), args, out)
    if args.command == "essential":
        options = _given(args, "max_features", "estimator", "threshold", "model", "matcher", "ratio",
                         "contrast_threshold", "descriptor")
        result = client.essential_images(args.image1, args.image2, K1=args.K, K2=args.K2, **options)
        return _answer_essential(result, args, out)
    if args.command == "correspondences":
        first, second = read_correspondences(args.file, args.task)
        if args.task == "registration":
            options = _given(args, "voxel_size", "estimator", "threshold", "model")
            return _answer_registration(client.registration_correspondences(first, second, **options), args, out)
        options = _given(args, "estimator", "threshold", "model")
        result = client.essential_correspondences(first, second, K1=args.K, K2=args.K2, **options)
        return _answer_essential(result, args, out)
    if args.command == "colmap":
        return _colmap_verify(args, client, out)
    if args.command == "models":
        models = client.models()
        _emit_json({"models": [model.to_dict() for model in models]}, out) if args.json else _print_models(
            models, out
        )
        return 0
    # health: liveness, then readiness
    health = client.health()
    ready = client.ready()
    if args.json:
        _emit_json({"status": health.status, "ready": ready.ready, "readiness": ready.detail}, out)
    else:
        print(f"{client.base_url}: {health.status}, {'ready' if ready.ready else 'not ready'}", file=out)
    return 0 if health.ok and ready.ready else EXIT_NO_ESTIMATE


def _colmap_verify(args: argparse.Namespace, client: Client, out: TextIO) -> int:
    try:
        from . import colmap  # the optional extra (pycolmap): only this command needs it
    except ImportError as exc:  # the optional extra is missing: bad setup, said as such
        raise ValueError(str(exc)) from None
    options = _given(args, "estimator", "threshold", "model", "min_inliers", "min_confident", "confident_search",
                     "max_error", "max_pairs_in_flight", "batch_size", "overwrite")
    report = colmap.verify(args.database, client, progress=not args.no_progress, **options)
    _emit_json(report.to_dict(), out) if args.json else print(colmap.describe(report), file=out)
    return 0


def main(
    argv: Sequence[str] | None = None, *, stdout: TextIO | None = None, stderr: TextIO | None = None
) -> int:
    """Run the command line.

    Args:
        argv: arguments without the program name (None: ``sys.argv[1:]``).
        stdout, stderr: streams for results and messages (None: the process's).

    Returns:
        The exit status (see the module docstring); argparse exits with 2 itself on bad usage.
    """
    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "correspondences":
        if args.task == "registration" and args.voxel_size is None:
            parser.error("correspondences --task registration needs --voxel-size")
        if args.task == "essential" and args.K is None:
            parser.error("correspondences --task essential needs --K")
    url = args.url or os.environ.get(C.ENV_URL) or C.DEFAULT_BASE_URL
    api_key = args.api_key or os.environ.get(C.ENV_API_KEY) or None

    def fail(code: int, error: Exception, prefix: str = "") -> int:
        print(f"hdconv-client: error: {prefix}{error}", file=err)
        if args.json:
            _emit_json({"error": error_record(error)}, out)
        return code

    try:
        with Client(url, api_key=api_key, timeout=args.timeout) as client:
            return _run(args, client, out)
    except APIConnectionError as exc:
        return fail(EXIT_CONNECTION, exc, f"no answer from {url}: " if url not in str(exc) else "")
    except HdconvError as exc:
        return fail(EXIT_SERVER, exc)
    except (ValueError, OSError) as exc:  # bad local input: unreadable file, wrong shape, bad URL
        return fail(EXIT_USAGE, exc)


if __name__ == "__main__":  # pragma: no cover - `python -m hdconv_client.cli`
    sys.exit(main())

"""End-to-end registration of raw scan pairs: ours against FPFH + Open3D RANSAC (4M), side by side (issue 16).

For every pair both methods run back to back in one process (their order alternating from pair to pair), each
from the raw clouds, features included:

- **FPFH + RANSAC (4M)**: the Table-3 row from raw clouds: the same FPFH matches as ours (``match_pointclouds``),
  then Open3D's correspondence RANSAC (3-point samples, edge-length 0.9 and
  distance checkers, inlier distance 2v, at most 4,000,000 hypotheses, confidence 0.999, refit on its inliers).
  (Open3D's ``registration_ransac_based_on_feature_matching`` was 3-8x slower still on the first pairs.)
- **Ours**: ``hdcore.pipelines.registration.register_pointclouds``, what ``POST /v1/registration/pointclouds``
  runs: FPFH, faiss descriptor search, the network, the default estimator and
  point-to-plane ICP at the working resolution. Its per-stage times come from the pipeline's ``timing_ms``.

Also per pair, free of extra cost: our estimate before ICP, and with ``--legacy-icp`` the ICP this replaced
(point-to-point, clouds downsampled at v / 2, 50 iterations) on the same estimate, for its time and accuracy.

Datasets: the synthetic test split (scan pairs regenerated from their seeds, ``hdcore.data.scan_pairs``) and
the real ``reg3d`` pairs. Success as in the Table-3 eval (15 degrees, the pair's translation bound).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/registration_e2e.py --pairs 50 --threads 1 --out docs/results
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hdcore.checkpoints import load_checkpoint  # noqa: E402
from hdcore.data.registration import SPLIT_SEED_BASE  # noqa: E402
from hdcore.data.scan_pairs import generate_scan_pair  # noqa: E402
from hdcore.eval.registration import DEFAULT_REAL_ROOT  # noqa: E402
from hdcore.geometry.errors import registration_success, rotation_error_deg, translation_error  # noqa: E402
from hdcore.geometry.features import voxel_downsample  # noqa: E402
from hdcore.pipelines.registration import (  # noqa: E402
    DISTANCE_VOXELS,
    default_threshold,
    estimate_transform,
    match_pointclouds,
    register_pointclouds,
)

BASELINE_ITERATIONS = 4_000_000


def _cloud(points):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def baseline(source, target, voxel: float, seed: int) -> tuple[np.ndarray | None, float]:
    """FPFH + RANSAC (4M) from raw clouds, the Table-3 row: (T_target_source or None, seconds).

    The same FPFH matches as ours (``match_pointclouds``), then
    Open3D's correspondence RANSAC with at most 4M hypotheses (``estimate_transform(estimator="ransac")``).
    """
    start = time.perf_counter()
    matches = match_pointclouds(source, target, voxel)
    estimate = estimate_transform(matches.source_points, matches.target_points,
                                  np.ones(matches.num_correspondences), voxel_size=voxel, estimator="ransac",
                                  threshold=0.0, ransac_iterations=BASELINE_ITERATIONS, seed=seed)
    return estimate.transform, time.perf_counter() - start


def legacy_icp(source, target, T, voxel: float) -> tuple[np.ndarray, float]:
    """The ICP this issue replaced: point-to-point on clouds downsampled at v / 2, 50 iterations."""
    registration = o3d.pipelines.registration
    start = time.perf_counter()
    result = registration.registration_icp(
        _cloud(voxel_downsample(source, voxel / 2)), _cloud(voxel_downsample(target, voxel / 2)),
        DISTANCE_VOXELS * voxel, T, registration.TransformationEstimationPointToPoint(False),
        registration.ICPConvergenceCriteria(max_iteration=50),
    )
    refined = np.asarray(result.transformation, dtype=np.float64) if result.fitness > 0 else T
    return refined, time.perf_counter() - start


def _errors(T, pair) -> dict:
    if T is None:
        return {"success": False, "rre_deg": None, "rte": None}
    return {
        "success": bool(registration_success(T, pair["T"], pair["rre_max"], pair["rte_max"])),
        "rre_deg": float(rotation_error_deg(T[:3, :3], pair["T"][:3, :3])),
        "rte": float(translation_error(T[:3, 3], pair["T"][:3, 3])),
    }


def synthetic_pairs(count: int):
    for i in range(count):
        scan = generate_scan_pair(SPLIT_SEED_BASE["test"] + i)
        yield {"name": f"test-{i:05d}", "kind": scan.kind, "source": scan.source, "target": scan.target,
               "T": scan.T_target_source, "voxel": scan.voxel_size, "rre_max": scan.rre_max,
               "rte_max": scan.rte_max}


def real_pairs(root: Path):
    manifest = json.loads((root / "manifest.json").read_text())
    for entry in manifest["pairs"]:
        if entry["task"] != "reg3d":
            continue
        files = entry["files"]
        meta = json.loads((root / files["meta"]).read_text())
        yield {"name": entry["name"], "kind": entry["group"], "source": np.load(root / files["source"]),
               "target": np.load(root / files["target"]), "T": np.loadtxt(root / files["T_target_source"]),
               "voxel": float(meta["voxel_size"]), "rre_max": float(meta["rre_max_deg"]),
               "rte_max": float(meta["rte_max"])}


def run_pair(pair, predictor, threshold: float, index: int, legacy: bool, repeats: int) -> dict:
    row = {"pair": pair["name"], "kind": pair["kind"], "voxel": pair["voxel"],
           "points": [len(pair["source"]), len(pair["target"])]}
    base_times, ours_times, stages = [], [], []
    for r in range(repeats):
        order = ("baseline", "ours") if (index + r) % 2 == 0 else ("ours", "baseline")
        for which in order:
            if which == "baseline":
                T_base, seconds = baseline(pair["source"], pair["target"], pair["voxel"], seed=index)
                base_times.append(seconds)
            else:
                result = register_pointclouds(pair["source"], pair["target"], pair["voxel"], predictor,
                                              threshold=threshold, seed=index)
                ours_times.append(result.timing_ms["total"] / 1e3)
                stages.append(result.timing_ms)
    row["baseline"] = {**_errors(T_base, pair), "seconds": float(np.median(base_times))}
    row["ours"] = {**_errors(result.transform, pair), "seconds": float(np.median(ours_times)),
                   "stages_ms": {k: float(np.median([s.get(k, 0.0) for s in stages])) for k in stages[-1]},
                   "estimator": result.estimate.estimator if result.estimate else None,
                   "safeguard": bool(result.estimate.safeguard_triggered) if result.estimate else False,
                   "correspondences": result.matches.num_correspondences}
    estimate = result.estimate.transform if result.estimate else None
    row["ours_before_icp"] = _errors(estimate, pair)
    if legacy and estimate is not None:
        T_legacy, seconds = legacy_icp(pair["source"], pair["target"], estimate, pair["voxel"])
        row["ours_legacy_icp"] = {**_errors(T_legacy, pair), "icp_seconds": seconds}
    return row


def summarize(rows: list[dict]) -> dict:
    def rate(key):
        return float(np.mean([r[key]["success"] for r in rows if key in r])) if rows else float("nan")

    def med(values):
        values = [v for v in values if v is not None]
        return float(np.median(values)) if values else float("nan")

    base = med([r["baseline"]["seconds"] for r in rows])
    ours = med([r["ours"]["seconds"] for r in rows])
    stage_keys = sorted({k for r in rows for k in r["ours"]["stages_ms"]})
    summary = {
        "pairs": len(rows),
        "success_baseline": rate("baseline"), "success_ours": rate("ours"),
        "success_ours_before_icp": rate("ours_before_icp"),
        "median_seconds_baseline": base, "median_seconds_ours": ours, "ratio_of_medians": ours / base,
        "median_ratio": med([r["ours"]["seconds"] / r["baseline"]["seconds"] for r in rows]),
        "stages_ms_median": {k: med([r["ours"]["stages_ms"].get(k) for r in rows]) for k in stage_keys},
        "safeguard_rate": float(np.mean([r["ours"]["safeguard"] for r in rows])),
    }
    for key in ("baseline", "ours", "ours_before_icp", "ours_legacy_icp"):
        good = [r[key] for r in rows if key in r and r[key]["success"]]
        summary[f"rre_mean_success_{key}"] = float(np.mean([g["rre_deg"] for g in good])) if good else None
        summary[f"rte_mean_success_{key}"] = float(np.mean([g["rte"] for g in good])) if good else None
    if any("ours_legacy_icp" in r for r in rows):
        summary["success_ours_legacy_icp"] = rate("ours_legacy_icp")
        summary["legacy_icp_ms_median"] = med([1e3 * r["ours_legacy_icp"]["icp_seconds"] for r in rows
                                               if "ours_legacy_icp" in r])
    return summary


def write_markdown(results: dict, path: Path) -> None:
    lines = ["# Registration end to end: ours against FPFH + RANSAC (4M)", "",
             f"Generated by `{results['command']}` on {results['date']} ({results['machine']}). Both methods ran "
             "on every pair back to back in one process, from the raw clouds, features included; times are "
             "medians over the pairs of each method's per-pair median. See `benchmarks/registration_e2e.py`.",
             "", "| dataset | pairs | success RANSAC 4M (%) | success ours (%) | median s RANSAC 4M | median s ours "
             "| ratio of medians | features ms | matching ms | network ms | estimate ms | ICP ms | safeguard (%) |",
             "| --- |" + " ---: |" * 12]
    for name, s in results["summaries"].items():
        st = s["stages_ms_median"]
        lines.append(
            f"| {name} | {s['pairs']} | {100 * s['success_baseline']:.1f} | {100 * s['success_ours']:.1f} | "
            f"{s['median_seconds_baseline']:.3f} | {s['median_seconds_ours']:.3f} | {s['ratio_of_medians']:.2f} | "
            f"{st.get('features', 0):.0f} | {st.get('matching', 0):.0f} | {st.get('network', 0):.0f} | "
            f"{st.get('estimate', 0):.0f} | {st.get('refine', 0):.0f} | {100 * s['safeguard_rate']:.0f} |")
    lines += ["", "Accuracy (means over successful pairs; RE degrees / TE metres):", "",
              "| dataset | RANSAC 4M | ours (ICP) | ours before ICP | ours, legacy ICP (ms) |", "| --- | --- | --- | --- | --- |"]
    for name, s in results["summaries"].items():
        def cell(key, s=s):
            re_, te = s.get(f"rre_mean_success_{key}"), s.get(f"rte_mean_success_{key}")
            return "—" if re_ is None else f"{re_:.2f} / {te:.3f}"
        legacy = cell("ours_legacy_icp")
        if "legacy_icp_ms_median" in s:
            legacy += f" ({s['legacy_icp_ms_median']:.0f} ms, success {100 * s['success_ours_legacy_icp']:.1f} %)"
        lines.append(f"| {name} | {cell('baseline')} | {cell('ours')} | {cell('ours_before_icp')} | {legacy} |")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=50, help="synthetic test pairs (first N seeds)")
    parser.add_argument("--real", default=str(DEFAULT_REAL_ROOT), help="real data root ('' to skip)")
    parser.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "registration.json"))
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=1, help="runs per synthetic pair and method (median)")
    parser.add_argument("--real-repeats", type=int, default=3, help="runs per real pair and method (median)")
    parser.add_argument("--legacy-icp", action="store_true", help="also time the replaced ICP")
    parser.add_argument("--out", default="docs/results")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    loaded = load_checkpoint(args.checkpoint)
    predictor, threshold = loaded.predictor, default_threshold(loaded.meta)
    datasets = {f"synthetic test ({args.pairs} pairs)": synthetic_pairs(args.pairs)}
    if args.real:
        datasets["real (reg3d)"] = real_pairs(Path(args.real))
    warm = next(iter(synthetic_pairs(1)))
    register_pointclouds(warm["source"], warm["target"], warm["voxel"], predictor)  # untimed warm-up
    results = {"command": "python benchmarks/registration_e2e.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "machine": f"{platform.machine()}, Open3D {o3d.__version__}, torch threads {args.threads}, "
                          f"threshold {threshold:g}",
               "summaries": {}, "per_pair": {}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, pairs in datasets.items():
        rows = []
        repeats = args.real_repeats if name.startswith("real") else args.repeats
        for index, pair in enumerate(pairs):
            rows.append(run_pair(pair, predictor, threshold, index, args.legacy_icp, repeats))
            r = rows[-1]
            print(f"{name} {r['pair']} {r['kind']}: base {r['baseline']['success']} {r['baseline']['seconds']:.3f}s"
                  f" | ours {r['ours']['success']} {r['ours']['seconds']:.3f}s "
                  f"{ {k: round(v) for k, v in r['ours']['stages_ms'].items()} } {r['ours']['estimator']}",
                  flush=True)
        results["per_pair"][name] = rows
        results["summaries"][name] = summarize(rows)
        print(json.dumps(results["summaries"][name], indent=1), flush=True)
    (out / "registration_e2e.json").write_text(json.dumps(results, indent=1) + "\n")
    write_markdown(results, out / "registration_e2e.md")
    print((out / "registration_e2e.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

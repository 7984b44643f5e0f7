"""How many synthetic test pairs no support-maximizing estimator can register (not in CI).

An experiment behind the registration issue's closing note, kept so its numbers can be reproduced. RANSAC, FGR and
(weighted) Procrustes all prefer the transform that the most (or the most probable) correspondences agree with.
A pair is *ambiguous* when some wrong transform (failing the success criterion) has at least as much support as
the ground truth, support being the number of correspondences within the inlier distance 2v (the ground-truth
label's own test); *another mode* when that transform is also more than 30° off in rotation (not a near miss
that a refinement could mend). Symmetric objects and box-shaped rooms give FPFH such alternatives: the matches of a
symmetric part form a second 3-D "plane" in 6-D, as dense as the true one.

Wrong transforms are searched with the evaluation's estimators: Open3D RANSAC (1M hypotheses, confidence 0.999)
on all correspondences with two seeds, and RANSAC and robust Procrustes on the network's p >= 0.5. The count of
ambiguous pairs is therefore a lower bound, and ``1 - (ambiguous + under 3 true correspondences) / pairs`` an
upper bound on the success rate of any estimator that picks the best-supported transform, whatever filter runs
first. The network's summed probability over each transform's supporters is reported too: a filter that
preferred the true plane would show it there.

    python benchmarks/registration_ambiguity.py [--model checkpoints/registration.json] [--pairs 200]
        [--out docs/results]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
from _common import model_and_pairs
from tqdm import tqdm

from hdcore.data.registration_io import load_pairs
from hdcore.geometry.errors import registration_success, rotation_error_deg
from hdcore.geometry.rigid import apply_transform
from hdcore.pipelines.registration import DISTANCE_VOXELS, correspondence_input, estimate_transform

RANSAC_SEARCH = 1_000_000  # hypotheses per RANSAC run of the search (a lower bound either way)
DISTINCT_DEG = 30.0  # a wrong transform this far in rotation is another mode, not a near miss of the truth


def _support(T: np.ndarray, source: np.ndarray, target: np.ndarray, voxel: float) -> np.ndarray:
    """bool [N]: correspondences within the inlier distance 2v under T."""
    return np.linalg.norm(apply_transform(T, source) - target, axis=1) < DISTANCE_VOXELS * voxel


def analyse(pair, predictor) -> dict:
    """One pair's ground-truth support, the best-supported wrong transform found, and network-weighted supports."""
    source, target = pair.source.astype(np.float64), pair.target.astype(np.float64)
    v = pair.voxel_size
    p = np.asarray(predictor.predict([correspondence_input(source, target, v, features=predictor.input_features)])[0],
                   np.float64)
    candidates = []
    for seed in (0, 1):
        candidates.append(estimate_transform(source, target, np.ones(len(source)), voxel_size=v, estimator="ransac",
                                             ransac_iterations=RANSAC_SEARCH, seed=seed).transform)
    for estimator in ("ransac", "procrustes"):
        candidates.append(estimate_transform(source, target, p, voxel_size=v, estimator=estimator,
                                             ransac_iterations=RANSAC_SEARCH, seed=0).transform)
    truth = _support(pair.T_target_source, source, target, v)
    wrong = [(T, _support(T, source, target, v)) for T in candidates
             if T is not None and not registration_success(T, pair.T_target_source, pair.rre_max, pair.rte_max)]
    best, best_support = max(wrong, key=lambda c: c[1].sum()) if wrong else (None, np.zeros_like(truth))
    rre = float(rotation_error_deg(best[:3, :3], pair.T_target_source[:3, :3])) if best is not None else None
    ambiguous = bool(best is not None and best_support.sum() >= truth.sum())
    return {"pair": pair.name, "kind": pair.kind, "correspondences": len(source),
            "true_support": int(truth.sum()), "wrong_support": int(best_support.sum()), "wrong_rre_deg": rre,
            "true_weighted": float(p[truth].sum()), "wrong_weighted": float(p[best_support].sum()),
            "ambiguous": ambiguous, "distinct": bool(ambiguous and rre > DISTINCT_DEG)}


def _table(rows: list[dict]) -> str:
    kinds = Counter(r["kind"] for r in rows)
    lines = [("| scene kind | pairs | ambiguous | of which another mode (RE > 30°) | under 3 true correspondences | "
              "success bound (%) | ambiguous where the network's weighted support prefers the truth |"),
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for kind in [*sorted(kinds), "all"]:
        group = [r for r in rows if kind in ("all", r["kind"])]
        ambiguous = [r for r in group if r["ambiguous"]]
        few = [r for r in group if not r["ambiguous"] and r["true_support"] < 3]
        prefers = sum(r["true_weighted"] > r["wrong_weighted"] for r in ambiguous)
        bound = 100 * (1 - (len(ambiguous) + len(few)) / len(group))
        distinct = sum(r["distinct"] for r in ambiguous)
        lines.append(f"| {kind} | {len(group)} | {len(ambiguous)} | {distinct} | {len(few)} | {bound:.1f} | "
                     f"{prefers} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="checkpoints/registration.json", help="the bundled cross net by default")
    parser.add_argument("--data", default="data_cache/registration/test.npz")
    parser.add_argument("--pairs", type=int, default=200)
    args, predictor, pairs = model_and_pairs(parser, load_pairs)
    rows = [analyse(pair, predictor) for pair in tqdm(pairs, desc="pairs")]
    command = "python benchmarks/registration_ambiguity.py " + " ".join(
        f"--{k} {v}" for k, v in (("model", args.model), ("pairs", args.pairs)))
    text = (f"# Registration: pairs that favour a wrong transform\n\nGenerated by `{command}` "
            f"({len(rows)} synthetic test pairs). See the script's docstring for the definitions.\n\n"
            f"{_table(rows)}\n")
    out = Path(args.out)
    (out / "registration_ambiguity.md").write_text(text)
    (out / "registration_ambiguity.json").write_text(json.dumps({"command": command, "pairs": rows}, indent=1))
    print(text)


if __name__ == "__main__":
    main()

"""Exact nearest-neighbour search of FPFH descriptors: faiss flat index, scipy cKDTree, Open3D KDTreeFlann and a
chunked torch matmul (issue 16; the table in docs/architecture.md). Not part of CI.

Descriptors are the FPFH of synthetic test scans (``hdcore.data.scan_pairs``) at 5 cm and 2.5 cm, plus a random
set with many all-zero rows (the descriptors of isolated points). One thread each; wall time of one search, and the
fraction of rows whose neighbour equals scipy's float64 answer.

    OMP_NUM_THREADS=1 python benchmarks/descriptor_search.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import faiss
import numpy as np
import open3d as o3d
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdcore.data.registration import SPLIT_SEED_BASE  # noqa: E402
from hdcore.data.scan_pairs import generate_scan_pair  # noqa: E402
from hdcore.geometry.features import compute_fpfh, voxel_downsample  # noqa: E402


def faiss_flat(s, t):
    index = faiss.IndexFlatL2(t.shape[1])
    index.add(t)
    return index.search(s, 1)[1][:, 0]


def scipy_tree(s, t):
    return cKDTree(t.astype(np.float64)).query(s.astype(np.float64), k=1)[1]


def open3d_tree(s, t):
    feature = o3d.pipelines.registration.Feature()
    feature.data = t.T.astype(np.float64)
    tree = o3d.geometry.KDTreeFlann(feature)
    return np.array([tree.search_knn_vector_xd(row.astype(np.float64), 1)[1][0] for row in s])


def torch_matmul(s, t, chunk=2048):
    S, T = torch.from_numpy(s), torch.from_numpy(t)
    norms = (T * T).sum(1)
    return torch.cat([torch.addmm(norms[None], S[i : i + chunk], T.T, alpha=-2).argmin(1)
                      for i in range(0, len(S), chunk)]).numpy()


def main() -> int:
    torch.set_num_threads(1)
    faiss.omp_set_num_threads(1)
    cases = []
    for i, voxel in ((0, 0.05), (3, 0.05), (0, 0.025), (3, 0.025)):
        scan = generate_scan_pair(SPLIT_SEED_BASE["test"] + i)
        cases.append((f"test-{i:05d} ({scan.kind}) at {voxel} m",
                      compute_fpfh(voxel_downsample(scan.source, voxel), voxel),
                      compute_fpfh(voxel_downsample(scan.target, voxel), voxel)))
    rng = np.random.default_rng(0)
    s, t = rng.random((8000, 33)).astype(np.float32), rng.random((8000, 33)).astype(np.float32)
    s[:3000] = t[:3000] = 0.0
    cases.append(("random 8000 x 8000, 3000 zero rows each", s, t))
    methods = {"faiss flat": faiss_flat, "scipy cKDTree": scipy_tree, "Open3D KDTreeFlann": open3d_tree,
               "torch matmul": torch_matmul}
    print("| descriptors | " + " | ".join(methods) + " |")
    print("| --- |" + " ---: |" * len(methods))
    for name, s, t in cases:
        reference = scipy_tree(s, t)
        cells = []
        for method in methods.values():
            start = time.perf_counter()
            found = method(s, t)
            cells.append(f"{1e3 * (time.perf_counter() - start):.0f} ms ({np.mean(found == reference):.4f})")
        print(f"| {name}, {len(s)} x {len(t)} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

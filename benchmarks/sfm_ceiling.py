"""Ceiling of the `colmap verify` pipeline without the production network: the 2,000-match throughput database
of ``benchmarks/sfm.py`` verified against a server running the client tests' tiny untrained checkpoints
(U-Nets with channels [4, 8]). Everything else is real: reading the database, encoding, HTTP, the server's
parsing, batching and estimator, and the writes.

``python benchmarks/sfm_ceiling.py [--threshold P]`` (after ``benchmarks/sfm.py``, which writes
``data_cache/sfm/throughput.db``). The untrained network's probabilities are arbitrary: at the default threshold
it keeps nothing and no estimator runs; ``--threshold 0`` hands every match to the estimator.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "clients" / "python"), str(REPO / "clients" / "python" / "tests")]

from client_server import start_server, write_checkpoints  # noqa: E402
from hdconv_client import Client, colmap  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database", type=Path, default=REPO / "data_cache" / "sfm" / "throughput.db")
    parser.add_argument("--threshold", type=float, default=None)
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp())
    server = start_server(write_checkpoints(work / "checkpoints"), work / "server.log")
    try:
        database = Path(shutil.copyfile(args.database, work / "throughput.db"))
        with Client(server.base_url, api_key=server.api_key, timeout=600) as client:
            load = os.getloadavg()[0]
            report = colmap.verify(database, client, threshold=args.threshold, overwrite=True, progress=False)
        print(f"{colmap.describe(report)}; load average {load:.1f}")
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

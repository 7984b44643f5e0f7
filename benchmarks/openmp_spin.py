"""``colmap verify`` throughput against a service (OpenMP, search) or client setting (not in CI, not a test).

``hdcore.openmp`` starts the service with ``GOMP_SPINCOUNT=30000`` (libgomp's own default: 300,000). This measures
what that buys: per round and per setting it starts a real ``python -m service.main`` (all of ``checkpoints/``,
the service's defaults otherwise) with the setting in its environment, verifies two throughput databases with
``benchmarks/sfm.py``'s ``verify_hdconv`` (:func:`hdconv_client.colmap.verify`, timed as there), and records
pairs/s and the server's CPU seconds (from ``/proc``). The settings alternate within each round, since this machine's speed drifts by more than
the effect. Databases, from ``WORK/synthetic_raw.db`` (written by ``benchmarks/sfm.py``): every pair resampled to
2,000 matches (``padded``: mostly random pairings of views that do not overlap) and only the pairs with at least
1,000 raw matches (``overlapping``)::

    python benchmarks/openmp_spin.py --work /tmp/sfmwork --rounds 3 \\
        --out docs/results/openmp_spin.json --plot docs/openmp_spin.png

A setting is ``default`` (no variable: the service sets its own), a number (``GOMP_SPINCOUNT``) or ``PASSIVE``
(``OMP_WAIT_POLICY=PASSIVE``); or ``search:E`` / ``search:none``, the service's own OpenMP setting with a copy of
``checkpoints/`` in which the verifying model (``essential-sc-wide``) has ``estimator_search_inliers`` set to E or
removed (one PoseLib search on every row)::

    python benchmarks/openmp_spin.py --work /tmp/sfmwork --rounds 3 --settings search:none search:128 search:256

``threads:N`` serves with ``HDCONV_THREADS=N`` (torch intra-op threads of the model thread; unset: torch's default,
every core) and ``estimators:N`` with ``HDCONV_ESTIMATOR_THREADS=N``; comma-joined, they combine::

    python benchmarks/openmp_spin.py --work /tmp/sfmwork --rounds 3 --settings default threads:1 threads:1,estimators:1

``confident:K`` serves with the defaults and has ``colmap verify`` send ``min_confident`` K (the service runs no
estimator where fewer than K matches have p >= 0.5; the client's default is
``hdconv_client.colmap.DEFAULT_MIN_CONFIDENT``)::

    python benchmarks/openmp_spin.py --work /tmp/sfmwork --rounds 3 --settings confident:0 confident:3 confident:8 \
        --out docs/results/colmap_min_confident.json --plot docs/colmap_min_confident.png

``confident-search:on`` / ``confident-search:off`` serve with the defaults and have ``colmap verify`` send
``confident_search`` true / false (the client's default is ``hdconv_client.colmap.DEFAULT_CONFIDENT_SEARCH``)::

    python benchmarks/openmp_spin.py --work /tmp/sfmwork --rounds 3 --settings confident-search:off \
        confident-search:on --out docs/results/colmap_confident_search.json --plot docs/colmap_confident_search.png
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
from pathlib import Path

import sfm  # benchmarks/sfm.py: its resample_matches, and the import paths of the client
from hdconv_client import colmap as hdconv_colmap
from matplotlib.figure import Figure

from hdcore.cli.bench_service import Server
from hdcore.openmp import SPIN_COUNT

REPO = Path(__file__).resolve().parents[1]
VERIFY_MODEL = "essential-sc-wide"  # the net colmap verify gets (CORRESPONDENCES_MODEL)
WORKLOADS = {"padded": 0, "overlapping": 1000}  # name -> least raw matches a pair needs to be kept


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _checkpoints(setting: str, work: Path) -> Path:
    """``checkpoints/``, or for ``search:E`` a copy under ``work`` with the verifying model's search size set."""
    if not setting.startswith("search:"):
        return REPO / "checkpoints"
    value = setting.split(":", 1)[1]
    folder = work / f"checkpoints_{setting.replace(':', '_')}"
    shutil.copytree(REPO / "checkpoints", folder, dirs_exist_ok=True)
    path = folder / f"{VERIFY_MODEL}.json"
    meta = json.loads(path.read_text())
    if value == "none":
        meta.pop("estimator_search_inliers", None)
    else:
        meta["estimator_search_inliers"] = {"poselib_prosac": int(value)}
    path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return folder


def _min_confident(setting: str) -> int:
    """The ``min_confident`` colmap verify sends: K for ``confident:K``, else the client's default."""
    if setting.startswith("confident:"):
        return int(setting.split(":", 1)[1])
    return hdconv_colmap.DEFAULT_MIN_CONFIDENT


def _confident_search(setting: str) -> bool:
    """The ``confident_search`` colmap verify sends: on / off for ``confident-search:on|off``, else the client's
    default."""
    if setting.startswith("confident-search:"):
        value = setting.split(":", 1)[1]
        if value not in ("on", "off"):
            raise ValueError(f"confident-search takes on or off, got {setting!r}")
        return value == "on"
    return hdconv_colmap.DEFAULT_CONFIDENT_SEARCH


def _environment(setting: str) -> None:
    for name in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY"):
        os.environ.pop(name, None)  # this process's own hdcore import set GOMP_SPINCOUNT
    if setting.startswith(("search:", "confident:", "confident-search:")) or _server_settings(setting):
        return
    if setting == "PASSIVE":
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    elif setting != "default":
        os.environ["GOMP_SPINCOUNT"] = str(int(setting))


_SERVER_SETTINGS = {"threads": "threads", "estimators": "estimator_threads"}  # setting prefix -> HDCONV_* name


def _server_settings(setting: str) -> dict[str, str]:
    """``threads:N`` / ``estimators:M`` (comma-joined) -> the service settings they set; {} for other settings."""
    parts = dict(part.split(":", 1) for part in setting.split(",") if ":" in part)
    if not parts or not set(parts) <= set(_SERVER_SETTINGS):
        return {}
    return {_SERVER_SETTINGS[key]: value for key, value in parts.items()}


def measure(setting: str, databases: dict[str, Path], work: Path) -> dict[str, dict]:
    """One server with ``setting``; per workload: pairs, seconds, pairs/s and the server's CPU seconds."""
    _environment(setting)
    server = Server(_checkpoints(setting, work), work, **_server_settings(setting))
    out = {}
    try:
        for name, source in databases.items():
            copy = work / f"{name}_run.db"
            shutil.copyfile(source, copy)
            cpu = _cpu_seconds(server.process.pid)
            timing = sfm.verify_hdconv(copy, server.url, None, hdconv_colmap.DEFAULT_MAX_PAIRS_IN_FLIGHT,
                                       hdconv_colmap.DEFAULT_BATCH_SIZE,  # the call benchmarks/sfm.py times
                                       min_confident=_min_confident(setting),
                                       confident_search=_confident_search(setting))
            pairs = timing["report"]["verified"]
            out[name] = {"pairs": pairs, "seconds": timing["seconds"], "pairs_per_second": pairs / timing["seconds"],
                         "server_cpu_s": _cpu_seconds(server.process.pid) - cpu}
    finally:
        server.stop()
    return out


def _label(setting: str) -> str:
    if setting == "search:none":
        return f"{VERIFY_MODEL}, one PoseLib search"
    if setting.startswith("search:"):
        return f"{VERIFY_MODEL}, 2 subset searches of E = {setting.split(':', 1)[1]}"
    if setting.startswith("confident:"):
        return f"colmap verify --min-confident {_min_confident(setting)}"
    if setting.startswith("confident-search:"):
        return f"colmap verify --{'' if _confident_search(setting) else 'no-'}confident-search"
    if setting == "default":
        return f"hdconv's default (GOMP_SPINCOUNT={SPIN_COUNT})"
    if _server_settings(setting):
        return ", ".join(f"HDCONV_{name.upper()}={value}" for name, value in _server_settings(setting).items())
    if setting == "PASSIVE":
        return "OMP_WAIT_POLICY=PASSIVE"
    return f"GOMP_SPINCOUNT={setting}" + (" (libgomp's default)" if setting == "300000" else "")


def plot(results: dict, path: Path) -> None:
    figure = Figure(figsize=(9, 3.6))
    for ax, name in zip(figure.subplots(1, len(WORKLOADS)), WORKLOADS, strict=True):
        for index, setting in enumerate(results["settings"]):
            values = [r[setting][name]["pairs_per_second"] for r in results["rounds"]]
            ax.plot(range(1, len(values) + 1), values, "o-", color=f"C{index}",
                    label=f"{_label(setting)}: median {statistics.median(values):.1f}")
        ax.set(title=f"{name} ({results['rounds'][0][results['settings'][0]][name]['pairs']} pairs, 2,000 matches)",
               xlabel="round (settings alternated)", ylabel="pairs / s")
        ax.set_xticks(range(1, len(results["rounds"]) + 1))
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    figure.suptitle("colmap verify through the service, by setting (2 CPU cores)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/sfmwork"), help="holds benchmarks/sfm.py's synthetic_raw.db")
    parser.add_argument("--settings", nargs="+", default=["default", "300000"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="JSON of every round")
    parser.add_argument("--plot", type=Path, default=None, help="PNG of pairs/s per round")
    parser.add_argument("--replot", type=Path, default=None, help="only draw --plot from this earlier --out JSON")
    args = parser.parse_args()
    if args.replot is not None:
        plot(json.loads(args.replot.read_text()), args.plot)
        return
    raw = args.work / "synthetic_raw.db"
    if not raw.is_file():
        sys.exit(f"{raw} is missing: run benchmarks/sfm.py --datasets synthetic --work {args.work} first")
    databases = {}
    for name, least in WORKLOADS.items():
        databases[name] = args.work / f"spin_{name}.db"
        shutil.copyfile(raw, databases[name])
        sfm.resample_matches(databases[name], 2000, min_raw=least)
    results = {"command": "python benchmarks/openmp_spin.py " + " ".join(sys.argv[1:]), "settings": args.settings,
               "rounds": []}
    for round_index in range(args.rounds):
        results["rounds"].append({})
        for setting in args.settings:
            results["rounds"][-1][setting] = measure(setting, databases, args.work)
            cells = ", ".join(f"{name} {entry['pairs_per_second']:.1f} pairs/s ({entry['server_cpu_s']:.1f} s CPU)"
                              for name, entry in results["rounds"][-1][setting].items())
            print(f"round {round_index + 1} {setting}: {cells}", flush=True)
    for setting in args.settings:
        medians = {name: statistics.median(r[setting][name]["pairs_per_second"] for r in results["rounds"])
                   for name in WORKLOADS}
        print(f"median {setting}: " + ", ".join(f"{name} {value:.1f} pairs/s" for name, value in medians.items()))
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1))
    if args.plot is not None:
        plot(results, args.plot)


if __name__ == "__main__":
    main()

"""``hdconv``: serve | train TASK | eval TASK | bench | data DATASET.

TASK is one of line, plane, registration, essential (DESIGN.md, "Command line"). Each command prints progress
and writes its results under ``--out``. One module per command (``serve``, ``train``, ``eval``, ``bench``, ``data``), each
with ``add_parser(subparsers)`` adding its sub-command and setting ``run`` to its handler; this module builds the
top parser, parses and runs ``args.run(args)``. Only this package prints for users, reads ``sys.argv`` or raises
``SystemExit``.
"""

from __future__ import annotations

import argparse
import logging
import sys

import torch

from . import bench, data, serve, train
from . import eval as evaluate

__all__ = ["main"]

COMMANDS = (serve, train, evaluate, bench, data)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hdconv", description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Console entry point; ``argv`` defaults to ``sys.argv[1:]`` (recorded as the runs' reproduce command)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    args.argv = argv
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    args.run(args)

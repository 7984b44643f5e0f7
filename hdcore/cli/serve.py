"""``hdconv serve``: run the HTTP service (configuration also from ``HDCONV_*`` variables)."""

from __future__ import annotations

import argparse

from service.main import serve
from service.settings import Settings

__all__ = ["add_parser"]


def _serve(args: argparse.Namespace) -> None:
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port),
                                   ("checkpoint_dir", args.checkpoints)) if v is not None}
    serve(Settings(**overrides))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve`` to the ``hdconv`` sub-commands."""
    parser = subparsers.add_parser("serve", help="run the HTTP service (configuration also from HDCONV_* variables)")
    parser.add_argument("--host")
    parser.add_argument("--port", type=int)
    parser.add_argument("--checkpoints", help="checkpoint folder (HDCONV_CHECKPOINT_DIR)")
    parser.set_defaults(run=_serve)

"""``python -m hdcore.cli``: the ``hdconv`` command (torchrun launches training this way)."""

from hdcore.cli import main

main()

"""``python -m hdcore.cli``: the same as the ``hdconv`` command."""

from . import main

main()

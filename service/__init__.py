"""The FastAPI service around hdcore (``service.app.create_app``; ``python -m service.main`` runs it).

``hdcore`` is imported first so that its OpenMP setting (:mod:`hdcore.openmp`) is in place before ``service.app``
imports torch.
"""

import hdcore  # noqa: F401  (import order matters: see the docstring)

"""How long OpenMP's idle threads spin before they sleep (``GOMP_SPINCOUNT``), set before torch loads.

libgomp, torch's OpenMP runtime on Linux, keeps each thread of a finished parallel region spinning for
``GOMP_SPINCOUNT`` iterations (300,000 unless set: about a millisecond) before it sleeps. In the service the
network's intra-op threads share the cores with the estimator threads (PoseLib, OpenCV, Open3D), and between two
forwards that spinning takes their CPU: on this 2-core machine the server burned ~1.9 cores for 10 pairs/s of
``colmap verify``. At :data:`SPIN_COUNT` (tens of microseconds, still longer than the gaps between one forward's
operators) the same verification runs 10-20 % faster and a lone forward is as fast as before
(``docs/results/sfm.md``, "OpenMP spin-wait"). ``OMP_WAIT_POLICY=PASSIVE`` (no spinning) was faster still under
load but added ~10 ms to a lone 2,000-match forward.

libgomp reads its environment once, when it is loaded, so :func:`limit_spin_wait` has to run before the first
``import torch``: importing the ``hdcore`` package runs it (``hdcore/__init__.py``; ``service`` imports ``hdcore``
first). It leaves the environment alone when the user set ``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY``.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["SPIN_COUNT", "limit_spin_wait"]

SPIN_COUNT = "30000"  # libgomp spin iterations before an idle thread sleeps (its default: 300,000)


def limit_spin_wait(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Set ``GOMP_SPINCOUNT`` to :data:`SPIN_COUNT` unless ``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY`` is set.

    Args:
        environ: the environment to change (the process's by default; libgomp reads it when torch loads it).

    Returns:
        Whether it set the variable.
    """
    if "GOMP_SPINCOUNT" in environ or "OMP_WAIT_POLICY" in environ:
        return False
    environ["GOMP_SPINCOUNT"] = SPIN_COUNT
    return True

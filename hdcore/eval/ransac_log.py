"""How many RANSAC validations Open3D ran: its debug log, captured and parsed, and the bound it exits at.

Open3D's ``registration_ransac_based_on_correspondence`` returns fitness, inlier RMSE, the inlier set and the
transform, but not how many hypotheses it validated before its confidence criterion stopped it; only its debug log
says ("RANSAC exits after N validations"). This module is the one place that depends on that log line: it
raises Open3D's verbosity for one call, captures what the call prints and parses the count.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
from collections.abc import Iterator, Sequence

import open3d as o3d

from hdcore.pipelines.registration import (
    RANSAC_CONFIDENCE,
    RANSAC_SAMPLE,
)

__all__ = ["open3d_debug_log", "ransac_hypotheses", "ransac_validations"]


@contextlib.contextmanager
def open3d_debug_log() -> Iterator[list[str]]:
    """Capture Open3D's debug log into the yielded list (one string, appended on exit).

    Open3D's Python module prints its log through Python's ``sys.stdout``, so redirecting that suffices.
    """
    captured: list[str] = []
    buffer = io.StringIO()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Debug)
    try:
        with contextlib.redirect_stdout(buffer):
            yield captured
    finally:
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Warning)
        captured.append(buffer.getvalue())


_VALIDATIONS = re.compile(r"RANSAC exits after (\d+) validations")


def ransac_validations(log: Sequence[str]) -> int | None:
    """The validations of the last RANSAC run in a captured debug log (None when it reports none)."""
    found = _VALIDATIONS.findall("".join(log))
    return int(found[-1]) if found else None


def ransac_hypotheses(inlier_ratio: float, budget: int) -> int:
    """Open3D's exit bound log(1 - confidence) / log(1 - w^n), capped at the budget."""
    p = inlier_ratio**RANSAC_SAMPLE
    if p <= 0:
        return budget
    if p >= 1:
        return 1
    return int(min(budget, math.ceil(math.log(1 - RANSAC_CONFIDENCE) / math.log(1 - p))))

"""hdcore.openmp: GOMP_SPINCOUNT is set before torch loads libgomp, and never over the user's own setting."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hdcore.openmp import SPIN_COUNT, limit_spin_wait

REPO = Path(__file__).resolve().parents[1]

# Records GOMP_SPINCOUNT at the moment torch is first imported (what libgomp reads when torch loads it).
_PROBE = """
import importlib.abc, os, sys
seen = []
class Probe(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" and not seen:
            seen.append(os.environ.get("GOMP_SPINCOUNT", "unset"))
        return None
sys.meta_path.insert(0, Probe())
import {module}
print(seen[0] if seen else "torch not imported")
"""


def _at_torch_import(module: str, **env: str) -> str:
    environ = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    result = subprocess.run([sys.executable, "-c", _PROBE.format(module=module)], capture_output=True, text=True,
                            cwd=REPO, env={**environ, **env}, timeout=120, check=True)
    return result.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize(("environ", "changed", "expected"), [
    ({}, True, SPIN_COUNT),
    ({"GOMP_SPINCOUNT": "5"}, False, "5"),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, False, None),
])
def test_limit_spin_wait_sets_the_count_unless_the_user_chose(environ, changed, expected):
    assert limit_spin_wait(environ) is changed
    assert environ.get("GOMP_SPINCOUNT") == expected


@pytest.mark.parametrize("module", ["hdcore.cli", "service.main"])
def test_the_entry_points_set_it_before_torch_loads(module):
    # hdconv serve (hdcore.cli) and python -m service.main both import torch; libgomp must see the count then.
    assert _at_torch_import(module) == SPIN_COUNT


def test_the_users_own_setting_reaches_torch_unchanged():
    assert _at_torch_import("hdcore.cli", GOMP_SPINCOUNT="7") == "7"
    assert _at_torch_import("hdcore.cli", OMP_WAIT_POLICY="PASSIVE") == "unset"

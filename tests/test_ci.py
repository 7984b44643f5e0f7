"""``.ci/run``: it runs the README's test command verbatim, and a failed install stops it with the install's code.

The second property is checked by running the real ``.ci/run`` in a scratch tree whose ``scripts/setup.sh`` fails
and whose ``.venv`` holds stand-in tools that record being called: nothing after a failed install may run. (Under
``set -e`` a failure on the left of ``&&`` does not stop a script; one CI run went on from a pip "No space left on
device" to pytest's collection errors, exit 2, which hid the cause.)
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from tests.test_dockerfile import readme_lines

REPO = Path(__file__).resolve().parents[1]
CI = REPO / ".ci" / "run"


def readme_test_command() -> str:
    """The README's ``bash scripts/setup.sh test && ... pytest ...`` line."""
    lines = [line for line in readme_lines() if "setup.sh test" in line and "pytest" in line]
    assert len(lines) == 1, f"the README should show one install-and-test line, found {lines}"
    return lines[0]


def test_ci_runs_the_readme_test_command_verbatim():
    assert readme_test_command() in CI.read_text()


def scratch_tree(tmp_path: Path, setup_body: str) -> Path:
    """A copy of ``.ci/run`` beside a ``scripts/setup.sh`` of ``setup_body`` and ``.venv/bin`` stand-ins.

    Each stand-in (python, ruff, lint-imports, mypy) appends its name to ``calls.log`` and succeeds.
    """
    (tmp_path / ".ci").mkdir()
    shutil.copy(CI, tmp_path / ".ci" / "run")
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "setup.sh").write_text(setup_body)
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for tool in ("python", "ruff", "lint-imports", "mypy"):
        stub = bin_dir / tool
        stub.write_text(f'#!/usr/bin/env bash\necho {tool} >> "{tmp_path}/calls.log"\n')
        stub.chmod(0o755)
    return tmp_path


def run_ci(tree: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(tree / ".ci" / "run")], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("code", [1, 28])
def test_failed_install_stops_ci_with_its_exit_code(tmp_path, code):
    tree = scratch_tree(tmp_path, f'echo "ERROR: No space left on device" >&2\nexit {code}\n')
    done = run_ci(tree)
    assert done.returncode == code, done.stderr
    assert not (tree / "calls.log").exists(), "a step ran after the install failed"
    # the free disk is printed before the install, so a failure for want of it is read at once
    assert "ci: " in done.stdout and "Avail" in done.stdout


def test_successful_install_runs_every_step(tmp_path):
    tree = scratch_tree(tmp_path, "exit 0\n")
    done = run_ci(tree)
    assert done.returncode == 0, done.stderr
    calls = (tree / "calls.log").read_text().split()
    # the random-order run, the file-order run, then the three static checks
    assert calls == ["python", "python", "ruff", "lint-imports", "mypy"]

#!/usr/bin/env bash
# One-step install on a fresh Debian/Ubuntu machine (also what the Dockerfile and CI run).
#   bash scripts/setup.sh          runtime: Debian libraries open3d needs, .venv with CPU torch and hdconv
#   bash scripts/setup.sh test     the same plus the test tools and the client SDK
set -euo pipefail
cd "$(dirname "$0")/.."
# A failed step names the disk left: a fresh .venv takes 2.3 GB with the test tools, and pip's "No space left on device"
# is the usual cause of a failed install on a small or crowded disk.
trap 'echo "setup.sh: failed at line $LINENO; $(df -h . | awk "NR==2 {print \$4}") free on the disk of $PWD" >&2' ERR
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3

# open3d needs these Debian libraries (libgl1, libegl1 and libx11-6 are absent from slim images).
DEBS="libusb-1.0-0 libgomp1 libgl1 libegl1 libx11-6 libudev1 libidn2-0"
missing=$(for p in $DEBS; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || echo "$p"; done)
if [ -n "$missing" ]; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  # shellcheck disable=SC2086
  $SUDO apt-get install -y -q $missing || { $SUDO apt-get update -q && $SUDO apt-get install -y -q $missing; }
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# torch first, pinned: a bare "torch" requirement would pull a multi-GB CUDA build. Where pip has no local CPU
# wheel, set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu to get the CPU build.
.venv/bin/pip install -q --disable-pip-version-check ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} torch==2.13.0
if [ "${1:-}" = "test" ]; then
  .venv/bin/pip install -q --disable-pip-version-check -e ".[test]" -e "clients/python[colmap]"
else
  .venv/bin/pip install -q --disable-pip-version-check -e .
fi

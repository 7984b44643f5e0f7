#!/usr/bin/env bash
# The occupancy-only line / plane nets of the "paper protocol" rows (Tables 1-2) into runs/paper/ (git-ignored):
# where today's checkpoints take occupancy only and were trained on the spec's placements (lines 4-8 D, plane 4 D) they
# are those; the 16-D line and 8-D plane are the spec-trained versions before issue 20 retrained them on mixed
# placements with two grids (4469bb9); the 24-32-D lines and 16-32-D planes are the last occupancy-only versions,
# committed in c56bffc (trained on the spec's placements, calibrated on one grid). The older ones stay in git history
# instead of the tree.
# Usage: bash scripts/paper_protocol_checkpoints.sh; then hdconv eval line|plane --methods paper --merge ...
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/paper
mkdir -p "$out"
for name in line4d line8d plane4d; do
  cp "checkpoints/$name.json" "checkpoints/$name.safetensors" "$out/"
done
for name in line16d plane8d; do
  git show "4469bb9:checkpoints/$name.json" > "$out/$name.json"
  git show "4469bb9:checkpoints/$name.safetensors" > "$out/$name.safetensors"
done
for name in line24d line32d plane16d plane24d plane32d; do
  git show "c56bffc:checkpoints/$name.json" > "$out/$name.json"
  git show "c56bffc:checkpoints/$name.safetensors" > "$out/$name.safetensors"
done
echo "wrote $out"

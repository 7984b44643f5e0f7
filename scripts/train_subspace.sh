#!/usr/bin/env bash
# Trains the committed line / plane checkpoints (one process per run, resumable: rerunning continues a run).
# Usage: [METHOD=ours|pointnet|deepsets_bn|deepsets_in|yi] bash scripts/train_subspace.sh line|plane [dims...]
# Baselines run the same data and loss; STEP_SCALE (default 1) scales every schedule (0.5 was used for them).
set -euo pipefail
export PATH="$(cd "$(dirname "$0")/.." && pwd)/.venv/bin:$PATH"
kind=$1; shift
dims=${*:-4 8 16 24 32}
# line32: ones + neighbour counts on mixed placements (issue 20) trains in 50 steps (it was 300 with the radial feature).
declare -A STEPS=([line4]=150 [line8]=100 [line16]=200 [line24]=200 [line32]=50
                  [plane4]=100 [plane8]=150 [plane16]=400 [plane24]=200 [plane32]=200)
declare -A POINTS=([plane24]=20000 [plane32]=20000)
declare -A EPOCH=([line32]=10)
for d in $dims; do
  key=$kind$d
  extra=()
  if [[ -n "${POINTS[$key]:-}" ]]; then extra=(--train-points "${POINTS[$key]}"); fi
  steps=$(python3 -c "print(max(1, round(${STEPS[$key]} * ${STEP_SCALE:-1})))")
  hdconv --threads 1 train "$kind" --dim "$d" --method "${METHOD:-ours}" --steps "$steps" --batch-size 2 --steps-per-epoch "${EPOCH[$key]:-25}" --val-samples 4 \
    "${extra[@]}" || echo "training $key failed (rerun resumes it)" >&2
done

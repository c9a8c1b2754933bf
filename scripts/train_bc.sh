#!/bin/sh
# MoDex-BC, CPU profile, on the full expert dataset; rerun after a kill: it resumes.
# Runs from the repository root with ${PYTHON:-.venv/bin/python} (a relative PYTHON is taken
# from the repository root).
set -eu
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-.venv/bin/python}"
if ! command -v "$PYTHON" >/dev/null 2>&1; then
  echo "error: Python interpreter '$PYTHON' not found; run \`make setup\` first (or set PYTHON)" >&2
  exit 1
fi
mkdir -p data runs
RESUME=""
[ -f runs/modex_bc_cpu/train_state.pt ] && RESUME="--resume"
exec "$PYTHON" -m modex_policies.train --profile cpu --dataset data/demos --steps 16000 \
  --prediction-type sample --seed 0 --num-threads 2 --checkpoint-every 1000 \
  --out runs/modex_bc_cpu --no-progress $RESUME

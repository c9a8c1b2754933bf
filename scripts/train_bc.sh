#!/bin/sh
# MoDex-BC, CPU profile, on the full expert dataset; rerun after a kill: it resumes.
#   SEED=0 THREADS=2 sh scripts/train_bc.sh     -> runs/modex_bc_cpu_seed0
# (issue #9 trains two seeds, 0 and 1; the shipped checkpoint is seed 0, fixed before evaluation)
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
OUT="runs/modex_bc_cpu_seed$SEED"
RESUME=""
[ -f "$OUT/train_state.pt" ] && RESUME="--resume"
exec "$PYTHON" -m modex_policies.train --profile cpu --dataset data/demos --steps 16000 \
  --prediction-type sample --seed "$SEED" --num-threads "$THREADS" --checkpoint-every 1000 \
  --out "$OUT" --no-progress $RESUME

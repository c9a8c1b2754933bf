#!/bin/sh
# SeqDiffuser baseline, CPU profile (4000 steps, ~17 min here); rerun after a kill: it resumes.
#   SEED=0 THREADS=2 sh scripts/train_seqdiffuser.sh     -> runs/seqdiffuser_cpu_seed0
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
OUT="runs/seqdiffuser_cpu_seed$SEED"
RESUME=""
{ [ -f "$OUT/train_state.safetensors" ] || [ -f "$OUT/train_state.pt" ]; } && RESUME="--resume"
exec "$PYTHON" -m baselines.seqdiffuser.train --profile cpu --dataset data/demos \
  --seed "$SEED" --num-threads "$THREADS" --out "$OUT" --no-progress $RESUME

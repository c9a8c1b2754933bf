#!/bin/sh
# SeqDiffuser baseline, CPU profile (4000 steps, ~17 min here); rerun after a kill: it resumes.
#   SEED=0 THREADS=2 sh scripts/train_seqdiffuser.sh     -> runs/seqdiffuser_cpu_seed0
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
OUT="runs/seqdiffuser_cpu_seed$SEED"
# --resume continues the run in OUT, or starts it where OUT has no state yet (a log left
# by a kill before the first checkpoint is dropped); a finished run stays as it is.
RESUME="--resume"
exec "$PYTHON" -m baselines.seqdiffuser.train --profile cpu --dataset data/demos \
  --seed "$SEED" --num-threads "$THREADS" --out "$OUT" --no-progress $RESUME

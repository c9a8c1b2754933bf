#!/bin/sh
# BC-RNN trained to its plateau on development trials (benchmarks.plateau: an evaluation of 240
# development trials every 2000 optimiser steps; stop after 3 in a row within the best's standard
# error, or 6 h of training, or robomimic's 200k steps); rerun after a kill: it resumes.
#   SEED=0 sh scripts/train_bc_rnn_plateau.sh    -> runs/bc_rnn_plateau_seed0 (plateau.json, best.safetensors)
set -eu
. "$(dirname "$0")/_env.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
SEED="${SEED:-0}"
OUT="runs/bc_rnn_plateau_seed$SEED"
RESUME=""
[ -d "$OUT" ] && RESUME="--resume"
exec "$PYTHON" -m benchmarks.plateau --method bc-rnn --dataset data/demos --seed "$SEED" \
  --out "$OUT" $RESUME

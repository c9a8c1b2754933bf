#!/bin/sh
# BC-RNN baseline, CPU profile, on the full expert dataset; rerun after a kill: it resumes.
#   SEED=0 THREADS=2 sh scripts/train_bc_rnn.sh     -> runs/bc_rnn_cpu_seed0 (deterministic head, robomimic "mg")
#   PROFILE=cpu-gmm sh scripts/train_bc_rnn.sh      -> runs/bc_rnn_cpu-gmm_seed0 (the GMM head, measured at 0 %)
# Budget: the same wall time as MoDex-BC's cpu run (4465 s on this 2-core machine, runs/modex_bc_cpu_seed0/log.csv),
# converted to optimiser steps at BC-RNN's measured idle-machine step time so that a paused or shared
# machine does not change the budget: 1.6 s/step at batch 100 x sequence 10, 2 threads (steps 560-1300 of
# the seed-0 run, 20 min on an otherwise idle machine; a first 150-step probe had suggested 1.2 s and
# 3700 steps) -> 4465 / 1.6 = 2800 steps.
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
STEPS="${STEPS:-2800}"
PROFILE="${PROFILE:-cpu}"
OUT="runs/bc_rnn_${PROFILE}_seed$SEED"
# --resume continues the run in OUT, or starts it where OUT has no state yet (a log left
# by a kill before the first checkpoint is dropped); a finished run stays as it is.
RESUME="--resume"
exec "$PYTHON" -m baselines.bc_rnn.train --profile "$PROFILE" --dataset data/demos --steps "$STEPS" \
  --seed "$SEED" --num-threads "$THREADS" --checkpoint-every 250 \
  --out "$OUT" --no-progress $RESUME

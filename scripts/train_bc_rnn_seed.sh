#!/bin/sh
# A further BC-RNN training seed, trained for the step count at which seed 0's plateau run
# shipped its file (plateau.json "ship_step"), its final iterate kept: the same budget for every
# training seed, decided on development trials only. Rerun after a kill: it resumes.
#   SEED=1 sh scripts/train_bc_rnn_seed.sh     -> runs/bc_rnn_cpu_seed1
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-1}"
PLATEAU="runs/bc_rnn_plateau_seed0/plateau.json"
if [ ! -f "$PLATEAU" ]; then
  echo "error: $PLATEAU missing: run SEED=0 sh scripts/train_bc_rnn_plateau.sh first" >&2
  exit 1
fi
STEPS=$("$PYTHON" -c "import json, sys; print(json.load(open(sys.argv[1]))['ship_step'])" "$PLATEAU")
SEED="$SEED" STEPS="$STEPS" exec sh scripts/train_bc_rnn.sh

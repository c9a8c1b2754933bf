#!/bin/sh
# MoDex-BC, CPU profile, on the full expert dataset; rerun after a kill: it resumes.
set -eu
. "$(dirname "$0")/_env.sh"
RESUME=""
[ -f runs/modex_bc_cpu/train_state.pt ] && RESUME="--resume"
exec "$PYTHON" -m modex_policies.train --profile cpu --dataset data/demos --steps 16000 \
  --prediction-type sample --seed 0 --num-threads 2 --checkpoint-every 1000 \
  --out runs/modex_bc_cpu --no-progress $RESUME

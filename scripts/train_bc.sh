#!/bin/sh
# MoDex-BC, CPU profile, on the full expert dataset; rerun after a kill: it resumes.
#   SEED=0 THREADS=2 sh scripts/train_bc.sh                        -> runs/modex_bc_cpu_seed0
#   ABLATION=no-history SEED=0 sh scripts/train_bc.sh              -> runs/modex_bc_no_history_cpu_seed0
#   ABLATION=no-os-conditioning SEED=0 sh scripts/train_bc.sh      -> runs/modex_bc_no_os_conditioning_cpu_seed0
# (Two seeds are trained, 0 and 1; the shipped checkpoint is seed 0, fixed before evaluation.
# The Table 2 ablations use the same profile and budget with one component removed.)
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
ABLATION="${ABLATION:-}"
case "$ABLATION" in
  "") FLAG=""; OUT="runs/modex_bc_cpu_seed$SEED" ;;
  no-history|no-os-conditioning)
    FLAG="--$ABLATION"; OUT="runs/modex_bc_$(echo "$ABLATION" | tr - _)_cpu_seed$SEED" ;;
  *) echo "error: ABLATION must be empty, no-history or no-os-conditioning, got '$ABLATION'" >&2; exit 2 ;;
esac
# --resume continues the run in OUT, or starts it where OUT has no state yet (a log left
# by a kill before the first checkpoint is dropped); a finished run stays as it is.
RESUME="--resume"
exec "$PYTHON" -m modex_policies.train --profile cpu --dataset data/demos --steps 16000 \
  --prediction-type sample --seed "$SEED" --num-threads "$THREADS" --checkpoint-every 1000 \
  --out "$OUT" --no-progress $FLAG $RESUME

#!/bin/sh
# MoDex: DPPO fine-tuning of the shipped MoDex-BC checkpoint, cpu profile; rerun after a kill:
# it resumes exactly.
#   SEED=0 THREADS=2 sh scripts/finetune_modex.sh          -> runs/modex_cpu_seed0
#   SEED=0 WITHOUT=grasp sh scripts/finetune_modex.sh      -> runs/modex_cpu_wo_grasp_seed0 (Table 2)
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
WITHOUT="${WITHOUT:-}"
INIT="${INIT:-checkpoints/modex_bc_cpu.safetensors}"
OUT="runs/modex_cpu${WITHOUT:+_wo_$WITHOUT}_seed$SEED"
RESUME=""
[ -f "$OUT/finetune_state.pt" ] && RESUME="--resume"
exec "$PYTHON" -m modex_policies.finetune --init "$INIT" --profile cpu --seed "$SEED" \
  --num-threads "$THREADS" --out "$OUT" --no-progress ${WITHOUT:+--reward-without $WITHOUT} $RESUME

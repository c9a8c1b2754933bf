#!/bin/sh
# MoDex: DPPO fine-tuning of the shipped MoDex-BC checkpoint, cpu64 profile (the shipped
# checkpoints/modex_cpu.safetensors, ~51 min on 2 idle cores); rerun after a kill: it resumes exactly.
#   SEED=0 THREADS=2 sh scripts/finetune_modex.sh          -> runs/modex_cpu64_seed0
#   SEED=0 WITHOUT=grasp sh scripts/finetune_modex.sh      -> runs/modex_cpu64_wo_grasp_seed0 (Table 2)
#   PROFILE=cpu sh scripts/finetune_modex.sh               -> the 16-env profile of runs 1-6
#   BATCH_SIZE=2048 sh scripts/finetune_modex.sh           -> runs/modex_cpu64_b2048_seed0: 3 minibatches
#     (15 Adam steps) per iteration at T_a 16 instead of the profile's 1 (docs/modex_dppo.md)
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
WITHOUT="${WITHOUT:-}"
PROFILE="${PROFILE:-cpu64}"
BATCH_SIZE="${BATCH_SIZE:-}"
INIT="${INIT:-checkpoints/modex_bc_cpu.safetensors}"
OUT="runs/modex_${PROFILE}${BATCH_SIZE:+_b$BATCH_SIZE}${WITHOUT:+_wo_$WITHOUT}_seed$SEED"
RESUME=""
[ -f "$OUT/finetune_state.pt" ] && RESUME="--resume"
exec "$PYTHON" -m modex_policies.finetune --init "$INIT" --profile "$PROFILE" --seed "$SEED" \
  --num-threads "$THREADS" --out "$OUT" --no-progress ${WITHOUT:+--reward-without $WITHOUT} ${BATCH_SIZE:+--batch-size $BATCH_SIZE} $RESUME

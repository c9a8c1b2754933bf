#!/bin/sh
# MoDex: DPPO fine-tuning of the shipped MoDex-BC checkpoint, cpu64 profile (the shipped
# checkpoints/modex_cpu.safetensors, ~73 min on 2 idle cores); rerun after a kill: it resumes exactly.
#   SEED=0 THREADS=2 sh scripts/finetune_modex.sh          -> runs/modex_cpu64_b2048_seed0
#   SEED=0 WITHOUT=grasp sh scripts/finetune_modex.sh      -> runs/modex_cpu64_b2048_wo_grasp_seed0 (Table 2)
#   PROFILE=cpu sh scripts/finetune_modex.sh               -> the 16-env profile of runs 1-6
#   BATCH_SIZE=4096 sh scripts/finetune_modex.sh           -> runs/modex_cpu64_b4096_seed0: the previous
#     shipped MoDex's minibatch (one minibatch, 5 Adam steps per iteration at T_a 16; docs/methods/modex.md;
#     that run's own folder was runs/modex_cpu64_seed0)
# BATCH_SIZE (for cpu64 default: the profile's, 2048) is written into the folder name, so a run of
# another minibatch never resumes in this one's folder.
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
THREADS="${THREADS:-2}"
WITHOUT="${WITHOUT:-}"
PROFILE="${PROFILE:-cpu64}"
# a cpu64 run names its minibatch in its folder: the profile's (read from it, so the name cannot
# drift from the recipe) unless BATCH_SIZE says otherwise
if [ "$PROFILE" = cpu64 ] && [ -z "${BATCH_SIZE+set}" ]; then
  BATCH_SIZE="$("$PYTHON" -c 'from modex_policies.modex.dppo import get_dppo_profile; print(get_dppo_profile("cpu64").batch_size)')"
fi
BATCH_SIZE="${BATCH_SIZE:-}"
INIT="${INIT:-checkpoints/modex_bc_cpu.safetensors}"
OUT="runs/modex_${PROFILE}${BATCH_SIZE:+_b$BATCH_SIZE}${WITHOUT:+_wo_$WITHOUT}_seed$SEED"
# --resume continues the run in OUT, or starts it where OUT has no state yet (a log left
# by a kill before the first checkpoint is dropped); a finished run stays as it is.
RESUME="--resume"
exec "$PYTHON" -m modex_policies.finetune --init "$INIT" --profile "$PROFILE" --seed "$SEED" \
  --num-threads "$THREADS" --out "$OUT" --no-progress ${WITHOUT:+--reward-without $WITHOUT} ${BATCH_SIZE:+--batch-size $BATCH_SIZE} $RESUME

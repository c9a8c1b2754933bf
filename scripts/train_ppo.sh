#!/bin/sh
# PPO from scratch (stable-baselines3), cpu profile, 1 M env steps (~2.5-3 h on 2 idle cores);
# rerun after a kill: it resumes from OUT/checkpoint.json. The policy is written at the end.
#   SEED=0 sh scripts/train_ppo.sh      -> runs/ppo_cpu_seed0/policy.safetensors
set -eu
. "$(dirname "$0")/_env.sh"
SEED="${SEED:-0}"
OUT="runs/ppo_cpu_seed$SEED"
# --resume continues the run in OUT, or starts it where OUT has no state yet (a log left
# by a kill before the first checkpoint is dropped); a finished run stays as it is.
RESUME="--resume"
exec "$PYTHON" -m baselines.ppo.train --profile cpu --out "$OUT" --seed "$SEED" $RESUME

#!/bin/sh
# After scripts/collect_all.sh: the packaged training bank (from the dataset), the packaged
# evaluation bank (expert chains of its own seed range), the Minari export, then the manifest
# that freezes env defaults, banks and dataset. Rerun after a kill: every step
# rewrites its output atomically.
set -eu
. "$(dirname "$0")/_env.sh"
"$PYTHON" -m seqgrasp_env.data.bank_builder --from-dataset data/demos --per-history 25 --seed 0 \
  --out seqgrasp_env/assets/init_states.npz --overwrite-packaged
"$PYTHON" -m seqgrasp_env.data.bank_builder --for-evaluation --trials 40 --per-history 25 --seed 0 \
  --out seqgrasp_env/assets/eval_states.npz --overwrite-packaged
"$PYTHON" -m seqgrasp_env.data.dataset export --root data/demos --stage 1 2 3 --minari-root data/minari
"$PYTHON" -m seqgrasp_env.data.manifest --write --dataset data/demos

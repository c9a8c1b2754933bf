#!/bin/sh
# Every learned method of the tables, retrained on the frozen data (the manifest in
# seqgrasp_env/assets/manifest.json), one job at a time (two jobs on 2 cores only slow each other),
# in the order the issues need them. Resumable at two levels: a finished step leaves
# runs/<step>/.complete (naming the manifest) and is skipped on that manifest; an unfinished one resumes from its own checkpoint (each
# script below does that). Rerun the same command after a kill, on this machine or a new one
# whose data/ holds the frozen collection.
#   sh scripts/retrain_on_manifest.sh            # all steps still to do, in order (~13 h on 2 cores)
#   sh scripts/retrain_on_manifest.sh --list     # what is done, what is left, and each step's command
#   STEPS="bc-seed1 modex-seed0" sh scripts/retrain_on_manifest.sh   # only these, in this order
# Times are this machine's (AVX2-only AMD EPYC, 2 cores). Nothing here ships a checkpoint: copying
# a run's policy into checkpoints/ (checkpoints/README.md has each command) is a decision made
# after its evaluation, never by the script.
set -eu
. "$(dirname "$0")/_env.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}"

# step | output folder | command (each script resumes from its folder's checkpoint)
STEP_TABLE='
bc-seed1|runs/modex_bc_cpu_seed1|SEED=1 sh scripts/train_bc.sh
modex-seed0|runs/modex_cpu64_seed0|SEED=0 sh scripts/finetune_modex.sh
bc-no-history|runs/modex_bc_no_history_cpu_seed0|ABLATION=no-history SEED=0 sh scripts/train_bc.sh
bc-no-os-conditioning|runs/modex_bc_no_os_conditioning_cpu_seed0|ABLATION=no-os-conditioning SEED=0 sh scripts/train_bc.sh
modex-wo-grasp|runs/modex_cpu64_wo_grasp_seed0|SEED=0 WITHOUT=grasp sh scripts/finetune_modex.sh
modex-wo-maintain|runs/modex_cpu64_wo_maintain_seed0|SEED=0 WITHOUT=maintain sh scripts/finetune_modex.sh
seqdiffuser|runs/seqdiffuser_cpu_seed0|SEED=0 sh scripts/train_seqdiffuser.sh
bc-rnn|runs/bc_rnn_cpu_seed0|SEED=0 sh scripts/train_bc_rnn.sh
ppo|runs/ppo_cpu_seed0|SEED=0 sh scripts/train_ppo.sh
modex-seed1|runs/modex_cpu64_seed1|SEED=1 sh scripts/finetune_modex.sh
'
# ~minutes each here: 70 (rest of) / 100 / 75 / 75 / 100 / 100 / 17 / 65 / 170 / 100

steps_in_table() { echo "$STEP_TABLE" | sed '/^$/d' | cut -d'|' -f1; }
field() { echo "$STEP_TABLE" | grep "^$1|" | cut -d'|' -f"$2"; }

WANT="${STEPS:-$(steps_in_table)}"
for s in $WANT; do
  if [ -z "$(field "$s" 1)" ]; then
    echo "error: unknown step '$s'; steps: $(steps_in_table | tr '\n' ' ')" >&2
    exit 2
  fi
done

MANIFEST=$("$PYTHON" -c "from seqgrasp_env.data.manifest import manifest_id; print(manifest_id())")
is_complete() { [ -f "$1/.complete" ] && [ "$(head -n1 "$1/.complete")" = "$MANIFEST" ]; }

if [ "${1:-}" = "--list" ]; then
  for s in $WANT; do
    out=$(field "$s" 2)
    if is_complete "$out"; then state="done"; elif [ -d "$out" ]; then state="started"; else state="to do"; fi
    printf '%-22s %-8s %s\n' "$s" "$state" "$(field "$s" 3)"
  done
  exit 0
fi

if ! "$PYTHON" -m seqgrasp_env.data.manifest --check --dataset data/demos; then
  echo "error: data/demos does not match the frozen manifest; every run here must train on it" >&2
  exit 1
fi


for s in $WANT; do
  out=$(field "$s" 2)
  if is_complete "$out"; then
    echo "[$s] done on manifest $MANIFEST ($out/.complete)"
    continue
  fi
  cmd=$(field "$s" 3)
  echo "[$s] $(date -u +%H:%M:%S) start: $cmd"
  PYTHON="$PYTHON" sh -c "$cmd"
  mkdir -p "$out"
  printf '%s\n%s\n' "$MANIFEST" "$(date -u +%Y-%m-%dT%H:%M:%SZ)" > "$out/.complete"
  echo "[$s] $(date -u +%H:%M:%S) done"
done

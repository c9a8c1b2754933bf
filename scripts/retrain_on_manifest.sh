#!/bin/sh
# Every learned method of the tables, retrained on the frozen data (the manifest in
# seqgrasp_env/assets/manifest.json), one job at a time (two jobs on 2 cores only slow each other),
# in the order the tables need them. Resumable at two levels: a finished step leaves
# runs/<step>/.complete (naming the manifest and the step's recipe) and is skipped on that manifest,
# as is a step whose shipped checkpoint (4th column) records that it was trained on this manifest
# (`trained_on_manifest` in its metadata) and holds the step's recipe (5th column), so a new
# machine does not redo what ships; an unfinished one resumes from its own checkpoint (each
# script below does that). Rerun the same command after a kill, on this machine or a new one
# whose data/ holds the frozen collection.
#   sh scripts/retrain_on_manifest.sh            # all steps still to do, in order (~15 h on 2 cores)
#   sh scripts/retrain_on_manifest.sh --list     # what is done, what is left, and each step's command
#                                                # (published / done / started / carried / to do)
#   STEPS="bc-seed1 modex-seed0" sh scripts/retrain_on_manifest.sh   # only these, in this order
# Times are this machine's (AVX2-only AMD EPYC, 2 cores). Nothing here ships a checkpoint: copying
# a run's policy into checkpoints/ (checkpoints/README.md has each command) is a decision made
# after its evaluation, never by the script.
set -eu
. "$(dirname "$0")/_env.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}"

# step | output folder | command (each script resumes from its folder's checkpoint) | the shipped
# checkpoint of that run (seed 0), if any | recipe: KEY=VALUE pairs (comma-separated) that the
# shipped checkpoint's config or metadata must hold for it to count as this step's result, for a
# recipe that changed within one manifest (the DPPO rows moved from T_a 8 to T_a 16 on
# 56d12f1a4982; a T_a-8 fine-tune of this manifest is not done). A step's .complete records its
# recipe too. Every DPPO row of the tables fine-tunes at the MoDex-BC checkpoint's T_a 16
# (docs/methods/modex_bc.md, "T_a"), 60 iterations.
STEP_TABLE='
bc-seed1|runs/modex_bc_cpu_seed1|SEED=1 sh scripts/train_bc.sh|
modex-seed0|runs/modex_cpu64_b2048_seed0|SEED=0 sh scripts/finetune_modex.sh|checkpoints/modex_cpu.safetensors|n_action_steps=16,dppo_iteration=60,dppo.batch_size=2048
bc-no-history|runs/modex_bc_no_history_cpu_seed0|ABLATION=no-history SEED=0 sh scripts/train_bc.sh|checkpoints/modex_bc_no_history_cpu.safetensors
bc-no-os-conditioning|runs/modex_bc_no_os_conditioning_cpu_seed0|ABLATION=no-os-conditioning SEED=0 sh scripts/train_bc.sh|checkpoints/modex_bc_no_os_conditioning_cpu.safetensors
modex-wo-grasp|runs/modex_cpu64_b2048_wo_grasp_seed0|SEED=0 WITHOUT=grasp sh scripts/finetune_modex.sh|checkpoints/modex_no_grasp_cpu.safetensors|n_action_steps=16,dppo_iteration=60,dppo.batch_size=2048
modex-wo-maintain|runs/modex_cpu64_b2048_wo_maintain_seed0|SEED=0 WITHOUT=maintain sh scripts/finetune_modex.sh|checkpoints/modex_no_maintain_cpu.safetensors|n_action_steps=16,dppo_iteration=60,dppo.batch_size=2048
seqdiffuser|runs/seqdiffuser_cpu_seed0|SEED=0 sh scripts/train_seqdiffuser.sh|checkpoints/seqdiffuser_cpu.safetensors
bc-rnn|runs/bc_rnn_plateau_seed0|SEED=0 sh scripts/train_bc_rnn_plateau.sh|checkpoints/bc_rnn_cpu.safetensors|rnn_hidden=1000
bc-rnn-seed1|runs/bc_rnn_cpu_seed1|SEED=1 sh scripts/train_bc_rnn_seed.sh|
seqdiffuser-seed1|runs/seqdiffuser_cpu_seed1|SEED=1 sh scripts/train_seqdiffuser.sh|
ppo|runs/ppo_cpu_seed0|SEED=0 sh scripts/train_ppo.sh|checkpoints/ppo_cpu.safetensors
modex-seed1|runs/modex_cpu64_b2048_seed1|SEED=1 sh scripts/finetune_modex.sh||n_action_steps=16,dppo_iteration=60,dppo.batch_size=2048
'
# ~minutes each here: 75 / 73 / 75 / 75 / 73 / 66 / 17 / 65 / 170 / 63 (each DPPO row: 60
# iterations at T_a 16 and minibatch 2048, the cpu64 profile's since 2026-12-21; a file of the
# previous minibatch 4096 fails the dppo.batch_size check, docs/methods/modex.md)

steps_in_table() { echo "$STEP_TABLE" | sed '/^$/d' | cut -d'|' -f1; }
field() { echo "$STEP_TABLE" | grep "^$1|" | cut -d'|' -f"$2"; }

WANT="${STEPS:-$(steps_in_table)}"
for s in $WANT; do
  if [ -z "$(field "$s" 1)" ]; then
    echo "error: unknown step '$s'; steps: $(steps_in_table | tr '\n' ' ')" >&2
    exit 2
  fi
done

# One Python start for the manifest id and, per shipped checkpoint, the manifest it records and
# whether it holds its step's recipe (first line: the manifest; then "path|manifest|1 or 0" per
# existing file), then "published|COMMAND" for every training command whose checkpoints' rows are
# in results/v1 on this manifest (a second seed's file stays out of git: once its rows are
# published, a new machine need not train it again). The script never ships a checkpoint or
# publishes a run, so these do not change while it runs.
# shellcheck disable=SC2046
FACTS=$("$PYTHON" -c "
import os, sys
from modex_policies.core.checkpoint import checkpoint_facts, trained_on_manifest
from seqgrasp_env.data.manifest import manifest_id
print(manifest_id())
for item in sys.argv[1:]:
    p, _, recipe = item.partition('|')
    if not os.path.isfile(p):
        continue
    known = checkpoint_facts(p)
    pairs = [kv.partition('=') for kv in recipe.split(',') if kv]
    holds = all(str(known.get(k)) == v for k, _, v in pairs)
    print(p + '|' + trained_on_manifest(p) + '|' + ('1' if holds else '0'))
from benchmarks.tables.store import published_training_commands
for command in published_training_commands('results/v1', manifest_id()):
    print('published|' + command)
" $(echo "$STEP_TABLE" | sed '/^$/d' | cut -d'|' -f4,5 | grep -v '^|\{0,1\}$'))
MANIFEST=$(echo "$FACTS" | head -n1)
shipped_fact() {  # path field: 2 the manifest it records, 3 its recipe holds ("" if no file)
  [ -n "$1" ] || { echo ""; return; }
  echo "$FACTS" | sed 1d | grep -F "$1|" | head -n1 | cut -d'|' -f"$2"
}
is_published() {  # step: results/v1 holds rows of the checkpoints its command trained
  echo "$FACTS" | sed 1d | grep -qxF "published|$(field "$1" 3)"
}
is_complete() {  # step: its .complete names this manifest and recipe, or its shipped file does,
  # or its rows are published
  is_published "$1" && return 0
  out=$(field "$1" 2)
  ck=$(field "$1" 4)
  { [ -f "$out/.complete" ] && [ "$(sed -n 1p "$out/.complete")" = "$MANIFEST" ] &&
      [ "$(sed -n 3p "$out/.complete")" = "$(field "$1" 5)" ]; } ||
    { [ "$(shipped_fact "$ck" 2)" = "$MANIFEST" ] && [ "$(shipped_fact "$ck" 3)" = 1 ]; }
}

if [ "${1:-}" = "--list" ]; then
  for s in $WANT; do
    out=$(field "$s" 2)
    if is_published "$s"; then state="published"; elif is_complete "$s"; then state="done"
    elif [ -d "$out" ]; then state="started"
    elif [ -d "resume_state/$(basename "$out")" ]; then state="carried"  # resume_state.sh save
    else state="to do"; fi
    printf '%-24s %-9s %s\n' "$s" "$state" "$(field "$s" 3)"
  done
  exit 0
fi

if ! "$PYTHON" -m seqgrasp_env.data.manifest --check --dataset data/demos; then
  echo "error: data/demos does not match the frozen manifest; every run here must train on it" >&2
  exit 1
fi


for s in $WANT; do
  out=$(field "$s" 2)
  if is_complete "$s"; then
    echo "[$s] done on manifest $MANIFEST ($out/.complete, its shipped checkpoint or its published rows)"
    continue
  fi
  cmd=$(field "$s" 3)
  # a run carried over from another machine (scripts/resume_state.sh) resumes from its files
  if [ ! -d "$out" ] && [ -d "resume_state/$(basename "$out")" ]; then
    sh "$(dirname "$0")/resume_state.sh" restore "$out"
  fi
  echo "[$s] $(date -u +%H:%M:%S) start: $cmd"
  # The step's recipe is its command alone: the knobs of the training scripts are cleared, so
  # this script's own STEPS (or a PROFILE / BATCH_SIZE left in the caller's shell) never reaches
  # one (train_bc_rnn.sh reads STEPS as its optimiser steps). THREADS is the caller's to set.
  env -u STEPS -u PROFILE -u BATCH_SIZE -u WITHOUT -u ABLATION -u INIT -u OUT -u SEED \
    PYTHON="$PYTHON" sh -c "$cmd"
  mkdir -p "$out"
  printf '%s\n%s\n%s\n' "$MANIFEST" "$(date -u +%Y-%m-%dT%H:%M:%SZ)" "$(field "$s" 5)" > "$out/.complete"
  echo "[$s] $(date -u +%H:%M:%S) done"
done

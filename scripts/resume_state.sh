#!/bin/sh
# Carry an unfinished training run across a move to another machine (runs/ is not in git):
#   sh scripts/resume_state.sh save runs/modex_cpu64_b2048_seed1     # copy its resume files into
#                                                                     # resume_state/<run>; commit it
#   sh scripts/resume_state.sh restore runs/modex_cpu64_b2048_seed1  # on a new machine: back into
#                                                                     # runs/<run> where it is missing
#   sh scripts/resume_state.sh drop runs/modex_cpu64_b2048_seed1     # once the run has ended; commit
# The resume files are the run folder's own files (state, log, config, provenance, policy), not
# its snapshots (policy_itr*) or TensorBoard folder. Only small states travel this way: a
# submission's diffs are capped at 256 MiB and a file added then removed counts twice, so a state
# over 50 MiB is refused (BC-RNN's ~150 MB trainer state stays on its machine).
# scripts/retrain_on_manifest.sh restores a step's run from resume_state/ before resuming it.
set -eu
[ $# -eq 2 ] || { echo "usage: sh scripts/resume_state.sh save|restore|drop runs/<run>" >&2; exit 2; }
run="${2%/}"
keep="resume_state/$(basename "$run")"
case "$1" in
  save)
    [ -d "$run" ] || { echo "error: $run missing: nothing to save" >&2; exit 2; }
    rm -rf "$keep.tmp" && mkdir -p "$keep.tmp"
    # a finished run (its .complete written) needs no trainer state: its policy and log travel
    skip_state='-false'
    [ -f "$run/.complete" ] && skip_state='-name *_state.safetensors'
    # shellcheck disable=SC2086
    find "$run" -maxdepth 1 -type f ! -name 'policy_itr*' ! \( $skip_state \) -exec cp -p {} "$keep.tmp/" \;
    size=$(du -sk "$keep.tmp" | cut -f1)
    if [ "$size" -gt 51200 ]; then
      rm -rf "$keep.tmp"
      echo "error: the resume files of $run are $size KiB (> 50 MiB): too large to commit" >&2
      exit 2
    fi
    rm -rf "$keep" && mv "$keep.tmp" "$keep"  # the old copy goes only once the new one is whole
    echo "saved $run into $keep ($size KiB): commit it"
    ;;
  restore)
    if [ -d "$run" ]; then
      echo "$run exists: it resumes from its own files, nothing restored"
    elif [ -d "$keep" ]; then
      mkdir -p "$(dirname "$run")" && cp -rp "$keep" "$run.tmp" && mv "$run.tmp" "$run"
      echo "restored $run from $keep"
    else
      echo "error: neither $run nor $keep exists" >&2
      exit 2
    fi
    ;;
  drop)
    rm -rf "$keep"
    echo "removed $keep: commit the removal"
    ;;
  *)
    echo "error: unknown command '$1' (save, restore or drop)" >&2
    exit 2
    ;;
esac

#!/bin/sh
# The benchmark harness's paper profile on the shipped checkpoints (4 OS x 3 stages x 20 trials
# x 3 seeds per method); resumable: rerun after a kill and only the missing trials run.
#   sh scripts/tables_paper.sh                                   # feasible + all, Tables 1 and 2, full sequences
#   PROTOCOLS=feasible sh scripts/tables_paper.sh --tables 1 --sequences 0   # the <= 1 h Table 1 run
#   sh scripts/tables_paper.sh --robust --unseen --clutter --variants all --selection expert modex
#                                                                # every table of results/v1
# A v1 evaluation-seed run is then published (python -m benchmarks.tables.publish, see
# results/README.md): its cells already published with the same file and rows are left out.
set -eu
. "$(dirname "$0")/_env.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
OUT="${OUT:-runs/tables_paper}"
PROTOCOLS="${PROTOCOLS:-feasible all}"
# shellcheck disable=SC2086
exec "$PYTHON" -m benchmarks.tables --profile paper --protocols $PROTOCOLS --out "$OUT" --no-progress "$@"

#!/bin/sh
# Paper-size collection with the committed expert (resumable: rerun this script after a kill).
set -eu
. "$(dirname "$0")/_env.sh"
"$PYTHON" -m seqgrasp_env.data.collect --stage 1 --trials 10 --workers 2 --seed 0 --out data/demos > data/collect_stage1.log 2>&1
"$PYTHON" -m seqgrasp_env.data.collect --stage 2 --trials 15 --workers 2 --seed 0 --out data/demos > data/collect_stage2.log 2>&1
"$PYTHON" -m seqgrasp_env.data.collect --stage 3 --trials 35 --workers 2 --seed 0 --out data/demos > data/collect_stage3.log 2>&1
echo done > data/collect_all.done

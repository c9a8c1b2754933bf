#!/bin/sh
# Paper-size collection with the committed expert (resumable: rerun this script after a kill).
# Runs from the repository root with ${PYTHON:-.venv/bin/python} (a relative PYTHON is taken
# from the repository root).
set -eu
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-.venv/bin/python}"
if ! command -v "$PYTHON" >/dev/null 2>&1; then
  echo "error: Python interpreter '$PYTHON' not found; run \`make setup\` first (or set PYTHON)" >&2
  exit 1
fi
mkdir -p data runs
"$PYTHON" -m seqgrasp_env.data.collect --stage 1 --trials 10 --workers 2 --seed 0 --out data/demos > data/collect_stage1.log 2>&1
"$PYTHON" -m seqgrasp_env.data.collect --stage 2 --trials 15 --workers 2 --seed 0 --out data/demos > data/collect_stage2.log 2>&1
"$PYTHON" -m seqgrasp_env.data.collect --stage 3 --trials 35 --workers 2 --seed 0 --out data/demos > data/collect_stage3.log 2>&1
echo done > data/collect_all.done

#!/usr/bin/env bash
# The release as a pip user gets it: build both distributions (seqgrasp, seqgrasp-checkpoints),
# twine-check them, install the wheels into a fresh virtual environment (torch 2.13.0 first: any
# other torch request pulls a multi-GB CUDA build, see README) and, from a folder outside the
# repository, run the benchmark's quick profile; fail unless every learned column was evaluated
# from the installed checkpoints. Before the checkpoints are installed, their absence must give
# a clear error and a "not available" column with the install hint, not a crash.
#
#   bash scripts/wheel_test.sh                   # what CI runs (make wheel-test)
#   WHEEL_TEST_BENCH_ARGS="--methods modex-bc --tables 1 --stages 1 --oppositions f1 --trials 1" \
#       bash scripts/wheel_test.sh               # a short run while developing
#
# PYTHON: the interpreter that builds (needs build and twine: the dev extra); default .venv's.
# WHEEL_TEST_KEEP=1 keeps the temporary folder (venv, wheels, outputs) and prints its path.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
PY=${PYTHON:-$REPO/.venv/bin/python}
BENCH_ARGS=${WHEEL_TEST_BENCH_ARGS:-}
TMP=$(mktemp -d "${TMPDIR:-/tmp}/seqgrasp-wheel-test.XXXXXX")
if [ "${WHEEL_TEST_KEEP:-0}" = 1 ]; then
    trap 'echo "wheel test: kept $TMP"' EXIT
else
    trap 'rm -rf "$TMP"' EXIT
fi
step() { echo "== wheel test [$((SECONDS))s]: $*"; }

step "build the sdists and wheels"
"$PY" -m build --outdir "$TMP/dist" . > "$TMP/build.log" 2>&1 || { tail -40 "$TMP/build.log"; exit 1; }
"$PY" -m build --outdir "$TMP/dist" packages/seqgrasp-checkpoints >> "$TMP/build.log" 2>&1 \
    || { tail -40 "$TMP/build.log"; exit 1; }
grep '^Successfully built' "$TMP/build.log"
"$PY" -m twine check --strict "$TMP"/dist/*
MAIN_WHEEL=$(ls "$TMP"/dist/seqgrasp-*-py3-none-any.whl)
CKPT_WHEEL=$(ls "$TMP"/dist/seqgrasp_checkpoints-*-py3-none-any.whl)

step "a fresh venv: torch 2.13.0 first, then seqgrasp[policies,dm]"
"$PY" -m venv "$TMP/venv"
VPY=$TMP/venv/bin/python
"$VPY" -m pip install -qq torch==2.13.0
# policies: the learned methods; dm: dm_control's inverse kinematics (SeqDiffuser's column)
"$VPY" -m pip install -qq "$MAIN_WHEEL[policies,dm]"
mkdir "$TMP/work"
cd "$TMP/work"  # outside the repository: nothing of it can be imported or found from here
unset PYTHONPATH SEQGRASP_CHECKPOINTS
export MUJOCO_GL=egl

step "without seqgrasp-checkpoints: a clear error and a not-available column"
"$VPY" - <<'EOF'
import modex_policies
from modex_policies.core.checkpoint import load_policy

assert "site-packages" in modex_policies.__file__, f"imported from {modex_policies.__file__}"
try:
    load_policy("modex")
except FileNotFoundError as e:
    assert "seqgrasp-checkpoints distribution (not installed)" in str(e), e
    print(f"load_policy('modex'): {e}")
else:
    raise SystemExit("load_policy('modex') loaded a file with no checkpoints installed")
EOF
"$TMP/venv/bin/seqgrasp-bench" --methods modex-bc --tables 1 --stages 1 --oppositions f1 \
    --trials 1 --workers 1 --no-progress --out missing > "$TMP/missing.log" 2>&1 \
    || { cat "$TMP/missing.log"; exit 1; }
grep -F "MoDex-BC: not available: checkpoint" missing/table1_feasible.md
grep -qF "install the seqgrasp-checkpoints distribution" missing/table1_feasible.md

step "install seqgrasp-checkpoints: the files, byte for byte, and load_policy by name"
"$VPY" -m pip install -qq "$CKPT_WHEEL"
"$VPY" - "$REPO/checkpoints" <<'EOF'
import hashlib
import sys
from pathlib import Path

import seqgrasp_checkpoints
from modex_policies.core.checkpoint import load_policy
from modex_policies.core.shipped import SHIPPED_FILES, checkpoint_path

repo, folder = Path(sys.argv[1]), seqgrasp_checkpoints.FOLDER
sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
shipped = sorted(p for pattern in ("*.safetensors", "*.log.csv", "*.eval.md") for p in repo.glob(pattern))
for f in shipped:
    assert sha(folder / f.name) == sha(f), f"{f.name}: the installed file differs"
for name, file in SHIPPED_FILES.items():
    assert checkpoint_path(name).resolve() == folder / file, (name, checkpoint_path(name))
policy = load_policy("modex")
assert policy.method == "modex", policy.method
print(f"{len(shipped)} files with the repository's sha256 in {folder}; load_policy('modex') -> {type(policy).__name__}")
EOF

step "seqgrasp-bench --profile quick $BENCH_ARGS"
# shellcheck disable=SC2086  # BENCH_ARGS: flags, split on purpose
"$TMP/venv/bin/seqgrasp-bench" --profile quick --no-progress --out quick $BENCH_ARGS
"$VPY" - <<'EOF'
import json
from pathlib import Path

import seqgrasp_checkpoints

manifest = json.loads(Path("quick/manifest.json").read_text())
entries = [e for part in ("methods", "table2") for rs in manifest[part].values() for e in rs]
learned = [e for e in entries if e["checkpoint"] is not None]
assert learned, "no learned column was run"
for e in learned:
    where = Path(e["checkpoint"]).resolve().parent
    print(f"  {e['name']:<28} {e['status']:<14} {e['checkpoint_sha256'] and e['checkpoint_sha256'][:12]}")
    assert e["status"] == "ok", f"{e['name']}: {e['status']}: {e['error']}"
    assert where == seqgrasp_checkpoints.FOLDER, f"{e['name']} ran {e['checkpoint']}"
print(f"{len(learned)} learned columns evaluated from the installed checkpoints")
EOF
step "passed"

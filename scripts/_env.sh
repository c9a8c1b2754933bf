# Sourced by the scripts of this folder: run from the repository root with
# ${PYTHON:-.venv/bin/python} (a relative PYTHON is taken from the repository root), fail clearly
# if that interpreter is missing, and create the output folders.
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-.venv/bin/python}"
if ! command -v "$PYTHON" >/dev/null 2>&1; then
  echo "error: Python interpreter '$PYTHON' not found; run \`make setup\` first (or set PYTHON)" >&2
  exit 1
fi
mkdir -p data runs

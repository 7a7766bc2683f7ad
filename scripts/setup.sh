#!/usr/bin/env bash
# Create .venv (if missing) and install SafeNet into it with the extras named as arguments.
#   bash scripts/setup.sh            # core only
#   bash scripts/setup.sh dev gui    # core + dev tools + GUI
# Uses PYTHON (default python3, 3.11 or newer). Safe to rerun: pip skips what is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($python --version 2>&1)"
  "$python" -m venv .venv
fi
extras=$(IFS=,; echo "$*")
spec="."
[ -n "$extras" ] && spec=".[$extras]"
echo "setup: installing $spec into .venv"
.venv/bin/python -m pip install --quiet --disable-pip-version-check --editable "$spec"

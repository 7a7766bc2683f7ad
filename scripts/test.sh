#!/usr/bin/env bash
# Quick start: set up .venv with the dev tools and run everything CI must prove:
# lint (ruff), format check, type check (mypy) and the whole pytest suite.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh -k parser`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh dev
export OMP_WAIT_POLICY=PASSIVE
echo "== ruff check";   .venv/bin/ruff check .
echo "== ruff format";  .venv/bin/ruff format --check .
echo "== mypy";         .venv/bin/mypy
echo "== pytest"
set +e
.venv/bin/pytest "$@"
status=$?
set -e
if [ "$status" -eq 5 ]; then
  echo "test.sh: pytest collected no tests; that is a failure, not a pass" >&2
  exit 1
fi
exit "$status"

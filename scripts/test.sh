#!/usr/bin/env bash
# Quick start: set up .venv with every extra and run everything CI must prove:
# lint (ruff), format check, type check (mypy) and the whole pytest suite, browser tests included.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh -k parser`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh dev gui train
# Browser tests drive Debian's Chromium (never a downloaded browser). Under CI=true they fail
# rather than skip when it is missing, so install it when we can.
if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test.sh: installing Debian's chromium for the browser tests"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "test.sh: /usr/bin/chromium is missing and this is not root; browser tests will skip" >&2
  fi
fi
# The PostgreSQL store's tests start a throwaway server from Debian's postgresql binaries (as the
# postgres user, in a temporary folder, stopped after; tests/_support/pg_support.py). Under
# CI=true they fail rather than skip when it is missing; without root they skip, saying why.
if ! ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test.sh: installing Debian's postgresql for the PostgreSQL store's tests"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
  else
    echo "test.sh: PostgreSQL is not installed and this is not root; its tests will skip" >&2
  fi
fi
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

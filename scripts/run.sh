#!/usr/bin/env bash
# Quick start: set up .venv and run SafeNet on the built-in demo data.
# Until the workbench lands this runs `safenet demo` (the paper's worked examples, checked live);
# extra arguments are passed to it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/safenet demo "$@"

#!/usr/bin/env bash
# Quick start: set up .venv with the GUI extra and run the workbench on the built-in demo data.
# Serves http://127.0.0.1:8080 (the URL is printed); extra arguments go to `safenet workbench`
# (e.g. `bash scripts/run.sh --port 0`). Stop it with Ctrl+C.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh gui
exec .venv/bin/safenet workbench "$@"

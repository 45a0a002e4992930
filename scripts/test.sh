#!/usr/bin/env bash
# The project's test command: lint, format check, type-check core, service and worker, then the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
.venv/bin/ruff format --check .
scripts/typecheck.sh
.venv/bin/python -m pytest -q "$@"

#!/usr/bin/env bash
# The project's test command: lint, format check, type-check core, service and worker, then the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
.venv/bin/ruff format --check .
scripts/typecheck.sh
# One worker more than cores: many tests spend minutes waiting on service processes of their own.
# tests/fixtures/scheduling.py keeps each module's shared fixtures on one worker and hands the long tests
# out first (so xdist must not reorder them by size); the slowest tests are listed at the end.
.venv/bin/python -m pytest -q -n "$(($(nproc) + 1))" --dist loadgroup --no-loadscope-reorder --durations=15 "$@"

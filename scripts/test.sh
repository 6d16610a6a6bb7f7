#!/usr/bin/env bash
# Install what the tests need, then run the whole test suite (LLVM backend on the CPU).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export LFSIM_BACKEND=${LFSIM_BACKEND:-llvm}
.venv/bin/ruff check lfsim tests benchmarks experiments   # lint first: [tool.ruff] in pyproject
exec .venv/bin/python -m pytest -q "$@"

#!/usr/bin/env bash
# Installs the project and its test dependencies into .venv (from scratch on a fresh machine),
# then runs the linters, the type checker and the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh dev
. .venv/bin/activate
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
ruff check src tests
mypy
python -m pytest "$@"

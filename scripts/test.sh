#!/usr/bin/env bash
# Installs the project and its test dependencies into .venv (from scratch on a fresh machine),
# then runs the linters, the type checker and the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh dev
. .venv/bin/activate
ruff check src tests
mypy
python -m pytest "$@"

#!/usr/bin/env bash
# The linter and the type checker, as scripts/test.sh runs them (configured in pyproject.toml):
# ruff on every Python file of the repository, mypy on the packages (src/ and plugins/*/src/).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m ruff check --no-cache .
python3 -m mypy

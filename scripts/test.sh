#!/usr/bin/env bash
# The README's test command: installs what a fresh machine needs, checks the code's lint and
# format, then runs the whole test suite. Extra arguments go to pytest (`scripts/test.sh -k docking`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
venv="${VENV:-.venv}"
"$venv/bin/ruff" check .
"$venv/bin/ruff" format --check .
exec "$venv/bin/python" -m pytest "$@"

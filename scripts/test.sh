#!/usr/bin/env bash
# The README's test command: installs what a fresh machine needs, then runs
# the whole test suite. Extra arguments go to pytest (`scripts/test.sh -k docking`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
exec "${VENV:-.venv}/bin/python" -m pytest "$@"

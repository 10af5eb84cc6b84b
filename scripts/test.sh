#!/usr/bin/env bash
# The test command of the README: installs what a fresh machine needs into a
# project virtual environment (.venv), then runs the whole test suite.
# Extra arguments go to pytest, e.g. `scripts/test.sh -k docking`.
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${VENV:-.venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e '.[test]'
exec "$venv/bin/python" -m pytest "$@"

#!/usr/bin/env bash
# Installs what a fresh machine needs: a project virtual environment (.venv,
# or $VENV) holding the console and its test tools. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${VENV:-.venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e '.[test]'

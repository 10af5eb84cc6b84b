#!/usr/bin/env bash
# The README's run command: installs on first use, then runs demolition-console
# with the given arguments.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
# only `train` renders a camera (Mesa's OpenGL, from apt where missing); the rest need no apt
if [ "${1:-}" = "train" ]; then
  bash "$here/scripts/install.sh" --train
else
  bash "$here/scripts/install.sh"
fi
exec "${VENV:-$here/.venv}/bin/demolition-console" "$@"

#!/usr/bin/env bash
# The README's run command: installs on first use, then runs demolition-console
# with the given arguments.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bash "$here/scripts/install.sh"
exec "${VENV:-$here/.venv}/bin/demolition-console" "$@"

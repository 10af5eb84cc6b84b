#!/usr/bin/env bash
# Installs the console into a project virtual environment (.venv, or $VENV): what running it
# needs, nothing else. With --train (scripts/run.sh train), also Mesa's EGL and OpenGL from
# Debian where missing, for the training's rendered camera (the demo's images are recorded: it
# needs no apt package). With --test (the README's test command), also what the tests need:
# Mesa, Debian's chromium (screenshot tests) and liburdfdom-tools (check_urdf) where missing,
# and the test extras. apt runs with sudo where not root. Safe to run again: pip runs only when
# pyproject.toml changed since the last install of that kind.
set -euo pipefail
cd "$(dirname "$0")/.."

test_tools=false
renderer=false
[ "${1:-}" = "--test" ] && test_tools=true && renderer=true
[ "${1:-}" = "--train" ] && renderer=true

missing=()
if $renderer; then
  # `train`'s rendered camera (console/camera/rendered.py): OpenGL through EGL, Mesa's software
  # renderer where there is no GPU; the libraries moderngl opens at run time
  for package in libgl1 libegl1 libegl-mesa0 libgl1-mesa-dri; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" ||
      missing+=("$package")
  done
fi
if $test_tools; then
  command -v chromium >/dev/null 2>&1 || missing+=(chromium)
  command -v check_urdf >/dev/null 2>&1 || missing+=(liburdfdom-tools)
fi
if [ ${#missing[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "installing with apt: ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}" >/dev/null
fi

venv="${VENV:-.venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
extras="."
$test_tools && extras=".[test]"
# a stamp of what was installed: pyproject.toml's content and the extras
stamp="$venv/.installed-$(sha256sum pyproject.toml | cut -c1-16)"
installed=false
[ -f "$stamp-test" ] && installed=true  # the test install holds all the running one needs
! $test_tools && [ -f "$stamp-run" ] && installed=true
[ -x "$venv/bin/demolition-console" ] || installed=false
if ! $installed; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$extras"
  touch "$stamp-$($test_tools && echo test || echo run)"
fi

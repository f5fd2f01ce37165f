#!/usr/bin/env bash
# Everything mail-lfd needs on a fresh Debian/Ubuntu machine, idempotent:
#  1. the Debian packages for headless rendering (MuJoCo through EGL or OSMesa, on the CPU);
#  2. a virtual environment (.venv) with the project and its dev tools.
# torch is pinned to the CPU build through constraints/cpu.txt; GPU users run
#   MAIL_CONSTRAINTS= bash scripts/setup.sh
# (empty: no pin) or point MAIL_CONSTRAINTS at a file of their own.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${MAIL_VENV:-.venv}
CONSTRAINTS=${MAIL_CONSTRAINTS-constraints/cpu.txt}
DEBIAN_PACKAGES=(libegl1 libegl-mesa0 libopengl0 libgl1 libgl1-mesa-dri libosmesa6)

missing=()
if command -v dpkg >/dev/null 2>&1; then
  for pkg in "${DEBIAN_PACKAGES[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else SUDO="none"; fi
  if [ "$SUDO" = none ]; then
    echo "setup: cannot install ${missing[*]} (not root, no sudo); rendering may fail" >&2
  else
    echo "setup: installing Debian packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
fi

PYTHON=${PYTHON:-python3}
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"

# Reinstall only when what we install from changed.
stamp="$VENV/.mail-lfd-installed"
want=$(cat pyproject.toml ${CONSTRAINTS:+"$CONSTRAINTS"} | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: installing mail-lfd into $VENV"
  "$VENV/bin/pip" install -q --disable-pip-version-check ${CONSTRAINTS:+-c "$CONSTRAINTS"} -e '.[dev]'
  echo "$want" > "$stamp"
fi

#!/usr/bin/env bash
# Set up evalkit on a fresh Debian/Ubuntu machine: the Debian packages for headless
# OpenGL (EGL and OSMesa through Mesa), a virtual environment, and evalkit with its extras.
#   VENV=<dir>      the virtual environment (default: .venv in the checkout)
#   EXTRAS=<list>   pip extras to install (default: all,test)
#   PYTHON=<exe>    the Python >= 3.11 that creates the venv (default: python3)
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-all,test}
PYTHON=${PYTHON:-python3}

# 1. Headless OpenGL for MuJoCo's renderer (see docs in README "Rendering").
GL_PACKAGES=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libosmesa6)
missing=()
if command -v dpkg >/dev/null 2>&1; then
  for pkg in "${GL_PACKAGES[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages for headless GL: ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "setup: need root to install ${missing[*]} (apt-get install ${missing[*]})" >&2; exit 1
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. The virtual environment and the package (editable, so the checkout is what runs).
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), "evalkit needs Python >= 3.11"'
  # torch's wheels (CUDA builds, run on the CPU too) and the simulators take ~7.5 GB.
  probe=$(realpath -m "$VENV"); while [ ! -d "$probe" ]; do probe=$(dirname "$probe"); done
  free_kb=$(df -Pk "$probe" | awk 'NR==2 {print $4}')
  if [ "${free_kb:-0}" -lt $((8 * 1024 * 1024)) ]; then
    echo "setup: a new venv needs ~8 GB free beside $VENV, $((free_kb / 1024 / 1024)) GB free: free disk space or set VENV=<dir> elsewhere" >&2
    exit 1
  fi
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e ".[${EXTRAS}]"
echo "setup: done; $("$VENV/bin/python" -c 'import evalkit, torch, mujoco; print(f"evalkit {evalkit.__version__}, torch {torch.__version__}, mujoco {mujoco.__version__}")')"

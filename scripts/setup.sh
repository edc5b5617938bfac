#!/usr/bin/env bash
# Set up biroad on a fresh machine: a virtual environment in .venv with a CPU build of PyTorch and the
# project (editable, with the [dev] extra). Safe to run again: it reuses what is already there.
#
#   bash scripts/setup.sh            # then: .venv/bin/python -m pytest
#
# Environment: PYTHON (interpreter, default python3), VENV (default .venv),
#              BIROAD_TORCH (a pip requirement for torch to install instead, e.g. "torch==2.5.1").
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}

# System packages the project needs (Debian names): Mesa's EGL and software OpenGL for headless
# MuJoCo rendering (MUJOCO_GL=egl, the default), and OSMesa for the MUJOCO_GL=osmesa fallback.
SYSTEM_PACKAGES=(libegl-mesa0 libgl1-mesa-dri libosmesa6)
if ((${#SYSTEM_PACKAGES[@]})); then
  missing=()
  for pkg in "${SYSTEM_PACKAGES[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  if ((${#missing[@]})); then
    if command -v apt-get >/dev/null 2>&1; then
      sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
      echo "[setup] installing system packages: ${missing[*]}"
      $sudo_cmd apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq \
        --no-install-recommends "${missing[@]}"
    else
      echo "[setup] warning: not a Debian system; install the equivalents of: ${missing[*]}" >&2
    fi
  fi
fi

"$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), "biroad needs Python >= 3.11, found " + sys.version' 
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
PY="$VENV/bin/python"
PIP=("$PY" -m pip --disable-pip-version-check -q)

# A CPU build of PyTorch, so a laptop or CI machine does not pull several GB of CUDA libraries:
# a wheel the machine keeps locally (pip's find-links) if there is one, else PyTorch's CPU index,
# else whatever PyPI gives.
if ! "$PY" -c 'import torch' 2>/dev/null; then
  if [ -n "${BIROAD_TORCH:-}" ]; then
    "${PIP[@]}" install "$BIROAD_TORCH"
  elif "${PIP[@]}" install --no-index --no-deps "torch>=2.4" 2>/dev/null; then
    echo "[setup] torch: installed the local CPU wheel"
  elif "${PIP[@]}" install "torch>=2.4" --index-url https://download.pytorch.org/whl/cpu 2>/dev/null; then
    echo "[setup] torch: installed from PyTorch's CPU index"
  else
    echo "[setup] torch: falling back to PyPI's default build"
  fi
fi

"${PIP[@]}" install -e ".[dev]"
# openpi's client, which the server's test drives: its package pins numpy < 2 for parts of it that the websocket
# client does not use (it needs websockets and msgpack, installed above), so it is installed without them
"${PIP[@]}" install --no-deps "openpi-client==0.1.2"
"$VENV/bin/biroad" --version
echo "[setup] done. Run the tests with: $VENV/bin/python -m pytest"

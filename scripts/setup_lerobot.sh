#!/usr/bin/env bash
# A side environment with the real LeRobot, for the test that opens biroad's LeRobot exports with it
# (tests/data/test_lerobot.py finds it at .venv-lerobot). LeRobot 0.4 pins torch < 2.11 and torchvision, which
# cannot live beside the CPU torch of .venv, so it gets its own: about 7 GB and 5 minutes on x86_64, where
# PyPI's torch 2.9.1 is a CUDA build (it runs on the CPU). Safe to run again: it reuses what is there.
#
#   bash scripts/setup_lerobot.sh    # then: .venv/bin/python -m pytest tests/data/test_lerobot.py
#
# Environment: PYTHON (interpreter, default python3), LEROBOT_VENV (default .venv-lerobot).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
LEROBOT_VENV=${LEROBOT_VENV:-.venv-lerobot}
# the newest LeRobot for Python 3.11 and the torch / torchvision pair it admits
REQUIREMENTS=(torch==2.9.1 torchvision==0.24.1 lerobot==0.4.4)

[ -x "$LEROBOT_VENV/bin/python" ] || "$PYTHON" -m venv "$LEROBOT_VENV"
if ! "$LEROBOT_VENV/bin/python" -c 'import lerobot.datasets.lerobot_dataset' 2>/dev/null; then
  "$LEROBOT_VENV/bin/python" -m pip --disable-pip-version-check -q install "${REQUIREMENTS[@]}" 2>&1 \
    | grep -v "^WARNING: Location" || true
fi
"$LEROBOT_VENV/bin/python" -c 'import lerobot, lerobot.datasets.lerobot_dataset; print("[setup_lerobot] lerobot", lerobot.__version__)'

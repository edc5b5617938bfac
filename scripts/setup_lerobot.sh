#!/usr/bin/env bash
# A side environment with the real LeRobot, for the test that opens biroad's LeRobot exports with it
# (tests/data/test_lerobot.py finds it at .venv-lerobot). LeRobot 0.4 pins torch < 2.11 and torchvision < 0.26 (its
# pyav video path needs torchvision.io.VideoReader, which later torchvision removed), which cannot live beside the
# CPU torch of .venv, so it gets its own: 8.1 GB (8.7 GB at the peak of the install) and 5 minutes on x86_64, where
# PyPI's torch 2.9.1 is a CUDA build (it runs on the CPU). Safe to run again: it reuses what is there.
#
#   bash scripts/setup_lerobot.sh    # then: .venv/bin/python -m pytest tests/data/test_lerobot.py
#
# Exit status 3: not enough free disk for the environment (nothing is left behind); any other failure removes the
# half-made environment too, so the disk is given back.
#
# Environment: PYTHON (interpreter, default python3), LEROBOT_VENV (default .venv-lerobot),
#              LEROBOT_NEEDS_MB (free disk it asks for before installing, default 9500: the install's
#              peak and room for the tests).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
LEROBOT_VENV=${LEROBOT_VENV:-.venv-lerobot}
NEEDS_MB=${LEROBOT_NEEDS_MB:-9500}
# the newest LeRobot for Python 3.11 and the torch / torchvision pair it admits
REQUIREMENTS=(torch==2.9.1 torchvision==0.24.1 lerobot==0.4.4)
check='import lerobot, lerobot.datasets.lerobot_dataset; print("[setup_lerobot] lerobot", lerobot.__version__)'

if [ -x "$LEROBOT_VENV/bin/python" ] && "$LEROBOT_VENV/bin/python" -c "$check" 2>/dev/null; then
  exit 0
fi

parent=$(dirname "$LEROBOT_VENV")
free_mb=$(df -Pm "$parent" | awk 'NR == 2 {print $4}')
if [ "$free_mb" -lt "$NEEDS_MB" ]; then
  echo "[setup_lerobot] not enough disk: ${free_mb} MB free under $parent, the LeRobot environment needs about" \
    "${NEEDS_MB} MB (set LEROBOT_NEEDS_MB to ask for less, or free some space)" >&2
  exit 3
fi

made=0
[ -x "$LEROBOT_VENV/bin/python" ] || { "$PYTHON" -m venv "$LEROBOT_VENV"; made=1; }
fail() {
  if [ "$made" = 1 ]; then
    rm -rf "$LEROBOT_VENV"
    echo "[setup_lerobot] $1; the half-made $LEROBOT_VENV was removed" >&2
  else
    echo "[setup_lerobot] $1" >&2
  fi
  exit 1
}
pip_q() { "$LEROBOT_VENV/bin/python" -m pip --disable-pip-version-check -q "$@" 2> >(grep -v "^WARNING: Location" >&2); }
plan=$(mktemp)
trap 'rm -f "$plan"' EXIT
# Resolve once, then install what pip chose one large wheel at a time with no copy in pip's cache: pip keeps every
# wheel of one command on disk until it ends, so one command over the CUDA libraries needs ~4 GB more than the
# environment itself (it filled an 11 GB disk here).
pip_q install --dry-run --ignore-installed --report "$plan" "${REQUIREMENTS[@]}" || fail "pip could not resolve ${REQUIREMENTS[*]}"
mapfile -t pins < <("$LEROBOT_VENV/bin/python" -c '
import json, sys
for item in json.load(open(sys.argv[1]))["install"]:
    print(item["metadata"]["name"] + "==" + item["metadata"]["version"])' "$plan")
large=() small=()
for pin in "${pins[@]}"; do
  case "${pin,,}" in nvidia-* | torch==* | torchvision==* | triton==*) large+=("$pin") ;; *) small+=("$pin") ;; esac
done
for pin in "${large[@]}"; do
  pip_q install --no-cache-dir --no-deps "$pin" || fail "installing $pin failed (above)"
done
pip_q install --no-cache-dir --no-deps "${small[@]}" || fail "installing LeRobot's other requirements failed (above)"
"$LEROBOT_VENV/bin/python" -c "$check" || fail "lerobot does not import (above)"

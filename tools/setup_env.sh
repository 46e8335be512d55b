#!/usr/bin/env bash
# Creates (or completes) the project's virtual environment in .venv.
# Idempotent: a complete .venv is left as it is (a stamp file records the pyproject it was built from).
set -euo pipefail
cd "$(dirname "$0")/.."

# A Chromium for the HTML replay's browser test (tests/sim/test_replay_browser.py, driven by playwright
# from the test extra; playwright's own browser download is not used). Without one that test skips.
install_browser() {
  local b
  for b in chromium chromium-browser google-chrome; do
    command -v "$b" >/dev/null 2>&1 && return 0
  done
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "[setup] no apt-get: no Chromium installed (the browser test will skip)" >&2; return 0
  fi
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo="sudo -n"; else
      echo "[setup] not root and no sudo: no Chromium installed (the browser test will skip)" >&2; return 0
    fi
  fi
  echo "[setup] installing chromium with apt-get" >&2
  { $sudo apt-get update -qq && $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null \
    || echo "[setup] apt-get install chromium failed (the browser test will skip)" >&2
}
if [ "${1:-}" = "--browser" ]; then
  install_browser
  exit 0
fi
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
VENV=.venv
STAMP=$VENV/.tbbf-installed
want=$(sha256sum pyproject.toml tools/setup_env.sh | sha256sum | cut -c1-16)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
  exit 0
fi
echo "[setup] creating/updating $VENV (first time takes a few minutes)" >&2
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/python -m pip"
$PIP install --quiet --upgrade pip setuptools wheel
# torch/torchvision first, as a pair that imports together (see shared/ENVIRONMENT.md).
$PIP install --quiet "torch==2.14.1" "torchvision==0.29.1"
$PIP install --quiet -e ".[test,bench]"
# ultralytics pulls the GUI build opencv-python; keep only opencv-python-headless.
if $VENV/bin/python -m pip show opencv-python >/dev/null 2>&1; then
  $PIP uninstall --quiet -y opencv-python
  hv=$($VENV/bin/python -m pip show opencv-python-headless | sed -n 's/^Version: //p')
  $PIP install --quiet --force-reinstall --no-deps "opencv-python-headless==$hv"
fi
install_browser
$VENV/bin/python -c "import cv2, pydrake, pinocchio, casadi, toppra, ruckig, torch, torchvision, ultralytics, skimage" 
echo "$want" > "$STAMP"
echo "[setup] $VENV ready" >&2

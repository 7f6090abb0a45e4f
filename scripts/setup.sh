#!/usr/bin/env bash
# Set up jepax on a fresh Debian/Ubuntu machine: system libraries for headless MuJoCo rendering
# (EGL via Mesa), a virtual environment in .venv, PyTorch, and jepax with its test extras.
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglvnd0"
  missing=""
  for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  if [ -n "$missing" ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing
  fi
  # The report.html test opens the page in a headless Chromium (Debian's package). Optional:
  # where it cannot be installed (Ubuntu ships it as a snap) that one test skips with a reason.
  if ! command -v chromium >/dev/null 2>&1; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        --no-install-recommends chromium; } >/dev/null 2>&1 \
      || echo "setup: chromium not installed; the report.html browser test will skip"
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
# CPU machines: take the CPU wheel of PyTorch first (an unpinned torch pulls a multi-GB CUDA
# build). GPU machines: set JEPAX_TORCH="torch" (or a CUDA wheel spec) to keep your CUDA build.
python -c "import torch" 2>/dev/null || python -m pip install -q "${JEPAX_TORCH:-torch==2.13.0}"
# LeWM's single-task envs: stable-worldmodel 0.1.1 without its declared deps (see pyproject's
# `lewm` extra), then the modules its env files need.
python -m pip install -q --no-deps "stable-worldmodel==0.1.1"
python -m pip install -q -e ".[dev,lewm,codecs]"

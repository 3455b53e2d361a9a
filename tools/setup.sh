#!/usr/bin/env bash
# Idempotent setup shared by tools/demo and tools/test (source it, do not run it).
#  - a virtual environment cached OUTSIDE the checkout, keyed by the hash of requirements.txt,
#    so a second run (or a fresh CI clone on the same machine) reuses it in seconds;
#  - the pinned stack in ONE pip command (torch + torchvision together, see requirements.txt);
#  - this checkout installed editable on top (cheap; redone when the venv holds another clone or none:
#    see admitdiff_installed in setup_lib.sh);
#  - Debian GL packages for headless EGL rendering, only if missing;
#  - the robot models (admitdiff assets), which is itself idempotent.
set -euo pipefail
ADMITDIFF_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ADMITDIFF_ROOT/tools/setup_lib.sh"
CACHE="${ADMITDIFF_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/admitdiff}"
KEY="$(cat "$ADMITDIFF_ROOT/requirements.txt" | sha256sum | cut -c1-12)"
VENV="${ADMITDIFF_VENV:-$CACHE/venv-$KEY}"
export ADMITDIFF_CACHE="$CACHE"   # the robot models go to $ADMITDIFF_CACHE/assets (sim/assets.py)
PY="${ADMITDIFF_PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3

log() { echo "[setup] $*" >&2; }

# Debian GL libraries used by MuJoCo's EGL backend (present on the base image; installed if not).
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    log "installing Debian EGL/GL packages"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1 libgles2 >/dev/null
  else
    log "warning: libEGL.so.1 not found and cannot apt-get; set MUJOCO_GL=osmesa or install libegl1"
  fi
fi

if [ ! -f "$VENV/.complete" ]; then
  log "creating $VENV (first run only: a few minutes)"
  rm -rf "$VENV"
  mkdir -p "$CACHE"
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q pip==26.3.1 setuptools==80.10.2 wheel==0.48.0   # the build tools, pinned too
  "$VENV/bin/python" -m pip install -q -r "$ADMITDIFF_ROOT/requirements.txt"
  touch "$VENV/.complete"
fi

admitdiff_ensure_editable "$VENV" "$ADMITDIFF_ROOT"

export PATH="$VENV/bin:$PATH"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
export PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"
export WANDB_MODE="${WANDB_MODE:-offline}"
export WANDB_SILENT=true
"$VENV/bin/admitdiff" assets --quiet

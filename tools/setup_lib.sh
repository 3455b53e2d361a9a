#!/usr/bin/env bash
# Functions of tools/setup.sh, in a file of their own so that tests can call them on a scratch venv.
# Source it; it defines functions only and changes nothing.

# True (status 0) when VENV has THIS checkout (ROOT) installed: `admitdiff` imports from ROOT/admitdiff and
# the console script exists. The import runs isolated (-I: neither the current directory nor PYTHONPATH is
# on sys.path) from a neutral folder, so a source tree in the working directory cannot pass for an
# installed distribution, and a venv installed from another clone does not pass for this one.
admitdiff_installed() {
  local venv="$1" root="$2"
  [ -x "$venv/bin/admitdiff" ] || return 1
  (cd / && "$venv/bin/python" -I - "$root" <<'PYEOF' 2>/dev/null)
import sys, pathlib, admitdiff
sys.exit(0 if pathlib.Path(admitdiff.__file__).resolve().parents[1] == pathlib.Path(sys.argv[1]).resolve() else 1)
PYEOF
}

# Editable install of ROOT into VENV unless it is already there (no deps: the venv has them all).
admitdiff_ensure_editable() {
  local venv="$1" root="$2"
  if ! admitdiff_installed "$venv" "$root"; then
    echo "[setup] installing this checkout (editable) from $root" >&2
    (cd / && "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e "$root")
    admitdiff_installed "$venv" "$root" || { echo "[setup] error: editable install of $root into $venv failed" >&2; return 1; }
  fi
}

# The test-only tools (requirements-test.txt), installed once per content of that file.
admitdiff_ensure_test_deps() {
  local venv="$1" root="$2" key
  key="$(sha256sum < "$root/requirements-test.txt" | cut -c1-12)"
  if [ ! -f "$venv/.test-$key" ]; then
    echo "[setup] installing the test tools (requirements-test.txt)" >&2
    "$venv/bin/python" -m pip install -q -r "$root/requirements-test.txt"
    touch "$venv/.test-$key"
  fi
}

# Debian's FFmpeg shared libraries, which torchcodec (LeRobot's video loader) needs; installed if missing.
admitdiff_ensure_ffmpeg_libs() {
  if ! ldconfig -p 2>/dev/null | grep -q 'libavcodec.so.59'; then
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
      echo "[setup] installing Debian FFmpeg libraries (for LeRobot's video loader)" >&2
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libavcodec59 libavformat59 \
        libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8 >/dev/null
    else
      echo "[setup] warning: FFmpeg libraries missing and cannot apt-get; LeRobot video-loader tests will skip" >&2
    fi
  fi
}

# The environment of the optional extra admitdiff[lerobot] (requirements-lerobot.txt), LAYERED on VENV: a venv
# of its own whose site-packages holds the extra's pins (downgrades of packaging, setuptools and fsspec
# included) and comes first on sys.path, then VENV's site-packages and this checkout (one .pth file). So the
# extra is tested in its own environment without a second copy of torch (~0.5 GB, about a minute).
# --ignore-installed: pip must never uninstall the newer versions it sees in VENV. Prints the venv's path.
admitdiff_ensure_lerobot_env() {
  local venv="$1" root="$2" key lvenv base site
  key="$(cat "$root/requirements.txt" "$root/requirements-lerobot.txt" | sha256sum | cut -c1-12)"
  lvenv="${venv%/}-lerobot-$key"
  if [ ! -f "$lvenv/.complete" ]; then
    echo "[setup] creating $lvenv (the LeRobot extra, layered on $venv)" >&2
    rm -rf "$lvenv"
    base="$("$venv/bin/python" -c 'import sys; print(sys._base_executable)')"
    "$base" -m venv --without-pip "$lvenv"
    site="$("$lvenv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    "$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' > "$site/admitdiff_layer.pth"
    echo "$root" >> "$site/admitdiff_layer.pth"
    (cd / && "$lvenv/bin/python" -m pip install -q --no-deps --ignore-installed -r "$root/requirements-lerobot.txt") >&2
    touch "$lvenv/.complete"
  fi
  admitdiff_ensure_ffmpeg_libs
  echo "$lvenv"
}

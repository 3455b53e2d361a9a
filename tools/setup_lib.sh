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

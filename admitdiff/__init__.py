"""admitdiff: AdmitDiff Policy (admittance visuomotor diffusion policy) for UR5e + LEAP Hand in MuJoCo."""

import hashlib as _hashlib
import os as _os
import sys as _sys
from pathlib import Path as _Path

# MuJoCo picks its GL backend at import time: headless EGL unless the user chose otherwise.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])


def _numba_cache_dir() -> _Path:
    """``<admitdiff cache>/numba/<hash of the package's numba sources>``.

    Why: numba's on-disk cache of a compiled function is keyed by ITS file's timestamp only, while a compiled
    caller inlines its compiled callees from other modules (``sim.kernels.run_segment`` calls
    ``control.admittance_numba.substep``): after an edit of the callee's module alone, the default cache keeps
    serving the old callee inside the caller. Keying the cache folder by the content of every module that uses
    numba makes any such edit a fresh compile. The admitdiff cache is ``$ADMITDIFF_CACHE``, else
    ``$XDG_CACHE_HOME/admitdiff``, else ``~/.cache/admitdiff`` (as ``tools/setup.sh`` and ``sim.assets``)."""
    root = _Path(__file__).resolve().parent
    h = _hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        src = f.read_bytes()
        if b"numba" in src:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + src)
    xdg = _Path(_os.environ.get("XDG_CACHE_HOME") or _Path.home() / ".cache")
    base = _Path(_os.environ.get("ADMITDIFF_CACHE") or xdg / "admitdiff").expanduser()
    return base / "numba" / h.hexdigest()[:12]


if "NUMBA_CACHE_DIR" not in _os.environ:  # a user's own choice wins (and its staleness is theirs)
    _os.environ["NUMBA_CACHE_DIR"] = str(_numba_cache_dir())
    if "numba" in _sys.modules:  # imported before us: its config has read the environment already
        _sys.modules["numba"].config.CACHE_DIR = _os.environ["NUMBA_CACHE_DIR"]

__version__ = "0.1.0"

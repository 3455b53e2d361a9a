"""admitdiff: AdmitDiff Policy (admittance visuomotor diffusion policy) for UR5e + LEAP Hand in MuJoCo."""

import os as _os

# MuJoCo picks its GL backend at import time: headless EGL unless the user chose otherwise.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

__version__ = "0.1.0"

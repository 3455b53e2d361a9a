"""Sim-side rotation and filter arithmetic in numpy: the twin of :mod:`admitdiff.geometry`.

:mod:`admitdiff.geometry` is batched, differentiable torch for the models; this module is the same
arithmetic on plain float64 numpy arrays for the simulator, the demonstrators, the tasks and teleop, which
work on one pose at a time and must not round-trip through torch. Quaternions are (w, x, y, z) (MuJoCo's
order) and unit; matrices are 3x3 rotations, columns = the rotated frame's axes in the reference frame.
"""

from __future__ import annotations

import math

__all__ = ["lowpass_alpha"]


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Factor ``a`` of the first-order low-pass ``y += a (x - y)`` sampled every ``dt_s`` s, cut-off ``cutoff_hz`` Hz.

    ``a = dt / (tau + dt)`` with the RC time constant ``tau = 1 / (2 pi f_c)``, i.e. ``2 pi f dt / (1 + 2 pi f dt)``:
    the backward-Euler discretisation of ``tau y' = x - y``. The exact (zero-order-hold) discretisation is
    ``1 - exp(-dt / tau)``; the Euler factor is smaller, so its effective cut-off is ``ln(1 + 2 pi f dt) / (2 pi dt)``
    (17.8 Hz for a nominal 20 Hz at 500 Hz; 9.4 Hz for 10 Hz). The exact form is truer to ``cutoff_hz``, but
    this form is kept because the F/T filter, the task predicates and the recorded force labels have always
    used it (changing it moves every demonstration); the cut-offs in the configs are tuned with it.
    """
    for name, value in (("cutoff_hz", cutoff_hz), ("dt_s", dt_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (tau_s + dt_s)

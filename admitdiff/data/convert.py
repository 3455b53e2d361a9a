"""Pre-processing of raw demonstrations into the stored layout (paper Sec. IV-A, "Implementation details").

The paper converts the end-effector pose, recorded as a rotation vector, to rotation6d (Zhou et al. 2019),
and applies a first-order low-pass filter to the contact force before it becomes the force label. The
rotation math is :mod:`admitdiff.geometry`'s; this module only applies it along the time axis.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from admitdiff import geometry, keys

__all__ = ["rotvec_to_rot6d", "pose_rotvec_to_pos_rot6d", "lowpass_alpha", "lowpass"]


def rotvec_to_rot6d(rotvec: Tensor) -> Tensor:
    """(..., 3) rotation vector (axis * angle, rad) -> (..., 6) rotation6d ``[R[:, 0], R[:, 1]]``."""
    if not isinstance(rotvec, Tensor) or rotvec.shape[-1:] != (3,):
        raise ValueError(f"rotvec must be a (..., 3) tensor, got {getattr(rotvec, 'shape', type(rotvec))}")
    return geometry.matrix_to_rotation6d(geometry.rotvec_to_matrix(rotvec))


def pose_rotvec_to_pos_rot6d(pose: Tensor) -> tuple[Tensor, Tensor]:
    """(..., 6) raw robot pose ``[x, y, z (m) | rotation vector (rad)]`` -> (pos (..., 3), rot6d (..., 6)).

    This is the UR controller's TCP pose format, which the paper's raw data uses.
    """
    if not isinstance(pose, Tensor) or pose.shape[-1:] != (keys.POS_DIM + 3,):
        raise ValueError(f"pose must be a (..., 6) [position | rotation vector] tensor, got "
                         f"{getattr(pose, 'shape', type(pose))}")
    return pose[..., : keys.POS_DIM], rotvec_to_rot6d(pose[..., keys.POS_DIM:])


def lowpass_alpha(cutoff_hz: float, rate_hz: float) -> float:
    """First-order RC low-pass smoothing factor ``a = dt / (RC + dt)``, ``RC = 1 / (2 pi f_c)``, ``dt = 1/rate``."""
    for name, value in (("cutoff_hz", cutoff_hz), ("rate_hz", rate_hz)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite frequency (Hz), got {value!r}")
    dt = 1.0 / rate_hz
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (rc + dt)


def lowpass(x: Tensor, *, alpha: float | None = None, cutoff_hz: float | None = None,
            rate_hz: float | None = None) -> Tensor:
    """First-order low-pass along the time axis (dim 0) of ``x`` (T, ...) sampled at ``rate_hz``.

    ``y_0 = x_0`` and ``y_t = y_{t-1} + a (x_t - y_{t-1})`` (the discrete RC filter; as the IIR filter
    ``b = [a], a = [1, a - 1]`` started in steady state at ``x_0``, so there is no start-up transient from
    zero). Give either ``alpha`` in (0, 1] or ``cutoff_hz`` and ``rate_hz`` (then ``a`` = :func:`lowpass_alpha`).
    Applied to the measured force this gives the force label (Sec. IV-A); its phase lag at the cutoff is
    45 degrees, so keep ``cutoff_hz`` well above the contact dynamics the policy must learn.
    Computation in float64, returned in ``x``'s dtype.
    """
    if not isinstance(x, Tensor) or x.dim() < 1 or x.shape[0] < 1 or not x.is_floating_point():
        raise ValueError(f"x must be a floating (T, ...) tensor with T >= 1, got "
                         f"{getattr(x, 'dtype', type(x))} {tuple(getattr(x, 'shape', ()))}")
    if alpha is not None:
        if cutoff_hz is not None or rate_hz is not None:
            raise ValueError("give either alpha or (cutoff_hz, rate_hz), not both")
        if not (isinstance(alpha, (int, float)) and 0.0 < alpha <= 1.0):
            raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
        a = float(alpha)
    else:
        if cutoff_hz is None or rate_hz is None:
            raise ValueError(f"give alpha, or both cutoff_hz and rate_hz (got cutoff_hz={cutoff_hz}, "
                             f"rate_hz={rate_hz})")
        a = lowpass_alpha(cutoff_hz, rate_hz)
    if not torch.isfinite(x).all():
        raise ValueError("x contains NaN/inf; the filter would spread them over every later step")
    xd = x.to(torch.float64)
    y = torch.empty_like(xd)
    prev = xd[0]
    y[0] = prev
    for t in range(1, xd.shape[0]):   # a recursion: each step needs the previous output
        prev = prev + a * (xd[t] - prev)
        y[t] = prev
    return y.to(x.dtype)

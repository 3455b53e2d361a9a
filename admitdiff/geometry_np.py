"""Sim-side rotation and filter arithmetic in numpy: the one-pose twin of :mod:`admitdiff.geometry`.

:mod:`admitdiff.geometry` is batched, differentiable torch for the models; this module is the same
arithmetic for ONE pose at a time on plain float64 numpy arrays, for the simulator, the tasks, the
demonstrators and teleop, which must not round-trip through torch for a quaternion product. Every function
but :func:`lowpass_alpha` (set-up time: it validates its arguments) is scalar arithmetic on small float64
arrays and ``register_jitable``: called from Python it is plain Python (no compilation), called from
``numba.njit`` code (a per-physics-step kernel) it is compiled into it (``tests/test_geometry_np.py``).

Conventions (the same as :mod:`admitdiff.geometry`, see there and ``admitdiff.keys``)
    Rotation matrix  ``R`` (3, 3) maps body-frame vectors to world-frame vectors: ``v_w = R v_b``.
    Rotation6d       (6,) ``[R[:, 0], R[:, 1]]``, the first two COLUMNS of ``R``; decoded by Gram-Schmidt.
    Quaternion       (4,) scalar-FIRST ``(w, x, y, z)`` (MuJoCo's order). Conversions return the canonical
                     sign: ``w > 0``, or for ``w == 0`` the first non-zero of ``(x, y, z)`` positive.
    Rotation vector  (3,) axis * angle, rad; angle in ``[0, pi]`` for outputs.
    Composition      ``quat_mul(q_a, q_b)`` is the rotation ``R_a R_b`` (apply ``b`` first).
    Yaw              rotation about world +z, rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

__all__ = [
    "quat_mul", "quat_conjugate", "quat_normalize", "quat_canonicalize",
    "quat_to_matrix", "matrix_to_quat", "rotation6d_to_matrix", "matrix_to_rotation6d",
    "quat_to_rotation6d", "rotation6d_to_quat", "quat_to_rotvec", "rotvec_to_quat",
    "quat_slerp", "rotation_error", "quat_error",
    "yaw_quat", "rot_z", "yaw_of", "wrap_pi", "lowpass_alpha",
]

# Below this squared norm, rotation vectors / quaternion vector parts use a Taylor series (as geometry.py:
# the truncation error O(norm^4) = 1e-16 is below float64 round-off of the closed form there).
_SMALL_SQ = 1e-8
_EPS = 2.220446049250313e-16      # float64 machine epsilon
_TINY = 2.2250738585072014e-308   # smallest normal float64


# ---- quaternion basics -----------------------------------------------------------------------------------

@register_jitable
def quat_mul(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Hamilton product ``q_a * q_b`` (4,): the rotation ``R_a R_b``. No normalisation (as ``mju_mulQuat``).

    Grouped as geometry.py's ``w = aw bw - av.bv``, ``v = (aw bv + bw av) + av x bv``, so the two differ only
    where torch fuses a multiply-add in the cross product (1 ulp); with ``q_a`` a yaw it equals ``mju_mulQuat``.
    """
    aw, ax, ay, az = q_a[0], q_a[1], q_a[2], q_a[3]
    bw, bx, by, bz = q_b[0], q_b[1], q_b[2], q_b[3]
    out = np.empty(4)
    out[0] = aw * bw - (ax * bx + ay * by + az * bz)
    out[1] = (aw * bx + bw * ax) + (ay * bz - az * by)
    out[2] = (aw * by + bw * ay) + (az * bx - ax * bz)
    out[3] = (aw * bz + bw * az) + (ax * by - ay * bx)
    return out


@register_jitable
def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """(w, -x, -y, -z) (4,): the inverse rotation of a unit quaternion."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = q[0], -q[1], -q[2], -q[3]
    return out


@register_jitable
def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,). A zero quaternion has no rotation: the result is NaN-free but meaningless."""
    n = max(math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), _TINY)
    out = np.empty(4)
    for i in range(4):
        out[i] = q[i] / n
    return out


@register_jitable
def quat_canonicalize(q: np.ndarray) -> np.ndarray:
    """The same rotation with ``w > 0``, or for ``w == 0`` the first non-zero of ``(x, y, z)`` positive (4,)."""
    sign = 1.0
    for i in range(4):          # the first non-zero component decides (scipy's rule); all zero: unchanged
        if q[i] != 0.0:
            sign = 1.0 if q[i] > 0.0 else -1.0
            break
    out = np.empty(4)
    for i in range(4):
        out[i] = sign * q[i]
    return out


# ---- quaternion <-> matrix <-> rotation6d ------------------------------------------------------------------

@register_jitable
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) (w, x, y, z) -> (3, 3) rotation. Non-unit quaternions are normalised implicitly."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)
    R[1, 0], R[1, 1], R[1, 2] = s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)
    R[2, 0], R[2, 1], R[2, 2] = s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)
    return R


@register_jitable
def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> canonical unit quaternion (4,), by Shepperd's method (accurate at every angle).

    ``K = 4 q q^T`` is linear in R; its row with the largest diagonal entry (>= 1, since trace K = 4) is
    ``4 q_i q``, normalised to ``+-q``: the same rows, in the same order of preference, as geometry.py.
    """
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    K = np.empty((4, 4))
    K[0, 0], K[1, 1] = 1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22
    K[2, 2], K[3, 3] = 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22
    K[0, 1] = K[1, 0] = m21 - m12
    K[0, 2] = K[2, 0] = m02 - m20
    K[0, 3] = K[3, 0] = m10 - m01
    K[1, 2] = K[2, 1] = m01 + m10
    K[1, 3] = K[3, 1] = m02 + m20
    K[2, 3] = K[3, 2] = m12 + m21
    best = 0
    for i in range(1, 4):       # strict >: ties keep the first, as torch.argmax
        if K[i, i] > K[best, best]:
            best = i
    return quat_canonicalize(quat_normalize(K[best].copy()))


@register_jitable
def rotation6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """(6,) rotation6d -> (3, 3) proper rotation by Gram-Schmidt (Zhou et al. 2019).

    ``r6[:3]`` gives the first column, ``r6[3:]`` orthogonalised against it the second, their cross product
    the third. A degenerate input (first half ~ 0, or the halves parallel) still gives a proper rotation
    (the fallback of geometry.py: x axis for the first column, then a fixed perpendicular), never NaN.
    """
    a1 = np.array([r6[0], r6[1], r6[2]])
    a2 = np.array([r6[3], r6[4], r6[5]])
    n1_sq = a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]
    b1 = a1 / math.sqrt(max(n1_sq, _TINY))
    d = b1[0] * a2[0] + b1[1] * a2[1] + b1[2] * a2[2]
    u2 = a2 - d * b1
    n2_sq = u2[0] * u2[0] + u2[1] * u2[1] + u2[2] * u2[2]
    b2 = u2 / math.sqrt(max(n2_sq, _TINY))
    a2_sq = a2[0] * a2[0] + a2[1] * a2[1] + a2[2] * a2[2]
    if n1_sq <= _EPS * _EPS or n2_sq <= (16.0 * _EPS) ** 2 * max(a2_sq, 1.0):
        if n1_sq <= _EPS * _EPS:
            b1 = np.array([1.0, 0.0, 0.0])
        least = int(np.argmin(np.abs(b1)))   # the basis axis least aligned with b1
        e = np.zeros(3)
        e[least] = 1.0
        fb = _cross(b1, e)
        b2 = fb / math.sqrt(fb[0] * fb[0] + fb[1] * fb[1] + fb[2] * fb[2])
    b3 = _cross(b1, b2)
    R = np.empty((3, 3))
    for i in range(3):          # columns
        R[i, 0], R[i, 1], R[i, 2] = b1[i], b2[i], b3[i]
    return R


@register_jitable
def matrix_to_rotation6d(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> (6,): the first two columns, ``[R[:, 0], R[:, 1]]``."""
    out = np.empty(6)
    for i in range(3):
        out[i], out[3 + i] = R[i, 0], R[i, 1]
    return out


@register_jitable
def quat_to_rotation6d(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion -> (6,) rotation6d."""
    return matrix_to_rotation6d(quat_to_matrix(q))


@register_jitable
def rotation6d_to_quat(r6: np.ndarray) -> np.ndarray:
    """(6,) rotation6d -> canonical unit quaternion (4,)."""
    return matrix_to_quat(rotation6d_to_matrix(r6))


# ---- rotation vectors, interpolation, errors ---------------------------------------------------------------

@register_jitable
def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion -> (3,) rotation vector (rad), angle in [0, pi] (the shortest representation)."""
    q = quat_normalize(q)
    if q[0] < 0.0:              # w >= 0 -> angle <= pi
        q = -q
    w = q[0]
    n_sq = q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    if n_sq < _SMALL_SQ:        # angle / n = 2 atan(n / w) / n = (2 / w) (1 - n^2 / (3 w^2) + O(n^4))
        scale = (2.0 / w) * (1.0 - n_sq / (3.0 * w * w))
    else:
        n = math.sqrt(n_sq)
        scale = 2.0 * math.atan2(n, w) / n
    return np.array([q[1] * scale, q[2] * scale, q[3] * scale])


@register_jitable
def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (rad) -> canonical unit quaternion (4,)."""
    th_sq = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    if th_sq < _SMALL_SQ:       # sin(th / 2) / th = 1/2 - th^2 / 48 + th^4 / 3840 - ...
        s = 0.5 - th_sq / 48.0 + th_sq * th_sq / 3840.0
        w = 1.0 - th_sq / 8.0 + th_sq * th_sq / 384.0
    else:
        th = math.sqrt(th_sq)
        s = math.sin(0.5 * th) / th
        w = math.cos(0.5 * th)
    return quat_canonicalize(np.array([w, r[0] * s, r[1] * s, r[2] * s]))


@register_jitable
def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical linear interpolation (4,) along the SHORTEST arc, ``q0 * exp(t * log(q0^-1 q1))``.

    ``t = 0`` gives ``q0``, ``t = 1`` gives ``q1`` (as a rotation); the same as ``scipy``'s ``Slerp`` and
    :func:`admitdiff.geometry.quat_slerp`. Output canonical.
    """
    q0 = quat_normalize(q0)
    delta = quat_to_rotvec(quat_mul(quat_conjugate(q0), quat_normalize(q1)))   # (3,) body frame of q0, rad
    return quat_canonicalize(quat_mul(q0, rotvec_to_quat(t * delta)))


@register_jitable
def rotation_error(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of ``R_a R_b^T``, world frame, rad: the rotation that carries ``R_b`` onto ``R_a``."""
    return quat_to_rotvec(matrix_to_quat(R_a @ R_b.T))


@register_jitable
def quat_error(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Quaternion form of :func:`rotation_error`: rotation vector (3,) of ``q_a * q_b^-1``, world frame, rad."""
    return quat_to_rotvec(quat_mul(quat_normalize(q_a), quat_conjugate(quat_normalize(q_b))))


# ---- yaw (rotation about world +z) ----------------------------------------------------------------------

@register_jitable
def yaw_quat(angle_rad: float) -> np.ndarray:
    """(4,) (w, x, y, z) of the rotation about world +z by ``angle_rad``."""
    return np.array([math.cos(0.5 * angle_rad), 0.0, 0.0, math.sin(0.5 * angle_rad)])


@register_jitable
def rot_z(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about world +z by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@register_jitable
def yaw_of(R: np.ndarray) -> float:
    """Yaw (rad, (-pi, pi]) of the rotation ``R`` (3, 3): the heading of its x axis in the world x-y plane."""
    return math.atan2(R[1, 0], R[0, 0])


@register_jitable
def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


# ---- filters ----------------------------------------------------------------------------------------------

def lowpass_alpha(cutoff_hz: float, dt_s: float, zoh: bool = False) -> float:
    """Factor ``a`` of the first-order low-pass ``y += a (x - y)`` sampled every ``dt_s`` s, cut-off ``cutoff_hz`` Hz.

    ``a = dt / (tau + dt)`` with the RC time constant ``tau = 1 / (2 pi f_c)``, i.e. ``2 pi f dt / (1 + 2 pi f dt)``:
    the backward-Euler discretisation of ``tau y' = x - y``. The exact (zero-order-hold) discretisation is
    ``1 - exp(-dt / tau)``; the Euler factor is smaller, so its effective cut-off is ``ln(1 + 2 pi f dt) / (2 pi dt)``
    (17.8 Hz for a nominal 20 Hz at 500 Hz; 9.4 Hz for 10 Hz). The exact form is truer to ``cutoff_hz``, but
    this form is kept because the F/T filter, the task predicates and the recorded force labels have always
    used it (changing it moves every demonstration); the cut-offs in the configs are tuned with it.
    ``zoh=True`` gives the exact form, for filters new enough to choose (the admittance's velocity feed-forward,
    updated every 0.1 s, where the two differ most: 0.47 against 0.39 at 1 Hz).
    """
    for name, value in (("cutoff_hz", cutoff_hz), ("dt_s", dt_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
    return -math.expm1(-dt_s / tau_s) if zoh else dt_s / (tau_s + dt_s)


@register_jitable
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,) ``a x b`` of two (3,) vectors, without np.cross's general-shape overhead."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

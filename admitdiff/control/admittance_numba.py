"""The admittance step of ``control.admittance`` compiled for one environment on the CPU (numba).

Same equations, update order and safety limits as :func:`admitdiff.control.admittance.admittance_step`
(read its module docstring: semi-implicit Euler of eq. 7-9, then the deviation, speed and force limits in
that order). The torch version is the reference: batched, differentiable (gain tuning, gradcheck). This
one exists because the sim's 500 Hz loop steps ONE environment per process, where a dozen torch ops of
shape (1, 3) cost more than the physics step itself; compiled, the step costs about a microsecond.
``tests/test_admittance_numba.py`` checks that both agree to 1e-12 with and without active limits.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def coefficients(mass, damping, stiffness, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dt/M, dt B/M, dt K/M), each (3,): the discrete coefficients of eq. 8-9 (units s/kg, 1, 1/s)."""
    m = np.asarray(mass, np.float64).reshape(3)
    return dt / m, dt * np.asarray(damping, np.float64).reshape(3) / m, dt * np.asarray(stiffness, np.float64).reshape(3) / m


def limits(max_deviation, max_speed, force_limit) -> np.ndarray:
    """(3,) [max |p − p_d| m, max |ṗ| m/s, force limit N]; a disabled limit is +inf."""
    return np.array([np.inf if x is None else float(x) for x in (max_deviation, max_speed, force_limit)])


@njit(cache=True)
def step(p, v, force, force_d, p_d, v_d, a_d, c_force, c_damp, c_stiff, dt, lim, flags):
    """Advance (p, v) in place by one substep (all (3,), world frame, SI; FORCE SIGN of keys.py).

    ``lim`` from :func:`limits`; ``flags`` (3,) int64 is incremented where the deviation, speed or force
    limit acted. Returns False if the new state is not finite (the caller raises)."""
    vn = np.empty(3)
    for i in range(3):
        vn[i] = (v[i] + c_force[i] * (force[i] - force_d[i]) + c_damp[i] * (v_d[i] - v[i])
                 + c_stiff[i] * (p_d[i] - p[i]) + dt * a_d[i])
    # deviation: the position update would land at e = p + vn dt − p_d; keep |e| <= lim[0]
    if lim[0] < np.inf:
        e0 = p[0] + vn[0] * dt - p_d[0]
        e1 = p[1] + vn[1] * dt - p_d[1]
        e2 = p[2] + vn[2] * dt - p_d[2]
        n = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if n > lim[0]:
            s = lim[0] / n - 1.0
            vn[0] += e0 * s / dt
            vn[1] += e1 * s / dt
            vn[2] += e2 * s / dt
            flags[0] += 1
    if lim[1] < np.inf:
        n = np.sqrt(vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2])
        if n > lim[1]:
            s = lim[1] / n
            vn[0] *= s
            vn[1] *= s
            vn[2] *= s
            flags[1] += 1
    if lim[2] < np.inf:
        fn = np.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
        if fn > lim[2]:
            # back off along F_hat at >= (|F| - limit) / b_F, b_F = F_hat^T B F_hat (B = c_damp / c_force)
            along = (vn[0] * force[0] + vn[1] * force[1] + vn[2] * force[2]) / fn
            b_f = 0.0
            for i in range(3):
                b_f += (c_damp[i] / c_force[i]) * (force[i] / fn) ** 2
            rate = (fn - lim[2]) / max(b_f, 1.0)
            if rate > lim[1]:
                rate = lim[1]
            if along < rate:
                for i in range(3):
                    vn[i] += (rate - along) * force[i] / fn
            flags[2] += 1
    ok = True
    for i in range(3):
        v[i] = vn[i]
        p[i] = p[i] + vn[i] * dt
        if not np.isfinite(p[i]) or not np.isfinite(v[i]):
            ok = False
    return ok

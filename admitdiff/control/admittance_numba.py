"""The execution law of ``control`` compiled for one environment on the CPU (numba): the admittance step of
``control.admittance`` and the two-knot interpolation of ``control.interpolate``.

Same equations, update order and safety limits as :func:`admitdiff.control.admittance.admittance_step`
(read its module docstring: semi-implicit Euler of eq. 7-9, then the deviation, speed and force limits in
that order), and the same interp1d / shortest-arc Slerp as :func:`admitdiff.control.interpolate.interpolate`
for the one segment [previous point, new point] that ``sim.executor`` runs per policy step. The torch
versions are the reference: batched, differentiable (gain tuning, gradcheck). These exist because the sim's
500 Hz loop steps ONE environment per process, where a dozen torch ops of shape (1, 3) cost more than the
physics step itself (the torch interpolation of one segment: ~4 ms, 40x a physics step, on this project's
CPUs); compiled, the step costs about a microsecond. ``tests/test_admittance_numba.py`` checks that both
agree to 1e-12 (law, with and without active limits; interpolation, ordinary and degenerate rotations).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from admitdiff import geometry_np as gnp

TINY = np.finfo(np.float64).tiny  # smallest normal float64: the floor of a norm before dividing by it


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
    apply_limits(p, vn, force, p_d, c_force, c_damp, dt, lim, flags)
    ok = True
    for i in range(3):
        v[i] = vn[i]
        p[i] = p[i] + vn[i] * dt
        if not np.isfinite(p[i]) or not np.isfinite(v[i]):
            ok = False
    return ok


@njit(cache=True)
def apply_limits(p, vn, force, p_d, c_force, c_damp, dt, lim, flags):
    """The safety limits on the commanded point's new velocity ``vn`` (3,) m/s (in place), in this order:
    deviation (|p + vn dt - p_d| <= lim[0]), speed (|vn| <= lim[1]), force back-off (|F| > lim[2]: the
    velocity along F_hat raised to at least (|F| - lim[2]) / b_F, b_F = F_hat^T B F_hat with B = c_damp /
    c_force, capped at lim[1]). The ONE implementation for both modes: the admittance law's velocity
    (:func:`step`) and position mode's (:func:`position_step`). Each limit that acts adds 1 to its ``flags``
    entry; returns how many acted."""
    acted = 0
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
            acted += 1
    if lim[1] < np.inf:
        n = np.sqrt(vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2])
        if n > lim[1]:
            s = lim[1] / n
            vn[0] *= s
            vn[1] *= s
            vn[2] *= s
            flags[1] += 1
            acted += 1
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
            acted += 1
    return acted


@njit(cache=True)
def position_step(p, v, force, p_d, c_force, c_damp, dt, lim, flags):
    """Position mode's commanded point (the paper's "w/o FC"), in place: it goes to ``p_d`` (3,) m at once,
    i.e. at the velocity (p_d - p) / dt, under the SAME safety limits as the admittance law
    (:func:`apply_limits`: a real arm's protective limits apply whatever the controller is). Where no limit
    acts, p = p_d exactly (bit for bit: position mode is unchanged away from the limits); where one acts, p
    moves at the limited velocity (the force limit backs the command off along F_hat, so position mode's
    force settles at the limit as admittance mode's does). Returns False if the state is not finite."""
    vn = np.empty(3)
    for i in range(3):
        vn[i] = (p_d[i] - p[i]) / dt
    exact = apply_limits(p, vn, force, p_d, c_force, c_damp, dt, lim, flags) == 0
    ok = True
    for i in range(3):
        v[i] = vn[i]
        p[i] = p_d[i] if exact else p[i] + vn[i] * dt
        if not np.isfinite(p[i]) or not np.isfinite(v[i]):
            ok = False
    return ok


# the rows of the packed ``law`` array of :func:`substep`
LAW_FORCE, LAW_DAMP, LAW_STIFF, LAW_LIMITS = 0, 1, 2, 3


def pack_law(mass, damping, stiffness, dt: float, max_deviation, max_speed, force_limit) -> np.ndarray:
    """(4, 3): rows :func:`coefficients` (dt/M, dt B/M, dt K/M) and :func:`limits`, for :func:`substep`
    (one array instead of four: every array argument of a compiled call costs ~0.15 us of dispatch)."""
    return np.stack([*coefficients(mass, damping, stiffness, dt), limits(max_deviation, max_speed, force_limit)])


@njit(cache=True)
def substep(k, admit, p, v, force, force_d, p_d, v_d, law, dt, flags, tr_force, tr_cmd):
    """Substep ``k`` of one policy step of the executor: record the measured force ``force[:3]`` (N, world)
    in ``tr_force[k]``, then write the point the arm is to track to ``tr_cmd[k]``: with ``admit`` the new
    compliant point of :func:`step` (state (p, v) advanced in place; ``p_d``, ``force_d`` (n, 3) per substep,
    ``v_d`` (3,) the segment slope, ``a_d`` = 0 as the interpolation's), else position mode's point of
    :func:`position_step` (``p_d[k]`` wherever no safety limit acts). Both modes count the same limits in
    ``flags``. Returns False if the state became non-finite."""
    for i in range(3):
        tr_force[k, i] = force[i]
    if not admit:
        ok = position_step(p, v, force, p_d[k], law[LAW_FORCE], law[LAW_DAMP], dt, law[LAW_LIMITS], flags)
        for i in range(3):
            tr_cmd[k, i] = p[i]
        return ok
    ok = step(p, v, force, force_d[k], p_d[k], v_d, np.zeros(3), law[LAW_FORCE], law[LAW_DAMP], law[LAW_STIFF],
              dt, law[LAW_LIMITS], flags)
    for i in range(3):
        tr_cmd[k, i] = p[i]
    return ok


# ---- the interpolation of one segment (twin of control.interpolate for N = 2 knots) -----------------------

@njit(cache=True)
def segment(knot0, knot1, t, t_end, pos_sl, rot_sl, fing_sl, force_sl, out_pos, out_vel, out_quat, out_fingers,
            out_force):
    """Desired values at query times ``t`` (n,) s in [0, t_end] between two action points (28,) reached at 0
    and ``t_end``: interp1d of position (m), fingers (rad) and force (N), shortest-arc Slerp of the rotation6d
    (quaternions (n, 4), w x y z, canonical), and the desired velocity ``out_vel`` (3,) m/s = the segment's
    slope (the desired acceleration is zero). ``*_sl``: (start, stop) of each block in the action layout."""
    inv = 1.0 / t_end
    # the knots' rotations, normalised once more as ``Chunk`` does
    q0 = gnp.quat_normalize(gnp.rotation6d_to_quat(knot0[rot_sl[0]:rot_sl[1]]))
    q1 = gnp.quat_normalize(gnp.rotation6d_to_quat(knot1[rot_sl[0]:rot_sl[1]]))
    c = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if c < 0.0:  # the other hemisphere: the same rotation by the short way
        q1 = -q1
        c = -c
    perp = q1 - c * q0
    pn = np.sqrt(max(perp[0] * perp[0] + perp[1] * perp[1] + perp[2] * perp[2] + perp[3] * perp[3], TINY))
    half_rate = np.arctan2(pn, c) * inv     # rad/s of the half angle
    side = perp / pn
    for i in range(3):
        out_vel[i] = (knot1[pos_sl[0] + i] - knot0[pos_sl[0] + i]) * inv
    for k in range(t.shape[0]):
        w0 = min(max(1.0 - t[k] * inv, 0.0), 1.0)  # hat-function weights of the two knots
        w1 = min(max(min((t[k] - t_end) * inv, 0.0) + 1.0, 0.0), 1.0)
        for i in range(3):
            out_pos[k, i] = w0 * knot0[pos_sl[0] + i] + w1 * knot1[pos_sl[0] + i]
            out_force[k, i] = w0 * knot0[force_sl[0] + i] + w1 * knot1[force_sl[0] + i]
        for i in range(fing_sl[1] - fing_sl[0]):
            out_fingers[k, i] = w0 * knot0[fing_sl[0] + i] + w1 * knot1[fing_sl[0] + i]
        h = half_rate * t[k]
        ch, sh = np.cos(h), np.sin(h)
        out_quat[k] = gnp.quat_canonicalize(q0 * ch + side * sh)

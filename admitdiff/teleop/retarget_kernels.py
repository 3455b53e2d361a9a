"""Compiled (numba) kernels of the retargeting solve: tree forward kinematics, the keypoint-vector residual
and its Jacobian, and the bound-constrained Levenberg-Marquardt loop of :class:`VectorRetargeter`.

Why compiled: one LM iteration on the 16-joint LEAP hand is ~10 k flops, but ~80 array operations; at batch 1
torch spends ~5-10 us and numpy ~1-2 us dispatching each, so a frame cost milliseconds of overhead for
microseconds of arithmetic. The geometry is the pytorch-kinematics chain's (:class:`~admitdiff.teleop.treefk.
TreeFK` reads it and checks itself against pytorch-kinematics), so the kinematics are unchanged; the LM steps
are the same as the batched torch solver they replace (see :func:`lm_solve`). Frames: the chain's root
frame (the LEAP palm). Units: m, rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["lm_solve", "vector_residual"]


@njit(cache=True)
def _fk(q, R0, t0, parent, frame_dof, axis, R, t):
    """Poses of every frame (topological order: parents first) into R (F, 3, 3), t (F, 3)."""
    Rl = np.empty((3, 3))
    for f in range(R0.shape[0]):
        d = frame_dof[f]
        if d >= 0:   # Rodrigues about the unit axis, then the static offset: Rl = R0 Rj
            c, s = math.cos(q[d]), math.sin(q[d])
            x, y, z = axis[f, 0], axis[f, 1], axis[f, 2]
            C = 1.0 - c
            Rj = ((c + x * x * C, x * y * C - z * s, x * z * C + y * s),
                  (y * x * C + z * s, c + y * y * C, y * z * C - x * s),
                  (z * x * C - y * s, z * y * C + x * s, c + z * z * C))
            for i in range(3):
                for j in range(3):
                    Rl[i, j] = R0[f, i, 0] * Rj[0][j] + R0[f, i, 1] * Rj[1][j] + R0[f, i, 2] * Rj[2][j]
        else:
            Rl[:, :] = R0[f]
        p = parent[f]
        if p < 0:
            R[f] = Rl
            t[f] = t0[f]
        else:
            for i in range(3):
                t[f, i] = t[p, i] + R[p, i, 0] * t0[f, 0] + R[p, i, 1] * t0[f, 1] + R[p, i, 2] * t0[f, 2]
                for j in range(3):
                    R[f, i, j] = R[p, i, 0] * Rl[0, j] + R[p, i, 1] * Rl[1, j] + R[p, i, 2] * Rl[2, j]


@njit(cache=True)
def vector_residual(q, target, geo, va, vb, mask, r, J, R, t):
    """r (3N,) = f_v(q) - target_v and J (3N, n) = d r / d q, f_v = p[vb[v]] - p[va[v]] (va, vb: frames).

    ``geo`` = (R0, t0, parent, frame_dof, axis, dof_frame, dof_axis); ``mask`` (F, n) 1 where joint k moves
    frame f. Revolute Jacobian of a point: z_k x (p - o_k), z_k the joint axis and o_k its origin.
    """
    R0, t0, parent, frame_dof, axis, dof_frame, dof_axis = geo
    _fk(q, R0, t0, parent, frame_dof, axis, R, t)
    n = q.shape[0]
    for v in range(va.shape[0]):
        a, b = va[v], vb[v]
        for i in range(3):
            r[3 * v + i] = t[b, i] - t[a, i] - target[v, i]
        for k in range(n):
            ma, mb = mask[a, k], mask[b, k]
            if ma == 0.0 and mb == 0.0:
                J[3 * v, k] = 0.0
                J[3 * v + 1, k] = 0.0
                J[3 * v + 2, k] = 0.0
                continue
            fk = dof_frame[k]
            zx = R[fk, 0, 0] * dof_axis[k, 0] + R[fk, 0, 1] * dof_axis[k, 1] + R[fk, 0, 2] * dof_axis[k, 2]
            zy = R[fk, 1, 0] * dof_axis[k, 0] + R[fk, 1, 1] * dof_axis[k, 1] + R[fk, 1, 2] * dof_axis[k, 2]
            zz = R[fk, 2, 0] * dof_axis[k, 0] + R[fk, 2, 1] * dof_axis[k, 1] + R[fk, 2, 2] * dof_axis[k, 2]
            # d(p_b - p_a)/dq_k = mb z x (p_b - o) - ma z x (p_a - o), o the joint's origin
            dx = mb * (t[b, 0] - t[fk, 0]) - ma * (t[a, 0] - t[fk, 0])
            dy = mb * (t[b, 1] - t[fk, 1]) - ma * (t[a, 1] - t[fk, 1])
            dz = mb * (t[b, 2] - t[fk, 2]) - ma * (t[a, 2] - t[fk, 2])
            J[3 * v, k] = zy * dz - zz * dy
            J[3 * v + 1, k] = zz * dx - zx * dz
            J[3 * v + 2, k] = zx * dy - zy * dx


@njit(cache=True)
def _chol_solve(A, b, x):
    """Solve A x = b for a symmetric positive definite A (n, n), in place on A (Cholesky, lower)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        d = math.sqrt(max(s, 1e-300))
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


@njit(cache=True)
def _wcost(r, w):
    c = 0.0
    for i in range(r.shape[0]):
        c += w[i] * r[i] * r[i]
    return c


@njit(cache=True)
def _lm_step(J, r, w, q, q_prev, lo, hi, beta, lam, g, A, free, step):
    """The damped Gauss-Newton step into ``step`` (q_new = q - step): g = J^T W r + beta (q - q_prev),
    H = J^T W J + beta I; joints at a bound whose gradient pushes outward are frozen (their rows and
    columns replaced by the identity, their gradient zeroed), lam added to the free diagonal."""
    n, m = q.shape[0], w.shape[0]
    for k in range(n):
        s = beta * (q[k] - q_prev[k])
        for i in range(m):
            s += J[i, k] * w[i] * r[i]
        g[k] = s
        free[k] = not ((q[k] <= lo[k] + 1e-9 and s > 0.0) or (q[k] >= hi[k] - 1e-9 and s < 0.0))
    for k in range(n):
        for l in range(k, n):
            if free[k] and free[l]:
                s = 0.0
                for i in range(m):
                    s += J[i, k] * w[i] * J[i, l]
                if k == l:
                    s += beta + lam
            else:
                s = 1.0 if k == l else 0.0
            A[k, l] = s
            A[l, k] = s
    for k in range(n):
        g[k] = g[k] if free[k] else 0.0
    _chol_solve(A, g, step)


@njit(cache=True)
def _lm_row(target, q_prev, q, geo, va, vb, mask, w, lo, hi, beta, damping, xtol, max_iters):
    """One row of :func:`lm_solve`: q (n,) in/out; returns (iterations, mean vector error m, data cost
    sum_i w_i r_i^2 m^2)."""
    n, m = q.shape[0], w.shape[0]
    F = geo[0].shape[0]
    R, t = np.empty((F, 3, 3)), np.empty((F, 3))
    r, J = np.empty(m), np.empty((m, n))
    r2, J2 = np.empty(m), np.empty((m, n))
    g, A, step, qn = np.empty(n), np.empty((n, n)), np.empty(n), np.empty(n)
    free = np.empty(n, dtype=np.bool_)
    vector_residual(q, target, geo, va, vb, mask, r, J, R, t)
    cost, lam, it = _wcost(r, w), damping, 0
    for it in range(1, max_iters + 1):
        _lm_step(J, r, w, q, q_prev, lo, hi, beta, lam, g, A, free, step)
        moved = 0.0
        for k in range(n):
            qn[k] = min(max(q[k] - step[k], lo[k]), hi[k])
            moved = max(moved, abs(qn[k] - q[k]))
        vector_residual(qn, target, geo, va, vb, mask, r2, J2, R, t)
        c_new = _wcost(r2, w)
        d_new, d_old = 0.0, 0.0
        for k in range(n):
            d_new += (qn[k] - q_prev[k]) ** 2
            d_old += (q[k] - q_prev[k]) ** 2
        if c_new + beta * d_new < cost + beta * d_old:    # accept: LM damping down
            q[:] = qn
            r[:] = r2
            J[:, :] = J2
            cost = c_new
            lam = max(lam * 0.3, 1e-12)
        else:
            lam = min(lam * 10.0, 1e6)
        if moved < xtol:
            break
    err = 0.0
    N = m // 3
    for v in range(N):
        err += math.sqrt(r[3 * v] ** 2 + r[3 * v + 1] ** 2 + r[3 * v + 2] ** 2)
    return it, err / N, cost


@njit(cache=True)
def lm_solve(targets, q_prev, q0, valid, geo, va, vb, mask, w, lo, hi, beta, damping, xtol, max_iters, q_out, err):
    """Minimise sum_i w_i ||f_i(q) - t_i||^2 + beta ||q - q_prev||^2, lo <= q <= hi, per row from q0.

    targets (B, N, 3) m, q_prev / q0 (B, n) rad, valid (B,) bool; writes q_out (B, n) and err (B,) (mean
    vector error, m; NaN and q_prev where not valid). Projected Levenberg-Marquardt: joints at a bound whose
    gradient pushes outward are frozen for the step, the step is clamped into the box and accepted only if
    the cost decreases (damping x0.3 on success, x10 on failure); a row stops when its proposed step moves
    no joint by ``xtol`` rad or after ``max_iters``. Returns the most iterations any row used.
    """
    most = 0
    for b in range(targets.shape[0]):
        if not valid[b]:
            q_out[b] = q_prev[b]
            err[b] = np.nan
            continue
        q = q0[b].copy()
        it, e, _ = _lm_row(targets[b], q_prev[b], q, geo, va, vb, mask, w, lo, hi, beta, damping, xtol, max_iters)
        q_out[b] = q
        err[b] = e
        most = max(most, it)
    return most


@njit(cache=True)
def human_vectors(lm, la, lb, needed, frame, estimate, R_ph, v, ok):
    """Keypoint vectors of landmarks lm (B, 21, 3) m into v (B, N, 3), palm axes; ok (B,) validity.

    v_i = R_ph R^T (lm[lb_i] - lm[la_i]) with R (3, 3) the hand frame (columns x, y, z in the landmark
    frame) estimated from landmarks ``frame`` = (wrist, index MCP, middle MCP, pinky MCP) when ``estimate``,
    else the identity: x = normalize(middle MCP - wrist), z = normalize(x cross (index MCP - pinky MCP)),
    y = z cross x. A row is not ok (v NaN) if a ``needed`` landmark is not finite or the frame degenerates.
    """
    R = np.empty((3, 3))
    M = np.empty((3, 3))
    for b in range(lm.shape[0]):
        good = True
        for k in needed:
            for i in range(3):
                if not math.isfinite(lm[b, k, i]):
                    good = False
        R[:, :] = 0.0
        R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        if good and estimate:
            w, i5, m9, p17 = frame[0], frame[1], frame[2], frame[3]
            x0, x1, x2 = lm[b, m9, 0] - lm[b, w, 0], lm[b, m9, 1] - lm[b, w, 1], lm[b, m9, 2] - lm[b, w, 2]
            a0, a1, a2 = lm[b, i5, 0] - lm[b, p17, 0], lm[b, i5, 1] - lm[b, p17, 1], lm[b, i5, 2] - lm[b, p17, 2]
            z0, z1, z2 = x1 * a2 - x2 * a1, x2 * a0 - x0 * a2, x0 * a1 - x1 * a0
            nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            nz = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
            if nx > 1e-6 and nz > 1e-9:
                x0, x1, x2, z0, z1, z2 = x0 / nx, x1 / nx, x2 / nx, z0 / nz, z1 / nz, z2 / nz
                R[0, 0], R[1, 0], R[2, 0] = x0, x1, x2
                R[0, 1], R[1, 1], R[2, 1] = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
                R[0, 2], R[1, 2], R[2, 2] = z0, z1, z2
            else:
                good = False
        ok[b] = good
        for i in range(3):          # M = R_ph R^T: landmark frame -> palm axes
            for j in range(3):
                M[i, j] = R_ph[i, 0] * R[j, 0] + R_ph[i, 1] * R[j, 1] + R_ph[i, 2] * R[j, 2]
        for n in range(la.shape[0]):
            d0 = lm[b, lb[n], 0] - lm[b, la[n], 0]
            d1 = lm[b, lb[n], 1] - lm[b, la[n], 1]
            d2 = lm[b, lb[n], 2] - lm[b, la[n], 2]
            for i in range(3):
                v[b, n, i] = (M[i, 0] * d0 + M[i, 1] * d1 + M[i, 2] * d2) if good else np.nan


@njit(cache=True)
def _multistart(target, q_hold, seeds, geo, va, vb, mask, w, lo, hi, damping, xtol, iters, q_best):
    """Solve from q_hold and every seed without the beta term; the lowest data cost wins -> q_best.
    Returns (mean vector error m, most iterations of a start, iterations of all starts)."""
    best, e_best, most, total = np.inf, np.nan, 0, 0
    q = np.empty(q_hold.shape[0])
    for s in range(seeds.shape[0] + 1):
        q[:] = q_hold if s == 0 else seeds[s - 1]
        it, e, c = _lm_row(target, q, q, geo, va, vb, mask, w, lo, hi, 0.0, damping, xtol, iters)
        most = max(most, it)
        total += it
        if c < best:
            best, e_best = c, e
            q_best[:] = q
    return e_best, most, total


@njit(cache=True)
def stream_step(targets, ok, q_state, cold, lost, since, err_ref, seeds, geo, va, vb, mask, w, lo, hi,
                beta, damping, xtol, max_iters, cold_iters, escape, escape_error, escape_jump, escape_every,
                escape_gain, ref_rate, err, stats):
    """One streaming frame of :class:`VectorRetargeter` for every row, state updated in place.

    targets (B, N, 3) m (alpha v, palm frame), ok (B,) tracked; state per row: q_state (B, n) the last
    solution (also q_{t-1}), cold / lost / since (frames since the last restart attempt) / err_ref (recent
    mean vector error, m). A lost row holds q and turns cold; a cold row is solved by :func:`_multistart`
    (held q + seeds, no beta); a warm row by LM from q_{t-1}, then, if ``escape`` and its error jumped
    (> escape_error and > escape_jump * err_ref, and since >= escape_every), by a multi-start restart that
    replaces it only if its error is below escape_gain times the warm one. err (B,) gets the mean vector
    error (NaN when lost); stats (4,): [0] = most iterations of a row's main solve, [1] += restarts tried,
    [2] += restarts accepted, [3] += all LM iterations run (the frame's work, restarts included).
    """
    n = q_state.shape[1]
    q_new = np.empty(n)
    q_esc = np.empty(n)
    for b in range(targets.shape[0]):
        if not ok[b]:
            cold[b] = True
            lost[b] += 1
            err[b] = np.nan
            continue
        lost[b] = 0
        if cold[b]:
            e, it, tot = _multistart(targets[b], q_state[b], seeds, geo, va, vb, mask, w, lo, hi, damping, xtol,
                                     cold_iters, q_new)
            stats[3] += tot
            err_ref[b] = e
            cold[b] = False
        else:
            q_new[:] = q_state[b]
            it, e, _ = _lm_row(targets[b], q_state[b], q_new, geo, va, vb, mask, w, lo, hi, beta, damping, xtol,
                               max_iters)
            stats[3] += it
            since[b] += 1
            if escape and e > escape_error and e > escape_jump * err_ref[b] and since[b] >= escape_every:
                ee, _, tot = _multistart(targets[b], q_new, seeds, geo, va, vb, mask, w, lo, hi, damping, xtol,
                                         cold_iters, q_esc)
                stats[1] += 1
                stats[3] += tot
                since[b] = 0
                if ee < escape_gain * e:
                    q_new[:] = q_esc
                    e = ee
                    stats[2] += 1
            err_ref[b] += ref_rate * (e - err_ref[b])
        stats[0] = max(stats[0], it)
        q_state[b] = q_new
        err[b] = e


@njit(cache=True)
def multistart_solve(targets, q_hold, seeds, geo, va, vb, mask, w, lo, hi, damping, xtol, iters, q_out, err):
    """:func:`_multistart` for every row: targets (B, N, 3), q_hold (B, n) -> q_out, err (B,) m; returns
    the most iterations a start used."""
    most = 0
    for b in range(targets.shape[0]):
        e, it, _ = _multistart(targets[b], q_hold[b], seeds, geo, va, vb, mask, w, lo, hi, damping, xtol, iters,
                               q_out[b])
        err[b] = e
        most = max(most, it)
    return most

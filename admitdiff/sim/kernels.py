"""Compiled (numba) kernels of the 500 Hz arm loop: forward kinematics + Jacobian of the UR5e chain to the
F/T site, one damped-least-squares IK step, and the payload feed-forward.

Why: the control loop runs once per physics step. Written in numpy it costs ~3x a bare ``mj_step`` (the
per-call overhead of tiny numpy ops dominates); compiled it costs a few microseconds. The chain is read
from the compiled MjModel (body offsets, hinge axes), so it is the same kinematics MuJoCo uses;
``tests/test_kernels.py`` checks position, rotation and Jacobian against ``mj_kinematics``/``mj_jacSite``.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import cfunc, njit, types

from admitdiff import geometry_np as gnp
from admitdiff.control import admittance_numba as anb


@dataclass(frozen=True)
class ArmChain:
    """The serial chain from the world to a site: per body its fixed offset and at most one hinge."""

    body_pos: np.ndarray    # (n, 3) m, body origin in the parent frame
    body_R: np.ndarray      # (n, 3, 3) body orientation in the parent frame
    joint: np.ndarray       # (n,) int, index into q of the body's hinge, -1 for a fixed body
    axis: np.ndarray        # (n, 3) hinge axis in the body frame
    site_pos: np.ndarray    # (3,) site position in the last body's frame
    site_R: np.ndarray      # (3, 3)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, site: int, joints: np.ndarray) -> "ArmChain":
        """``joints``: the model joint ids whose values make up q, in q order."""
        chain = []
        b = int(model.site_bodyid[site])
        while b != 0:
            chain.append(b)
            b = int(model.body_parentid[b])
        chain.reverse()
        qidx = {int(j): i for i, j in enumerate(joints)}
        n = len(chain)
        pos, R, jidx, axis = np.zeros((n, 3)), np.zeros((n, 3, 3)), -np.ones(n, np.int64), np.zeros((n, 3))
        for i, b in enumerate(chain):
            pos[i] = model.body_pos[b]
            m9 = np.zeros(9)
            mujoco.mju_quat2Mat(m9, model.body_quat[b])
            R[i] = m9.reshape(3, 3)
            nj = int(model.body_jntnum[b])
            if nj > 1:
                raise ValueError(f"body {b} has {nj} joints; the arm chain supports one hinge per body")
            if nj == 1:
                j = int(model.body_jntadr[b])
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or np.any(model.jnt_pos[j] != 0):
                    raise ValueError(f"joint {j} must be a hinge through its body origin")
                if j not in qidx:
                    raise ValueError(f"joint {j} on the chain is not among the controlled joints")
                jidx[i] = qidx[j]
                axis[i] = model.jnt_axis[j]
        m9 = np.zeros(9)
        mujoco.mju_quat2Mat(m9, model.site_quat[site])
        return cls(pos, R, jidx, axis, model.site_pos[site].copy(), m9.reshape(3, 3))


@njit(cache=True)
def _axis_rot(axis, angle, out):
    x, y, z = axis[0], axis[1], axis[2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    out[0, 0] = t * x * x + c
    out[0, 1] = t * x * y - s * z
    out[0, 2] = t * x * z + s * y
    out[1, 0] = t * x * y + s * z
    out[1, 1] = t * y * y + c
    out[1, 2] = t * y * z - s * x
    out[2, 0] = t * x * z - s * y
    out[2, 1] = t * y * z + s * x
    out[2, 2] = t * z * z + c


@njit(cache=True)
def _mat3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def fk_jac(q, body_pos, body_R, joint, axis, site_pos, site_R, out_pos, out_R, out_J):
    """Site position (3,), rotation (3, 3) and geometric Jacobian (6, nq) [linear; angular], world frame.

    Written with explicit 3x3 loops: numba's ``@`` on tiny arrays goes through BLAS and costs ~1 µs a call.
    """
    Rw = np.eye(3)
    tmp = np.zeros((3, 3))
    Rj = np.zeros((3, 3))
    pw = np.zeros(3)
    n = body_pos.shape[0]
    nq = q.shape[0]
    zs = np.zeros((nq, 3))
    ps = np.zeros((nq, 3))
    for i in range(n):
        for r in range(3):
            pw[r] += Rw[r, 0] * body_pos[i, 0] + Rw[r, 1] * body_pos[i, 1] + Rw[r, 2] * body_pos[i, 2]
        _mat3(Rw, body_R[i], tmp)
        Rw[:, :] = tmp
        j = joint[i]
        if j >= 0:
            for r in range(3):
                zs[j, r] = Rw[r, 0] * axis[i, 0] + Rw[r, 1] * axis[i, 1] + Rw[r, 2] * axis[i, 2]
                ps[j, r] = pw[r]
            _axis_rot(axis[i], q[j], Rj)
            _mat3(Rw, Rj, tmp)
            Rw[:, :] = tmp
    for r in range(3):
        out_pos[r] = pw[r] + Rw[r, 0] * site_pos[0] + Rw[r, 1] * site_pos[1] + Rw[r, 2] * site_pos[2]
    _mat3(Rw, site_R, out_R)
    for j in range(nq):
        z0, z1, z2 = zs[j, 0], zs[j, 1], zs[j, 2]
        d0, d1, d2 = out_pos[0] - ps[j, 0], out_pos[1] - ps[j, 1], out_pos[2] - ps[j, 2]
        out_J[0, j] = z1 * d2 - z2 * d1
        out_J[1, j] = z2 * d0 - z0 * d2
        out_J[2, j] = z0 * d1 - z1 * d0
        out_J[3, j] = z0
        out_J[4, j] = z1
        out_J[5, j] = z2


@njit(cache=True)
def _chol_solve6(A, b, out):
    """Solve A x = b for a symmetric positive definite 6x6 A (Cholesky, in place on A)."""
    n = 6
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        A[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= A[i, k] * out[k]
        out[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = out[i]
        for k in range(i + 1, n):
            s -= A[k, i] * out[k]
        out[i] = s / A[i, i]


@njit(cache=True)
def rot_err(R_des, R, out):
    """Rotation vector (rad, world frame) of R_des Rᵀ: the rotation that takes R onto R_des."""
    M = np.empty((3, 3))  # R_des Rᵀ by explicit loops: numba's ``@`` on 3x3 goes through BLAS (~1 µs a call)
    for i in range(3):
        for j in range(3):
            M[i, j] = R_des[i, 0] * R[j, 0] + R_des[i, 1] * R[j, 1] + R_des[i, 2] * R[j, 2]
    c = min(max(0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0), -1.0), 1.0)
    th = np.arccos(c)
    vx = 0.5 * (M[2, 1] - M[1, 2])
    vy = 0.5 * (M[0, 2] - M[2, 0])
    vz = 0.5 * (M[1, 0] - M[0, 1])
    if th < 1e-6:
        out[0], out[1], out[2] = vx, vy, vz
    elif th < np.pi - 1e-4:
        f = th / np.sin(th)
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
    else:  # near pi: the axis from the symmetric part, its sign from the skew part
        k = 0
        if M[1, 1] > M[k, k]:
            k = 1
        if M[2, 2] > M[k, k]:
            k = 2
        a = np.zeros(3)
        a[k] = np.sqrt(max(0.0, 0.5 * (M[k, k] + 1.0)))
        for j in range(3):
            if j != k:
                a[j] = (M[k, j] + M[j, k]) / (4.0 * a[k])
        v = np.array([vx, vy, vz])
        if a[0] * v[0] + a[1] * v[1] + a[2] * v[2] < 0:
            a = -a
        out[0], out[1], out[2] = th * a[0], th * a[1], th * a[2]


@njit(cache=True)
def ik_step(q, target_pos, target_R, body_pos, body_R, joint, axis, site_pos, site_R,
            rot_weight, damping, q_lo, q_hi, weight, lever, tau_ff):
    """One DLS step from q toward (target_pos, target_R); returns the new q (clamped to the joint range).

    Orientation error: the rotation vector of R_des Rᵀ (world frame, exact at any angle). Also writes the payload feed-forward torques
    ``tau_ff = −Jᵀ [weight; lever × weight]`` that hold the sensed subtree's weight (N, m, world frame).
    """
    nq = q.shape[0]
    pos = np.zeros(3)
    R = np.zeros((3, 3))
    J = np.zeros((6, nq))
    fk_jac(q, body_pos, body_R, joint, axis, site_pos, site_R, pos, R, J)
    e = np.zeros(6)
    for k in range(3):
        e[k] = target_pos[k] - pos[k]
    rot_err(target_R, R, e[3:])
    for k in range(3, 6):
        e[k] *= rot_weight
    tq0 = lever[1] * weight[2] - lever[2] * weight[1]
    tq1 = lever[2] * weight[0] - lever[0] * weight[2]
    tq2 = lever[0] * weight[1] - lever[1] * weight[0]
    for j in range(nq):
        tau_ff[j] = -(J[0, j] * weight[0] + J[1, j] * weight[1] + J[2, j] * weight[2]
                      + J[3, j] * tq0 + J[4, j] * tq1 + J[5, j] * tq2)
    for k in range(3, 6):
        for j in range(nq):
            J[k, j] *= rot_weight
    A = np.zeros((6, 6))
    for a in range(6):
        for b in range(a + 1):
            s = 0.0
            for j in range(nq):
                s += J[a, j] * J[b, j]
            A[a, b] = s
            A[b, a] = s
        A[a, a] += damping * damping
    y = np.zeros(6)
    _chol_solve6(A, e, y)
    out = np.empty(nq)
    for j in range(nq):
        dq = 0.0
        for k in range(6):
            dq += J[k, j] * y[k]
        out[j] = min(max(q[j] + dq, q_lo[j]), q_hi[j])
    return out


@njit(cache=True)
def wrench_update(sensordata, f0, t0, site_R9, site_pos, com, weight, alpha, filt, raw):
    """F/T reading in the keys.py convention (BY the environment ON the hand, world frame, weight removed),
    written to ``raw`` (6,), and the first-order low-pass ``filt += alpha (raw - filt)`` (alpha = 1: none).

    Statics of the sensed subtree: the sensor reports the wrench its parent applies to hold it,
    f_sensor = −F_env − weight, in the site frame; torque about the site, lever = com − site."""
    for i in range(3):
        fw = 0.0
        tw = 0.0
        for j in range(3):
            fw += site_R9[3 * i + j] * sensordata[f0 + j]
            tw += site_R9[3 * i + j] * sensordata[t0 + j]
        raw[i] = -fw - weight[i]
        raw[3 + i] = -tw
    lx = com[0] - site_pos[0]
    ly = com[1] - site_pos[1]
    lz = com[2] - site_pos[2]
    raw[3] -= ly * weight[2] - lz * weight[1]
    raw[4] -= lz * weight[0] - lx * weight[2]
    raw[5] -= lx * weight[1] - ly * weight[0]
    for i in range(6):
        filt[i] += alpha * (raw[i] - filt[i])


@njit(cache=True)
def clamp_box(x, lo, hi):
    """Clamp (3,) in place to [lo, hi]; True if anything was clamped."""
    hit = False
    for i in range(3):
        if x[i] < lo[i]:
            x[i] = lo[i]
            hit = True
        elif x[i] > hi[i]:
            x[i] = hi[i]
            hit = True
    return hit


@njit(cache=True)
def limit_pose(cmd_pos, cmd_R, target_pos, target_R, max_step, max_ang_step):
    """Move the commanded pose (in place) toward the target by at most ``max_step`` m and ``max_ang_step``
    rad: the Cartesian speed limits of the robot layer, applied once per control step."""
    d0, d1, d2 = target_pos[0] - cmd_pos[0], target_pos[1] - cmd_pos[1], target_pos[2] - cmd_pos[2]
    n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if n <= max_step:
        cmd_pos[0], cmd_pos[1], cmd_pos[2] = target_pos[0], target_pos[1], target_pos[2]
    else:
        f = max_step / n
        cmd_pos[0] += d0 * f
        cmd_pos[1] += d1 * f
        cmd_pos[2] += d2 * f
    e = np.zeros(3)
    rot_err(target_R, cmd_R, e)
    ang = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    if ang <= max_ang_step:
        cmd_R[:, :] = target_R
    else:
        Rs = np.zeros((3, 3))
        _axis_rot(e / ang, max_ang_step, Rs)
        tmp = np.zeros((3, 3))
        _mat3(Rs, cmd_R, tmp)
        cmd_R[:, :] = tmp


# ---- the robot's command and control state in ONE float64 array -------------------------------------------
# Every array argument of a compiled call costs ~0.2-0.3 µs of dispatch (its type is checked per call); the
# 500 Hz calls below take this one array instead of a dozen. ``CommandState`` gives Python its named views.
_LAYOUT = (("target_pos", 3), ("target_quat", 4), ("target_R9", 9), ("finger_target", 16),  # the command
           ("lo", 3), ("hi", 3), ("finger_lo", 16), ("finger_hi", 16),                       # its limits
           ("cmd_pos", 3), ("cmd_R9", 9), ("q_cmd", 6), ("tau_ff", 6),                       # control state
           ("gains", 4), ("q_lo", 6), ("q_hi", 6), ("weight", 3))                            # control constants
_OFF = {}
_o = 0
for _name, _n in _LAYOUT:
    _OFF[_name] = (_o, _o + _n)
    _o += _n
STATE_SIZE = _o
# numba reads module-level ints as compile-time constants
TGT_POS, TGT_QUAT, TGT_R9, FINGERS = (_OFF[k][0] for k in ("target_pos", "target_quat", "target_R9", "finger_target"))
LO, HI, FINGER_LO, FINGER_HI = (_OFF[k][0] for k in ("lo", "hi", "finger_lo", "finger_hi"))
CMD_POS, CMD_R9, Q_CMD, TAU_FF = (_OFF[k][0] for k in ("cmd_pos", "cmd_R9", "q_cmd", "tau_ff"))
GAINS, Q_LO, Q_HI, WEIGHT = (_OFF[k][0] for k in ("gains", "q_lo", "q_hi", "weight"))
N_FINGERS, N_ARM = 16, 6


class CommandState:
    """The targets, limits and control state of one robot in one array ``buf`` (``_LAYOUT``), with a named
    view of each block (``target_pos``, ``target_quat``, ``target_R9``, ``finger_target``, ``lo``, ``hi``,
    ``finger_lo``, ``finger_hi``, ``cmd_pos``, ``cmd_R9``, ``q_cmd``, ``tau_ff``, ``gains`` = [max speed m/s,
    max angular speed rad/s, IK rotation weight m/rad, IK damping m], ``q_lo``, ``q_hi``, ``weight``)."""

    def __init__(self, lo, hi, finger_range):
        self.buf = np.zeros(STATE_SIZE)
        for name, (a, b) in _OFF.items():
            setattr(self, name, self.buf[a:b])
        self.lo[:], self.hi[:] = lo, hi
        fr = np.asarray(finger_range, float)
        self.finger_lo[:], self.finger_hi[:] = fr[:, 0], fr[:, 1]


def as_f64(*xs):
    """The arguments as float64 arrays; an ndarray of float64 passes as is (the per-step call costs nothing)."""
    return tuple(x if type(x) is np.ndarray and x.dtype == np.float64 else np.asarray(x, np.float64) for x in xs)


@njit(cache=True)
def set_command(pos, quat, fingers, st):
    """Store one command of the robot contract (``sim.contract``) in the state array ``st``: the EE target
    position (m, world) clamped to the workspace box [lo, hi], the unit target quaternion (w, x, y, z) and its
    matrix, the finger targets clamped to [finger_lo, finger_hi]. Returns -1 (nothing stored) for a non-finite
    input or a zero quaternion, else 1 if the workspace clamp acted, 0 if not."""
    n2 = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]
    if not (np.isfinite(n2) and n2 > 1e-12):
        return -1
    for i in range(3):
        if not np.isfinite(pos[i]):
            return -1
    for i in range(N_FINGERS):
        if not np.isfinite(fingers[i]):
            return -1
    n = np.sqrt(n2)
    for i in range(4):
        st[TGT_QUAT + i] = quat[i] / n
    st[TGT_R9:TGT_R9 + 9] = gnp.quat_to_matrix(st[TGT_QUAT:TGT_QUAT + 4]).ravel()
    hit = 0
    for i in range(3):
        x = pos[i]
        if x < st[LO + i]:
            x, hit = st[LO + i], 1
        elif x > st[HI + i]:
            x, hit = st[HI + i], 1
        st[TGT_POS + i] = x
    for i in range(N_FINGERS):
        st[FINGERS + i] = min(max(fingers[i], st[FINGER_LO + i]), st[FINGER_HI + i])
    return hit


@njit(cache=True)
def control_step(st, body_pos, body_R, joint, axis, site_pos, site_R, dt, iters, ee_pos, sub_com, qfrc_arm,
                 ctrl, act):
    """One 500 Hz update of the Cartesian layer on the state array ``st`` (``CommandState``), in one call:
    move the commanded pose toward the target within the speed limits, ``iters`` DLS IK steps from the
    previous joint command, the payload feed-forward on the arm dofs, and the arm and finger actuator targets.

    ``ee_pos``/``sub_com`` (3,) the site position and the sensed subtree's COM (m, world; views into MjData);
    ``qfrc_arm`` (6,) view of ``qfrc_applied`` on the arm dofs; ``ctrl`` MjData.ctrl; ``act`` (22,) the arm's
    6 then the fingers' 16 actuator ids.
    """
    cmd_pos, q_cmd, tau_ff = st[CMD_POS:CMD_POS + 3], st[Q_CMD:Q_CMD + N_ARM], st[TAU_FF:TAU_FF + N_ARM]
    cmd_R = st[CMD_R9:CMD_R9 + 9].reshape(3, 3)
    limit_pose(cmd_pos, cmd_R, st[TGT_POS:TGT_POS + 3], st[TGT_R9:TGT_R9 + 9].reshape(3, 3),
               st[GAINS] * dt, st[GAINS + 1] * dt)
    lever = np.empty(3)
    for i in range(3):
        lever[i] = sub_com[i] - ee_pos[i]   # site -> subtree COM, m
    for _ in range(iters):
        q_new = ik_step(q_cmd, cmd_pos, cmd_R, body_pos, body_R, joint, axis, site_pos, site_R, st[GAINS + 2],
                        st[GAINS + 3], st[Q_LO:Q_LO + N_ARM], st[Q_HI:Q_HI + N_ARM], st[WEIGHT:WEIGHT + 3],
                        lever, tau_ff)
        q_cmd[:] = q_new
        qfrc_arm[:] = tau_ff
    for j in range(N_ARM):
        ctrl[act[j]] = q_cmd[j]
    for j in range(N_FINGERS):
        ctrl[act[N_ARM + j]] = st[FINGERS + j]


# ---- one policy step in one compiled call (sim.contract.ExecutionSim.run_segment) -------------------------
# Between two mj_step calls the Python loop made ~8 calls (reading, law, command, control, filter, hook), each
# a numba dispatch that unboxes its arrays; together they cost as much as the physics. MuJoCo's C mj_step,
# called through ctypes from compiled code, gives the same state bit for bit as ``mujoco.mj_step``.

@functools.cache
def mj_step_c():
    """MuJoCo's C ``mj_step(const mjModel*, mjData*)`` as a ctypes function of two addresses
    (``MjModel._address``, ``MjData._address``): callable from compiled code. The library is the one the
    Python bindings loaded (the file next to ``mujoco/__init__.py``, whatever its version suffix)."""
    libs = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not libs:
        raise RuntimeError(f"no libmujoco.so* next to {mujoco.__file__}")
    f = ctypes.CDLL(libs[0]).mj_step
    f.argtypes, f.restype = [ctypes.c_size_t, ctypes.c_size_t], None
    return f


# A task's physics gate (``Task.physics_gate``): a C function over the task's state array and the MjData arrays
# a hook reads (qpos, sensordata, eq_active, xpos, xmat: pointer + size), run after every physics step; it
# does the hook's per-step arithmetic and returns 1 when the hook's Python part must run now. A C function (not
# a jitted one) because an address passed in keeps the compiled loop one cached specialization for every task.
GATE_SIG = types.int64(types.CPointer(types.float64), types.int64, types.CPointer(types.float64), types.int64,
                       types.CPointer(types.float64), types.int64, types.CPointer(types.uint8), types.int64,
                       types.CPointer(types.float64), types.CPointer(types.float64), types.int64)
_GATE_CTYPE = ctypes.CFUNCTYPE(ctypes.c_int64, *([ctypes.c_size_t] * 11))


def gate_function(c_func) -> ctypes._CFuncPtr:
    """The ctypes function of a ``numba.cfunc(GATE_SIG)`` (addresses as integers), for :func:`run_segment`."""
    return _GATE_CTYPE(c_func.address)


@cfunc(GATE_SIG, cache=True)
def no_gate(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    """The gate of a world without a per-step hook: never stops the loop."""
    return 0


@cfunc(GATE_SIG, cache=True)
def every_step_gate(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    """The gate of a hook with no compiled part: its Python part runs after every physics step."""
    return 1


@functools.cache
def gate_function_none():
    return gate_function(no_gate)


@functools.cache
def gate_function_every_step():
    return gate_function(every_step_gate)


# run_segment's return codes (besides the next substep)
SEG_DONE, SEG_GATE, SEG_NONFINITE, SEG_BAD_COMMAND = 0, 1, -1, -2


@njit(cache=True)
def run_segment(mj_step, m_addr, d_addr, gate, gate_st, mjv, k0, admit, law, law_dt, seg, traces, flags,
                ctl, ft, alpha):
    """Substeps ``k0``.. of one policy step (``sim.contract.ExecutionSim.run_segment``), each: the filtered
    force ``ft[7]`` (N, world) -> trace and admittance law (``control.admittance_numba.substep``, state
    ``seg[5]``, ``seg[6]`` = p, v in place) -> :func:`set_command` (workspace clamp; the trace's commanded point
    is the clamped target) -> :func:`control_step` -> C ``mj_step`` -> :func:`wrench_update` (alpha: the
    low-pass factor) -> the task's gate -> the EE position trace.

    ``seg`` = (p_d (n, 3), v_d (3,), quat (n, 4), fingers (n, 16), f_d (n, 3), p, v); ``traces`` = (force,
    pos_cmd, pos), each (n, 3); ``flags`` (4,) int64 += deviation, speed, force-limit and workspace counts;
    ``ctl`` / ``ft``: :func:`control_step`'s arguments (dt and iters included) and :func:`wrench_update`'s
    without alpha, as the robot bound them; ``mjv`` = (qpos, sensordata, eq_active (uint8 view), xpos, xmat).
    Returns (next substep, code): SEG_DONE after the last substep, SEG_GATE after a substep whose gate asked for
    the task's Python part, SEG_NONFINITE (the law's state became non-finite at substep ``next``, nothing
    commanded), SEG_BAD_COMMAND (the command refused)."""
    p_d, v_d, quat, fingers, f_d, p, v = seg
    tr_f, tr_cmd, tr_pos = traces
    st = ctl[0]
    qpos, sensordata, eq_active, xpos, xmat = mjv
    filt, ee_pos = ft[7], ctl[9]
    n = p_d.shape[0]
    for k in range(k0, n):
        if not anb.substep(k, admit, p, v, filt, f_d, p_d, v_d, law, law_dt, flags, tr_f, tr_cmd):
            return k, SEG_NONFINITE
        hit = set_command(tr_cmd[k], quat[k], fingers[k], st)
        if hit < 0:
            return k, SEG_BAD_COMMAND
        flags[3] += hit
        for i in range(3):
            tr_cmd[k, i] = st[TGT_POS + i]
        control_step(*ctl)
        mj_step(m_addr, d_addr)
        wrench_update(ft[0], ft[1], ft[2], ft[3], ft[4], ft[5], ft[6], alpha, ft[7], ft[8])
        fire = gate(gate_st.ctypes.data, gate_st.size, qpos.ctypes.data, qpos.size, sensordata.ctypes.data,
                    sensordata.size, eq_active.ctypes.data, eq_active.size, xpos.ctypes.data, xmat.ctypes.data,
                    xpos.shape[0])
        for i in range(3):
            tr_pos[k, i] = ee_pos[i]
        if fire:
            return k + 1, SEG_GATE
    return n, SEG_DONE

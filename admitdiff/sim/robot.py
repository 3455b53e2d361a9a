"""The simulated robot: Cartesian control of the UR5e through damped-least-squares IK, LEAP finger
targets, and the wrist F/T reading (gravity-compensated, optionally low-pass filtered).

Control at every 500 Hz physics step (``Robot.control_step``)::

    EE target (pos m, quat wxyz, world)  ──speed limit──►  x_cmd  ──DLS IK on a kinematic copy──►  q_cmd
    q_cmd ──► UR5e position actuators          finger targets (rad) ──► LEAP position actuators

The IK runs on a private kinematic ``MjData`` seeded with the previous joint COMMAND (not the
measured joints), so a blocked arm does not wind up its command: like a real position-controlled
arm, contact force then equals the arm's servo stiffness times the blocked distance. This is the
behaviour the admittance controller exists to soften.

F/T reading. MuJoCo's ``force``/``torque`` sensors on ``ft_site`` report the interaction wrench of
the subtree below the sensor (sensor body + hand + anything it holds), expressed in the site frame.
We convert it to the convention of ``admitdiff.keys`` (the wrench exerted BY the environment ON the
hand) and remove the static weight of the sensed subtree, using its current centre of mass:

    F_env = R_site · f_sensor − m_sub · g          (world frame, g = (0, 0, −9.81) m/s²)

so the reading at rest is ≈ 0 and pressing the palm down on a table gives F_z > 0. Inertial forces
from accelerating the hand are not compensated (a real sensor does not either); they stay small at
the speeds used here.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from admitdiff import keys


class UnreachableTargetError(ValueError):
    """An EE target the arm cannot reach (names the target, the residual and the limit)."""


class TargetError(ValueError):
    """A malformed target: NaN, wrong shape, outside the workspace."""


@dataclass
class RobotConfig:
    """Limits and gains of the Cartesian layer. Units: m, rad, s."""

    workspace_low: tuple[float, float, float] = (-0.1, -0.6, 0.005)   # m, world box for the EE site
    workspace_high: tuple[float, float, float] = (0.95, 0.6, 0.8)
    max_speed: float = 0.5          # m/s, commanded EE translation speed
    max_ang_speed: float = 3.0      # rad/s, commanded EE rotation speed
    ik_damping: float = 1e-3        # DLS damping lambda (m)
    ik_iters_per_step: int = 1      # DLS iterations per control step (targets move little per step)
    ik_rot_weight: float = 0.3      # m/rad, weighs orientation error against position error
    ft_cutoff_hz: float | None = 20.0  # first-order low-pass on the F/T reading; None = raw
    reach_tol_pos: float = 2e-3     # m, solve_ik success threshold
    reach_tol_rot: float = np.deg2rad(1.0)  # rad

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_low), np.asarray(self.workspace_high)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"RobotConfig.workspace_low must be < workspace_high per axis, got {lo} and {hi}")
        for name in ("max_speed", "max_ang_speed", "ik_damping"):
            if getattr(self, name) <= 0:
                raise ValueError(f"RobotConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.ft_cutoff_hz is not None and self.ft_cutoff_hz <= 0:
            raise ValueError(f"RobotConfig.ft_cutoff_hz must be > 0 or None, got {self.ft_cutoff_hz}")


def _ids(model: mujoco.MjModel, objtype, names) -> np.ndarray:
    out = []
    for n in names:
        i = mujoco.mj_name2id(model, objtype, n)
        if i < 0:
            raise KeyError(f"{objtype.name} {n!r} not in the model")
        out.append(i)
    return np.array(out)


def quat_error(q_target: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, world frame) that rotates q onto q_target: log(q_t ⊗ q⁻¹)."""
    err = np.zeros(3)
    mujoco.mju_subQuat(err, q_target, q)  # body-frame difference of q_target vs q: log(q⁻¹ q_t)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3) @ err


class Robot:
    """Cartesian + finger control and F/T sensing for one ``MjData`` of a scene from ``sim.scene``."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, cfg: RobotConfig | None = None):
        self.model, self.data, self.cfg = model, data, cfg or RobotConfig()
        J = mujoco.mjtObj
        self.arm_jnt = _ids(model, J.mjOBJ_JOINT, keys.ARM_JOINTS)
        self.arm_qadr = model.jnt_qposadr[self.arm_jnt]
        self.arm_dadr = model.jnt_dofadr[self.arm_jnt]
        self.arm_act = np.array([np.where(model.actuator_trnid[:, 0] == j)[0][0] for j in self.arm_jnt])
        self.finger_jnt = _ids(model, J.mjOBJ_JOINT, keys.FINGER_JOINTS)
        self.finger_qadr = model.jnt_qposadr[self.finger_jnt]
        self.finger_act = np.array([np.where(model.actuator_trnid[:, 0] == j)[0][0] for j in self.finger_jnt])
        self.arm_range = model.jnt_range[self.arm_jnt].copy()
        self.finger_range = model.jnt_range[self.finger_jnt].copy()
        self.site = mujoco.mj_name2id(model, J.mjOBJ_SITE, "ft_site")
        self.ft_body = model.site_bodyid[self.site]
        fs = mujoco.mj_name2id(model, J.mjOBJ_SENSOR, "ft_force")
        ts = mujoco.mj_name2id(model, J.mjOBJ_SENSOR, "ft_torque")
        self.force_adr = slice(model.sensor_adr[fs], model.sensor_adr[fs] + 3)
        self.torque_adr = slice(model.sensor_adr[ts], model.sensor_adr[ts] + 3)
        self.tip_sites = _ids(model, J.mjOBJ_SITE, [f"{t}_tip_site" for t in keys.FINGERTIPS])
        # kinematic copy for IK (never stepped)
        self.kin = mujoco.MjData(model)
        self._jac = np.zeros((6, model.nv))
        self._wlin, self._wrot = np.eye(3), self.cfg.ik_rot_weight
        self._wrench_buf = np.zeros(6)
        self._weight = model.body_subtreemass[self.ft_body] * model.opt.gravity  # (3,) N, sensed subtree weight
        self._e = np.zeros(6)
        self._J = np.zeros((6, 6))
        self._A = np.zeros((6, 6))
        self._y = np.zeros(6)
        self._tq = np.zeros(3)
        self._cmd_mat = np.zeros((3, 3))
        self._eye6 = np.eye(6)
        self._dadr = slice(int(self.arm_dadr[0]), int(self.arm_dadr[0]) + 6)
        if not np.array_equal(self.arm_dadr, np.arange(self.arm_dadr[0], self.arm_dadr[0] + 6)):
            raise RuntimeError("arm dofs must be contiguous")
        self.lo, self.hi = np.asarray(self.cfg.workspace_low, float), np.asarray(self.cfg.workspace_high, float)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Call after ``qpos`` was set (and mj_forward run): targets and filters start at the current state."""
        d = self.data
        self.q_cmd = d.qpos[self.arm_qadr].copy()
        self.target_pos, self.target_quat = self.ee_pos().copy(), self.ee_quat().copy()
        self.cmd_pos, self.cmd_quat = self.target_pos.copy(), self.target_quat.copy()
        self.finger_target = d.qpos[self.finger_qadr].copy()
        d.ctrl[self.arm_act] = self.q_cmd
        d.ctrl[self.finger_act] = self.finger_target
        d.qfrc_applied[:] = 0.0
        self._ik_fast(self.q_cmd, self.cmd_pos, self.ee_mat().copy())  # sets the payload feed-forward
        mujoco.mj_forward(self.model, d)  # sensors consistent with the new controls
        self._wrench_filt = self.wrench_raw()

    # ------------------------------------------------------------------ readings
    def ee_pos(self, data: mujoco.MjData | None = None) -> np.ndarray:
        return (data or self.data).site_xpos[self.site]

    def ee_mat(self, data: mujoco.MjData | None = None) -> np.ndarray:
        return (data or self.data).site_xmat[self.site].reshape(3, 3)

    def ee_quat(self, data: mujoco.MjData | None = None) -> np.ndarray:
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, (data or self.data).site_xmat[self.site])
        return q

    def fingers(self) -> np.ndarray:
        return self.data.qpos[self.finger_qadr].copy()

    def fingertips(self) -> np.ndarray:
        """(4, 3) fingertip pad positions, world frame, m, in keys.FINGERTIPS order."""
        return self.data.site_xpos[self.tip_sites].copy()

    def wrench_raw(self) -> np.ndarray:
        """(6,) [F N | τ N·m] exerted BY the environment ON the hand, world frame, weight removed, unfiltered.

        Torque is about the F/T site origin.
        """
        d = self.data
        R = d.site_xmat[self.site].reshape(3, 3)
        out = self._wrench_buf
        sd = d.sensordata
        # The sensor reports the wrench the PARENT applies to hold the subtree: statics give
        # f_sensor = −F_env − weight. Flip to the env-on-hand convention and remove the weight.
        np.dot(R, sd[self.force_adr], out=out[:3])
        np.dot(R, sd[self.torque_adr], out=out[3:])
        np.negative(out, out=out)
        out[:3] -= self._weight
        lx, ly, lz = d.subtree_com[self.ft_body] - d.site_xpos[self.site]   # site -> subtree COM, m
        wx, wy, wz = self._weight
        out[3] -= ly * wz - lz * wy
        out[4] -= lz * wx - lx * wz
        out[5] -= lx * wy - ly * wx
        return out.copy()

    def wrench(self, frame: str = "world") -> np.ndarray:
        """Filtered wrench (6,), in ``frame`` 'world' or 'ee' (the F/T site frame)."""
        w = self._wrench_filt
        if frame == "world":
            return w.copy()
        if frame == "ee":
            R = self.ee_mat()
            return np.concatenate([R.T @ w[:3], R.T @ w[3:]])
        raise ValueError(f"unknown frame {frame!r}; choices are ['world', 'ee']")

    def update_wrench_filter(self, dt: float) -> None:
        """First-order low-pass y += a (x − y), a = dt / (RC + dt), RC = 1 / (2π f_c). Call once per physics step."""
        raw = self.wrench_raw()
        if self.cfg.ft_cutoff_hz is None:
            self._wrench_filt = raw
            return
        a = dt / (1.0 / (2 * np.pi * self.cfg.ft_cutoff_hz) + dt)
        self._wrench_filt += a * (raw - self._wrench_filt)

    # ------------------------------------------------------------------ targets
    def set_ee_target(self, pos, quat) -> None:
        """EE target (pos (3,) m, quat (4,) wxyz), world frame. Refuses NaN and targets outside the workspace."""
        pos = np.asarray(pos, dtype=float)
        quat = np.asarray(quat, dtype=float)
        if pos.shape != (3,) or quat.shape != (4,):
            raise TargetError(f"EE target needs pos (3,) and quat (4,), got {pos.shape} and {quat.shape}")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            raise TargetError(f"EE target has NaN/inf: pos={pos}, quat={quat}")
        n = np.linalg.norm(quat)
        if n < 1e-6:
            raise TargetError(f"EE target quaternion has zero norm: {quat}")
        if np.any(pos < self.lo - 1e-9) or np.any(pos > self.hi + 1e-9):
            raise TargetError(f"EE target position {pos.round(4).tolist()} m is outside the workspace "
                              f"box low={self.lo.tolist()} high={self.hi.tolist()}")
        self.target_pos, self.target_quat = pos, quat / n

    def set_finger_targets(self, q) -> None:
        """16 finger joint targets (rad) in keys.FINGER_JOINTS order, clamped to the joint limits."""
        q = np.asarray(q, dtype=float)
        if q.shape != (keys.FINGER_DIM,):
            raise TargetError(f"finger targets need shape ({keys.FINGER_DIM},) in order {keys.FINGER_JOINTS}, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise TargetError(f"finger targets have NaN/inf: {q}")
        self.finger_target = np.clip(q, self.finger_range[:, 0], self.finger_range[:, 1])

    # ------------------------------------------------------------------ control
    def _limit_command(self, dt: float) -> None:
        """Move the commanded pose toward the target within the Cartesian speed limits."""
        dp = self.target_pos - self.cmd_pos
        step = self.cfg.max_speed * dt
        n = np.linalg.norm(dp)
        self.cmd_pos = self.target_pos.copy() if n <= step else self.cmd_pos + dp * (step / n)
        err = np.zeros(3)
        mujoco.mju_subQuat(err, self.target_quat, self.cmd_quat)
        ang = np.linalg.norm(err)
        astep = self.cfg.max_ang_speed * dt
        if ang <= astep:
            self.cmd_quat = self.target_quat.copy()
        else:
            q = self.cmd_quat.copy()
            mujoco.mju_quatIntegrate(q, err / ang, astep)
            self.cmd_quat = q

    def _ik_iterate(self, q: np.ndarray, pos: np.ndarray, quat: np.ndarray, iters: int) -> tuple[np.ndarray, float, float]:
        """DLS iterations on the kinematic copy from seed q; returns (q, pos error m, rot error rad)."""
        m, kin = self.model, self.kin
        jac = self._jac
        lam2 = self.cfg.ik_damping ** 2
        w = self.cfg.ik_rot_weight
        for _ in range(iters):
            kin.qpos[self.arm_qadr] = q
            mujoco.mj_kinematics(m, kin)
            mujoco.mj_comPos(m, kin)
            e_pos = pos - kin.site_xpos[self.site]
            cur = np.zeros(4)
            mujoco.mju_mat2Quat(cur, kin.site_xmat[self.site])
            e_rot = quat_error(quat, cur)
            mujoco.mj_jacSite(m, kin, jac[:3], jac[3:], self.site)
            J = jac[:, self.arm_dadr].copy()
            J[3:] *= w
            e = np.concatenate([e_pos, w * e_rot])
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            q = np.clip(q + dq, self.arm_range[:, 0], self.arm_range[:, 1])
        kin.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(m, kin)
        cur = np.zeros(4)
        mujoco.mju_mat2Quat(cur, kin.site_xmat[self.site])
        return q, float(np.linalg.norm(pos - kin.site_xpos[self.site])), float(np.linalg.norm(quat_error(quat, cur)))

    def _ik_fast(self, q: np.ndarray, pos: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """One DLS step toward (pos, R_des) from seed q; the 500 Hz path (lean numpy, no allocations to speak of).

        Orientation error uses the small-angle form e = ½ Σ_i R[:, i] × R_des[:, i], which is exact in
        direction and converges because the commanded rotation moves at most max_ang_speed·dt per step.
        """
        m, kin, site = self.model, self.kin, self.site
        kin.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(m, kin)
        mujoco.mj_comPos(m, kin)
        jac = self._jac
        mujoco.mj_jacSite(m, kin, jac[:3], jac[3:], site)
        R = kin.site_xmat[site].reshape(3, 3)
        e = self._e
        e[:3] = pos - kin.site_xpos[site]
        # ½ Σ_i R[:, i] × R_des[:, i], written out (np.cross costs ~25 µs on tiny arrays)
        a, b = R, R_des
        w_half = 0.5 * self.cfg.ik_rot_weight
        e[3] = w_half * (a[1, 0] * b[2, 0] - a[2, 0] * b[1, 0] + a[1, 1] * b[2, 1] - a[2, 1] * b[1, 1]
                         + a[1, 2] * b[2, 2] - a[2, 2] * b[1, 2])
        e[4] = w_half * (a[2, 0] * b[0, 0] - a[0, 0] * b[2, 0] + a[2, 1] * b[0, 1] - a[0, 1] * b[2, 1]
                         + a[2, 2] * b[0, 2] - a[0, 2] * b[2, 2])
        e[5] = w_half * (a[0, 0] * b[1, 0] - a[1, 0] * b[0, 0] + a[0, 1] * b[1, 1] - a[1, 1] * b[0, 1]
                         + a[0, 2] * b[1, 2] - a[1, 2] * b[0, 2])
        # Payload feed-forward (as a UR controller's payload setting): hold the weight of the sensed
        # subtree through the arm joints, so the hand does not make the wrist sag. Does not touch the
        # F/T reading: these are joint torques upstream of the sensor.
        J = self._J
        J[:] = jac[:, self._dadr]
        W = self._weight
        lx, ly, lz = self.data.subtree_com[self.ft_body] - self.data.site_xpos[site]
        tq = self._tq
        tq[0], tq[1], tq[2] = ly * W[2] - lz * W[1], lz * W[0] - lx * W[2], lx * W[1] - ly * W[0]
        self.data.qfrc_applied[self._dadr] = -(J[:3].T @ W + J[3:].T @ tq)
        J[3:] *= self.cfg.ik_rot_weight
        A = self._A
        np.matmul(J, J.T, out=A)
        A.flat[::7] += self.cfg.ik_damping ** 2
        # 6x6 SPD solve with MuJoCo's Cholesky (np.linalg.solve's wrapper costs ~20 µs here)
        mujoco.mju_cholFactor(A, 0.0)
        y = self._y
        mujoco.mju_cholSolve(y, A, e)
        q = q + J.T @ y
        return np.clip(q, self.arm_range[:, 0], self.arm_range[:, 1], out=q)

    def control_step(self, dt: float | None = None) -> None:
        """One 500 Hz control update: speed-limit the command, IK, write actuator targets."""
        dt = self.model.opt.timestep if dt is None else dt
        self._limit_command(dt)
        R_des = self._cmd_mat
        mujoco.mju_quat2Mat(R_des.reshape(9), self.cmd_quat)
        for _ in range(self.cfg.ik_iters_per_step):
            self.q_cmd = self._ik_fast(self.q_cmd, self.cmd_pos, R_des)
        self.data.ctrl[self.arm_act] = self.q_cmd
        self.data.ctrl[self.finger_act] = self.finger_target

    def step(self, n: int = 1) -> None:
        """Control + physics for n steps (500 Hz each), updating the F/T filter."""
        m, d = self.model, self.data
        for _ in range(n):
            self.control_step()
            mujoco.mj_step(m, d)
            self.update_wrench_filter(m.opt.timestep)

    def solve_ik(self, pos, quat, seed: np.ndarray | None = None, max_iters: int = 300) -> np.ndarray:
        """Joint configuration (6,) reaching the EE pose, or UnreachableTargetError naming the residual."""
        pos, quat = np.asarray(pos, float), np.asarray(quat, float) / np.linalg.norm(quat)
        q = self.data.qpos[self.arm_qadr].copy() if seed is None else np.asarray(seed, float).copy()
        q, ep, er = self._ik_iterate(q, pos, quat, max_iters)
        if ep > self.cfg.reach_tol_pos or er > self.cfg.reach_tol_rot:
            raise UnreachableTargetError(
                f"EE target pos={np.round(pos, 4).tolist()} m quat={np.round(quat, 4).tolist()} is unreachable: "
                f"IK residual {ep * 1e3:.1f} mm / {np.rad2deg(er):.2f} deg exceeds "
                f"{self.cfg.reach_tol_pos * 1e3:.1f} mm / {np.rad2deg(self.cfg.reach_tol_rot):.1f} deg")
        return q

    def set_arm_qpos(self, q: np.ndarray) -> None:
        """Teleport the arm (reset time only), then re-sync commands and filters."""
        self.data.qpos[self.arm_qadr] = q
        self.data.qvel[self.arm_dadr] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.reset()

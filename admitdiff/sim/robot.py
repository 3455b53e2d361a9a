"""The simulated robot: Cartesian control of the UR5e through damped-least-squares IK, LEAP finger
targets, and the wrist F/T reading (gravity-compensated, optionally low-pass filtered).

The robot implements the executor's contract (``sim.contract.ExecutionRobot``): readings, limits and ONE
command call, :meth:`Robot.command` (EE target + finger targets, with the workspace clamp and the finger
range applied here). Control at every 500 Hz physics step (``Robot.control_step``, one compiled call)::

    EE target (pos m, quat wxyz, world)  ──speed limit──►  x_cmd  ──DLS IK (compiled kinematics)──►  q_cmd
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
from admitdiff import geometry_np as gnp
from admitdiff.geometry_np import lowpass_alpha
from admitdiff.sim import kernels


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


class WristFT:
    """A wrist F/T sensor: MuJoCo ``force``/``torque`` sensors on a site, read in the keys.py convention
    (the wrench BY the environment ON the hand, world frame, the weight of the sensed subtree removed at its
    current centre of mass), and the first-order low-pass of the paper (``cutoff_hz``; None: no filter).

    ``filt`` (6,) [F N | τ N·m, about the site] is updated in place by :meth:`update` after every physics
    step. Used by our robot and by the robosuite adapter. The MjData rows it reads are bound once here (views
    stay valid for the MjData's life): per physics step, looking them up again cost more than the arithmetic.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, site: int, force_adr: int, torque_adr: int,
                 cutoff_hz: float | None):
        self.model, self.data, self.site = model, data, int(site)
        self.body = int(model.site_bodyid[site])
        self.f0, self.t0 = int(force_adr), int(torque_adr)
        self.weight = model.body_subtreemass[self.body] * model.opt.gravity  # (3,) N, sensed subtree weight
        self.cutoff_hz = cutoff_hz
        self.filt = np.zeros(6)
        self._raw = np.zeros(6)
        # wrench_update's arguments before and after alpha (MjData rows bound once)
        self._args_in = (data.sensordata, self.f0, self.t0, data.site_xmat[self.site], data.site_xpos[self.site],
                         data.subtree_com[self.body], self.weight)
        self._args_out = (self.filt, self._raw)
        self._alpha_dt = (None, 1.0)  # (dt s, low-pass factor at that dt): computed once, not per step

    def _run(self, alpha: float, filt: np.ndarray) -> None:
        kernels.wrench_update(*self._args_in, alpha, filt, self._raw)

    def raw(self) -> np.ndarray:
        """(6,) unfiltered reading (see the class docstring)."""
        self._run(0.0, self.filt.copy())
        return self._raw.copy()

    def reset(self) -> None:
        """Start the filter at the current raw reading."""
        self.filt[:] = self.raw()

    def alpha(self, dt: float) -> float:
        """The low-pass factor a = ``geometry_np.lowpass_alpha(cutoff_hz, dt)`` of one step of ``dt`` s (1: no
        filter)."""
        last_dt, a = self._alpha_dt
        if dt != last_dt:
            a = 1.0 if self.cutoff_hz is None else lowpass_alpha(self.cutoff_hz, dt)
            self._alpha_dt = (dt, a)
        return a

    def update(self, dt: float) -> None:
        """y += a (x − y) with a = :meth:`alpha`. Call once per physics step of ``dt`` s."""
        kernels.wrench_update(*self._args_in, self.alpha(dt), *self._args_out)

    @property
    def kernel_args(self) -> tuple:
        """``kernels.wrench_update``'s arguments without alpha, MjData rows bound (for ``kernels.run_segment``)."""
        return self._args_in + self._args_out

    def wrench(self, frame: str = "world") -> np.ndarray:
        """Filtered wrench (6,), in ``frame`` 'world' or 'ee' (the sensor site frame)."""
        w = self.filt
        if frame == "world":
            return w.copy()
        if frame == "ee":
            R = self.data.site_xmat[self.site].reshape(3, 3)
            return np.concatenate([R.T @ w[:3], R.T @ w[3:]])
        raise ValueError(f"unknown frame {frame!r}; choices are ['world', 'ee']")


class Robot:
    """Cartesian + finger control and F/T sensing for one ``MjData`` of a scene from ``sim.scene``; implements
    ``sim.contract.ExecutionRobot``."""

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
        self._q_lo, self._q_hi = self.arm_range[:, 0].copy(), self.arm_range[:, 1].copy()
        self.finger_range = model.jnt_range[self.finger_jnt].copy()
        self.site = mujoco.mj_name2id(model, J.mjOBJ_SITE, "ft_site")
        self.ft_body = model.site_bodyid[self.site]
        fs = mujoco.mj_name2id(model, J.mjOBJ_SENSOR, "ft_force")
        ts = mujoco.mj_name2id(model, J.mjOBJ_SENSOR, "ft_torque")
        self.force_adr = slice(model.sensor_adr[fs], model.sensor_adr[fs] + 3)
        self.torque_adr = slice(model.sensor_adr[ts], model.sensor_adr[ts] + 3)
        self.tip_sites = _ids(model, J.mjOBJ_SITE, [f"{t}_tip_site" for t in keys.FINGERTIPS])
        self.chain = kernels.ArmChain.from_model(model, self.site, self.arm_jnt)
        self.ft = WristFT(model, data, self.site, model.sensor_adr[fs], model.sensor_adr[ts], self.cfg.ft_cutoff_hz)
        self._weight = self.ft.weight
        self._dadr = slice(int(self.arm_dadr[0]), int(self.arm_dadr[0]) + 6)
        if not np.array_equal(self.arm_dadr, np.arange(self.arm_dadr[0], self.arm_dadr[0] + 6)):
            raise RuntimeError("arm dofs must be contiguous")
        self.lo, self.hi = np.asarray(self.cfg.workspace_low, float), np.asarray(self.cfg.workspace_high, float)
        # targets, limits and control state in one array, written in place by the kernels; the attributes
        # below are views of it (kernels.CommandState)
        self._state = st = kernels.CommandState(self.lo, self.hi, self.finger_range)
        self.target_pos, self.target_quat, self._target_R9 = st.target_pos, st.target_quat, st.target_R9
        self.cmd_pos, self.cmd_R = st.cmd_pos, st.cmd_R9.reshape(3, 3)
        self.q_cmd, self.finger_target, self._tau_ff = st.q_cmd, st.finger_target, st.tau_ff
        st.gains[:] = self.cfg.max_speed, self.cfg.max_ang_speed, self.cfg.ik_rot_weight, self.cfg.ik_damping
        st.q_lo[:], st.q_hi[:], st.weight[:] = self._q_lo, self._q_hi, self._weight
        # the compiled control step's arguments, MjData views included (bound once: views stay valid for the
        # MjData's life, and looking them up at every step cost more than the step's arithmetic)
        c = self.chain
        act = np.concatenate([self.arm_act, self.finger_act]).astype(np.int64)
        self._ctl_args = (st.buf, c.body_pos, c.body_R, c.joint, c.axis, c.site_pos, c.site_R)
        self._ctl_data = (data.site_xpos[self.site], data.subtree_com[self.ft_body], data.qfrc_applied[self._dadr],
                          data.ctrl, act)
        self._dt = float(model.opt.timestep)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Call after ``qpos`` was set (and mj_forward run): targets and filters start at the current state."""
        d = self.data
        self.q_cmd[:] = d.qpos[self.arm_qadr]
        self.finger_target[:] = d.qpos[self.finger_qadr]
        # hold where the arm is (no workspace clamp: a reset pose is not a command)
        self.target_pos[:], self.target_quat[:] = self.ee_pos(), self.ee_quat()
        self._target_R9[:] = gnp.quat_to_matrix(self.target_quat).ravel()
        self.cmd_pos[:], self.cmd_R[:] = self.target_pos, self.ee_mat()
        d.ctrl[self.arm_act] = self.q_cmd
        d.ctrl[self.finger_act] = self.finger_target
        d.qfrc_applied[:] = 0.0
        self._ik_fast(self.q_cmd, self.cmd_pos, self.ee_mat().copy())  # sets the payload feed-forward
        mujoco.mj_forward(self.model, d)  # sensors consistent with the new controls
        self.ft.reset()

    # ------------------------------------------------------------------ limits (sim.contract)
    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """(low (3,), high (3,)) m, world: the EE target is clamped to this box."""
        return self.lo, self.hi

    @property
    def max_speed_m_s(self) -> float:
        return float(self.cfg.max_speed)

    @property
    def max_ang_speed_rad_s(self) -> float:
        return float(self.cfg.max_ang_speed)

    @property
    def control_dt_s(self) -> float:
        return float(self.model.opt.timestep)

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
        """(6,) [F N | τ N·m] exerted BY the environment ON the hand, world frame, weight removed, unfiltered."""
        return self.ft.raw()

    def wrench(self, frame: str = "world") -> np.ndarray:
        """Filtered wrench (6,), in ``frame`` 'world' or 'ee' (the F/T site frame)."""
        return self.ft.filt.copy() if frame == "world" else self.ft.wrench(frame)

    def update_wrench_filter(self, dt: float) -> None:
        """Advance the F/T low-pass by one physics step (``WristFT.update``)."""
        self.ft.update(dt)

    # ------------------------------------------------------------------ targets
    def command(self, pos: np.ndarray, quat: np.ndarray, fingers: np.ndarray) -> bool:
        """The contract's one command (``sim.contract.ExecutionRobot.command``): EE target (pos (3,) m, quat
        (4,) w x y z, world) clamped to the workspace box, finger targets (16,) rad clamped to their joint
        range, in one compiled call. Returns True if the workspace clamp acted; TargetError on NaN/inf or a
        zero quaternion (nothing set)."""
        code = kernels.set_command(*kernels.as_f64(pos, quat, fingers), self._state.buf)
        if code < 0:
            raise TargetError(f"robot command has NaN/inf or a zero quaternion: pos={np.asarray(pos).tolist()}, "
                              f"quat={np.asarray(quat).tolist()}, fingers={np.asarray(fingers).tolist()}")
        return bool(code)

    def _store_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """EE target in place (the finger targets kept), through the same kernel as :meth:`command`."""
        if kernels.set_command(np.asarray(pos, float), np.asarray(quat, float), self.finger_target,
                               self._state.buf) < 0:
            raise TargetError(f"EE target has NaN/inf or a zero quaternion: pos={pos}, quat={quat}")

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
        self._store_target(pos, quat)

    def set_finger_targets(self, q) -> None:
        """16 finger joint targets (rad) in keys.FINGER_JOINTS order, clamped to the joint limits."""
        q = np.asarray(q, dtype=float)
        if q.shape != (keys.FINGER_DIM,):
            raise TargetError(f"finger targets need shape ({keys.FINGER_DIM},) in order {keys.FINGER_JOINTS}, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise TargetError(f"finger targets have NaN/inf: {q}")
        self.finger_target[:] = np.clip(q, self.finger_range[:, 0], self.finger_range[:, 1])

    # ------------------------------------------------------------------ control
    def _ik_fast(self, q: np.ndarray, pos: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """One DLS step toward (pos, R_des) from seed q (compiled kernel, ``sim.kernels``), and the payload
        feed-forward: hold the sensed subtree's weight through the arm joints (as a UR controller's payload
        setting), so the hand does not make the wrist sag. These are joint torques upstream of the sensor:
        they do not change the F/T reading."""
        c, d = self.chain, self.data
        lever = d.subtree_com[self.ft_body] - d.site_xpos[self.site]   # site -> subtree COM, m
        q = kernels.ik_step(q, pos, R_des, c.body_pos, c.body_R, c.joint, c.axis, c.site_pos, c.site_R,
                            self.cfg.ik_rot_weight, self.cfg.ik_damping, self._q_lo, self._q_hi,
                            self._weight, lever, self._tau_ff)
        d.qfrc_applied[self._dadr] = self._tau_ff
        return q

    @property
    def cmd_quat(self) -> np.ndarray:
        """The commanded orientation (after the speed limit) as a quaternion (w, x, y, z)."""
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, self.cmd_R.reshape(9))
        return q

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EE site (pos (3,) m, R (3, 3)) of arm joints q, world frame (compiled kinematics)."""
        c = self.chain
        pos, R, J = np.zeros(3), np.zeros((3, 3)), np.zeros((6, 6))
        kernels.fk_jac(np.asarray(q, float), c.body_pos, c.body_R, c.joint, c.axis, c.site_pos, c.site_R, pos, R, J)
        return pos, R

    def _ik_iterate(self, q: np.ndarray, pos: np.ndarray, quat: np.ndarray, iters: int) -> tuple[np.ndarray, float, float]:
        """DLS iterations from seed q toward (pos, quat); returns (q, pos error m, rot error rad)."""
        R_des = np.zeros(9)
        mujoco.mju_quat2Mat(R_des, quat)
        R_des = R_des.reshape(3, 3)
        saved = self.data.qfrc_applied[self._dadr].copy()  # an offline solve must not change the applied torques
        for _ in range(iters):
            q = self._ik_fast(np.asarray(q, float), pos, R_des)
        self.data.qfrc_applied[self._dadr] = saved
        p, R = self.fk(q)
        e = np.zeros(3)
        kernels.rot_err(R_des, R, e)
        return q, float(np.linalg.norm(pos - p)), float(np.linalg.norm(e))

    def control_step(self, dt: float | None = None) -> None:
        """One 500 Hz control update in one compiled call (``kernels.control_step``): speed-limit the command
        toward the target, DLS IK from the previous joint command, payload feed-forward, actuator targets."""
        kernels.control_step(*self._ctl_args, self._dt if dt is None else dt, self.cfg.ik_iters_per_step,
                             *self._ctl_data)

    def kernel_args(self, dt: float) -> tuple[tuple, tuple, float]:
        """What ``kernels.run_segment`` runs this robot with, for physics steps of ``dt`` s: the arguments of
        ``kernels.control_step`` (command state, chain, dt, IK iterations, MjData views), those of
        ``kernels.wrench_update`` without alpha, and alpha: the compiled twin of :meth:`command`,
        :meth:`control_step` and :meth:`update_wrench_filter`, over the same arrays."""
        return (*self._ctl_args, dt, self.cfg.ik_iters_per_step, *self._ctl_data), self.ft.kernel_args, self.ft.alpha(dt)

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

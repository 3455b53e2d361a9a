"""robosuite 1.5 ``Door`` and ``Wipe`` with the UR5e as TorchRL envs, run through admitdiff's execution layer.

The point: the unchanged :class:`admitdiff.sim.executor.Executor` (interp1d / Slerp interpolation of 10 Hz
points, admittance against the measured force at every 500 Hz physics step) drives an environment we did
not write, and robosuite's own ``_check_success()`` decides success.

Adapter (what ``Executor`` uses of our own ``TaskSim``)
    ``RobosuiteSim.model.opt.timestep``  the robosuite MuJoCo model's timestep (0.002 s, robosuite's default).
    ``RobosuiteSim.step(1)``             ONE physics step: robosuite's own substep sequence
                                         ``sim.step1(); robot.control(action, policy_step=True); sim.step2()``
                                         with an absolute OSC_POSE goal (``input_type="absolute"``,
                                         ``input_ref_frame="world"``) built from ``robot.target_pos/target_quat``.
    ``RobosuiteSim.robot``               :class:`RobosuiteRobot`, the executor's robot contract
                                         (``sim.contract.ExecutionRobot``): ``ee_pos()``, ``ee_mat()``,
                                         ``fingers()``, ``wrench()``, ``workspace``, ``finger_range`` and
                                         ``command(pos, quat, fingers)``.

    We drive robosuite's per-physics-step controller loop directly instead of ``env.step`` at
    ``control_freq=500``: ``env.step`` also refreshes every observable and runs the task's reward at every
    physics step (0.9 ms vs 0.5 ms per physics step for Door; Wipe's marker check alone costs 0.4 ms).
    robosuite's own per-control-step bookkeeping (``env._post_action``: Wipe's marker wiping, its force bias
    and early termination) runs every ``task_check_every`` physics steps (25 = robosuite's default 20 Hz
    control rate), and the success check at the end of every 10 Hz policy step. The env is built with
    ``control_freq=500`` so robosuite's internal rate bookkeeping matches one ``robot.control`` per physics
    step. With robosuite's ``lite_physics`` (its default), readings after a step describe the state at the
    start of that step (kinematics are not recomputed after integration): one 2 ms step behind.

Frames and units (admitdiff's conventions, ``admitdiff.keys``)
    admitdiff's WORLD frame here is robosuite's world frame, used as is for every pose, force and object
    position. It is z-up and its axes are parallel to the UR5e base frame (the OSC's ``base`` reference has
    an identity rotation in both tasks), so force directions and the FORCE SIGN are exactly admitdiff's; the
    one departure from ``keys.py`` is the ORIGIN: the robot base sits at (-0.56, 0, 0.912) m (Door) and
    (-0.41, 0, 0.912) m (Wipe), not at 0 (``RobosuiteRobot.base_pos``).
    EE frame: the gripper's F/T sensor site ``ft_frame`` (where robosuite's ``force_ee``/``torque_ee`` sit).
    robosuite's OSC controls ``grip_site``; the target for it is the commanded F/T-site pose composed with
    the rigid F/T-site -> grip-site offset, measured at reset.

Wrench (``RobosuiteRobot.wrench``)
    robosuite's ``ee_force``/``ee_torque`` are raw MuJoCo ``force``/``torque`` sensors on ``ft_frame``: the
    wrench the arm exerts on the gripper subtree, in the site frame, NOT gravity-compensated (at rest the
    force reads the gripper's weight, +1.55 N for the Robotiq 85). Converted exactly as our own robot
    (``admitdiff.sim.robot``): ``F = -R_site f - m_sub g`` (world), torque about the F/T site with the weight's
    moment about it removed; then low-pass filtered (first order, ``ft_cutoff_hz``). Measured at rest over
    1 s (3 seeds): Wipe's rigid wiping tool reads |F| < 1e-15 N, the Robotiq 85 |F| < 0.12 N (its finger
    linkage chatters against itself). Pressing on the table, the reading equals the sum of MuJoCo's
    contact forces on the gripper to 1e-6 N (tests/test_robosuite_env.py).

Fingers (the 16 finger entries of the action)
    robosuite's grippers have at most one DoF; a LEAP hand does not exist here. On these envs the finger
    entries are CLOSURE FRACTIONS in [0, 1] (``finger_range`` = [0, 1] for all 16), not radians.
    Command: gripper closure ``s = mean(finger_target[FLEXION_IDX])`` (the flexion joints of
    ``keys.FINGER_JOINTS``: mcp/pip/dip of index, middle, ring; thumb mcp/ipl); the gripper's position
    target is ``ctrl_lo + s (ctrl_hi - ctrl_lo)`` (Robotiq 85: finger joint 0 .. 0.8 rad), written as
    robosuite's normalized gripper command ``2 s - 1`` (``gripper.current_action``; its own +-0.2 per step
    rate rule is bypassed because the Executor already interpolates fingers at 500 Hz).
    Reading: the COMMANDED closure on the flexion entries, 0 on the others. Not the joint angle: robosuite's
    Robotiq 85 is a weak P servo against its linkage springs (a 30 % command settles at 9 % of the joint
    range in free air), so a hold point built from the measured angle would open the gripper. The measured
    gripper joints are the extra observation ``GRIPPER_QPOS`` (rad). At reset the command is set to the
    measured (open) closure. Wipe's wiping tool has no DoF: the finger entries are ignored and read 0.
    Do not close the Robotiq 85 on nothing for more than ~2 s: robosuite's own model then breaks its
    linkage (joints leave their ranges; reproduced with plain ``env.step`` at 20 Hz, not caused here).

Episode
    reward 1.0 on the policy step where robosuite's ``_check_success()`` first holds; ``terminated`` on
    success, or (Wipe) on robosuite's own early termination (arm collision with the table, joint limits);
    ``truncated`` after ``episode_seconds``. Seeding re-seeds robosuite's own generator in place (door
    placement, Wipe's marker path and the robot's initial joint noise all draw from it). After every reset
    the robot holds its initial pose for ``settle_seconds`` (robosuite starts it with zero torques), so the
    first observation is at rest.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch
import yaml
from torchrl.data import Bounded, Unbounded

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.control.admittance import AdmittanceConfig
from admitdiff.envs.base import ExecutionEnv
from admitdiff.sim import kernels
from admitdiff.sim.contract import Segment, SegmentResult, run_segment_stepwise
from admitdiff.sim.executor import Executor
from admitdiff.sim.robot import WristFT

ROBOSUITE_TASKS = ("Door", "Wipe")
CONF_DIR = Path(__file__).resolve().parents[2] / "conf" / "robosuite"
ARM = "right"                        # the UR5e is a single right arm in robosuite
GRIPPER_QPOS = "gripper_qpos"        # extra observation key (envs with a gripper DoF): (n,) rad, gripper joints
FT_SITE = "ft_frame"                 # robosuite gripper site of force_ee / torque_ee (before the naming prefix)
FLEXION_JOINTS = tuple(j for j in keys.FINGER_JOINTS if j.endswith(("_mcp", "_pip", "_dip", "_ipl")))
FLEXION_IDX = np.array([keys.FINGER_JOINTS.index(j) for j in FLEXION_JOINTS])
# robosuite observables that make up OBJECT_STATE, in order (positions in robosuite's world frame, m; angles rad)
OBJECT_OBSERVABLES = {
    "Door": ("door_pos", "handle_pos", "hinge_qpos", "handle_qpos"),
    "Wipe": ("proportion_wiped", "wipe_radius", "wipe_centroid"),
}
# Wipe's OBJECT_STATE then holds the next NEXT_DIRT unwiped markers along robosuite's dirt path (3 each, m, world):
# the dirt a person sees, in the order it was laid. robosuite's condensed observables (centroid and radius of
# what is left) do not say where the path runs, so no policy could follow it from them.
NEXT_DIRT = 3
ADMITDIFF_NAMES = {"robosuite:door": "Door", "robosuite:wipe": "Wipe"}   # keys.ROBOSUITE_TASKS -> robosuite class
# named OBJECT_STATE entries (indices)
DOOR_HINGE = 6            # Door: hinge_qpos, rad (success: > 0.3 rad)
WIPE_PROPORTION = 0       # Wipe: proportion_wiped, fraction of the markers wiped (success: 1.0)
WIPE_NEXT_DIRT = slice(5, 5 + 3 * NEXT_DIRT)   # Wipe: the next dirt markers, (NEXT_DIRT * 3,) m, world
# each task's progress, as ``sim.tasks.base.Task`` declares it: (object_state index, a share of discrete marks?)
PROGRESS = {"robosuite:door": (DOOR_HINGE, False), "robosuite:wipe": (WIPE_PROPORTION, True)}


def object_state_dim(task: str) -> int:
    """Length of ``object_state`` on ``task`` (Door 8, Wipe 5 + 3 NEXT_DIRT), without building the env."""
    return {"Door": 8, "Wipe": 5 + 3 * NEXT_DIRT}[robosuite_name(task)]


def robosuite_name(task: str) -> str:
    """robosuite's class name ("Door" / "Wipe") of ``task``, given as that name or as admitdiff's task name."""
    name = ADMITDIFF_NAMES.get(task, task)
    if name not in ROBOSUITE_TASKS:
        raise ValueError(f"unknown robosuite task {task!r}; choices are {list(ADMITDIFF_NAMES)} "
                         f"(or robosuite's names {list(ROBOSUITE_TASKS)})")
    return name


def _vec3(value, name: str) -> tuple[float, float, float]:
    try:
        out = tuple(float(x) for x in value)
    except TypeError:
        raise ValueError(f"RobosuiteConfig.{name} must be 3 numbers (x, y, z) in m, got {value!r}")
    if len(out) != 3 or not all(math.isfinite(x) for x in out):
        raise ValueError(f"RobosuiteConfig.{name} must be 3 finite numbers (x, y, z) in m, got {value!r}")
    return out  # type: ignore[return-value]


@dataclass
class RobosuiteConfig:
    """One robosuite task's values (``conf/robosuite/<task>.yaml``). Units SI; positions in robosuite's world.

    task              "Door" or "Wipe" (robosuite's class names)
    admittance        AdmittanceConfig fields (mass kg, damping N s/m, stiffness N/m, limits)
    episode_seconds   s, time limit (truncation)
    workspace_low/high  m, box for the commanded F/T-site position, world frame
    ft_cutoff_hz      Hz, first-order low-pass of the wrench (None = raw)
    task_check_every  physics steps between robosuite's own bookkeeping (``_post_action``; 25 = 20 Hz)
    settle_seconds    s the robot holds its initial pose after every reset (robosuite starts it with zero
                      torques, its gripper moving): the first observation is then at rest
    osc_kp, osc_damping_ratio  robosuite OSC_POSE gains (its defaults: 150, 1)
    robosuite_kwargs  extra keyword arguments of ``robosuite.make`` (e.g. ``use_latch``)
    """

    task: str
    admittance: dict
    episode_seconds: float = 50.0
    workspace_low: tuple[float, float, float] = (0.0, -0.7, -0.05)
    workspace_high: tuple[float, float, float] = (0.85, 0.5, 0.7)
    ft_cutoff_hz: float | None = 20.0
    task_check_every: int = 25
    settle_seconds: float = 0.1
    osc_kp: float = 150.0
    osc_damping_ratio: float = 1.0
    robosuite_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.task not in ROBOSUITE_TASKS:
            raise ValueError(f"RobosuiteConfig.task: unknown robosuite task {self.task!r}; choices are {list(ROBOSUITE_TASKS)}")
        AdmittanceConfig.from_dict(self.admittance)  # validates, naming the bad field
        self.workspace_low = _vec3(self.workspace_low, "workspace_low")
        self.workspace_high = _vec3(self.workspace_high, "workspace_high")
        if any(lo >= hi for lo, hi in zip(self.workspace_low, self.workspace_high)):
            raise ValueError(f"RobosuiteConfig.workspace_low {list(self.workspace_low)} must be < workspace_high "
                             f"{list(self.workspace_high)} on every axis")
        for name in ("episode_seconds", "osc_kp"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RobosuiteConfig.{name} must be > 0, got {v!r}")
        if not (isinstance(self.settle_seconds, (int, float)) and 0 <= self.settle_seconds < self.episode_seconds):
            raise ValueError(f"RobosuiteConfig.settle_seconds must be in [0, episode_seconds), got {self.settle_seconds!r}")
        if not (isinstance(self.osc_damping_ratio, (int, float)) and self.osc_damping_ratio >= 0):
            raise ValueError(f"RobosuiteConfig.osc_damping_ratio must be >= 0, got {self.osc_damping_ratio!r}")
        if self.ft_cutoff_hz is not None and not (self.ft_cutoff_hz > 0):
            raise ValueError(f"RobosuiteConfig.ft_cutoff_hz must be > 0 Hz or None, got {self.ft_cutoff_hz!r}")
        if not (isinstance(self.task_check_every, int) and self.task_check_every >= 1):
            raise ValueError(f"RobosuiteConfig.task_check_every must be an int >= 1 physics steps, got {self.task_check_every!r}")
        if not isinstance(self.robosuite_kwargs, dict):
            raise ValueError(f"RobosuiteConfig.robosuite_kwargs must be a mapping, got {self.robosuite_kwargs!r}")
        reserved = {"robots", "controller_configs", "control_freq", "seed", "has_renderer", "ignore_done", "hard_reset"}
        clash = sorted(reserved & set(self.robosuite_kwargs))
        if clash:
            raise ValueError(f"RobosuiteConfig.robosuite_kwargs may not set {clash}: the adapter owns them")

    @classmethod
    def load(cls, task: str, path: str | Path | None = None) -> "RobosuiteConfig":
        if task not in ROBOSUITE_TASKS:
            raise ValueError(f"unknown robosuite task {task!r}; choices are {list(ROBOSUITE_TASKS)}")
        p = Path(path) if path else CONF_DIR / f"{task.lower()}.yaml"
        raw = yaml.safe_load(p.read_text()) or {}
        if raw.get("task", task) != task:
            raise ValueError(f"{p}: task is {raw.get('task')!r}, expected {task!r}")
        raw["task"] = task
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"{p}: unknown keys {unknown}; known keys are {sorted(known)}")
        return cls(**raw)


def _controller_config(cfg: RobosuiteConfig) -> dict:
    """robosuite 1.5 BASIC composite controller with the arm as absolute OSC_POSE in the world frame."""
    from robosuite.controllers import load_composite_controller_config

    cc = load_composite_controller_config(controller="BASIC", robot="UR5e")
    arm = dict(cc["body_parts"][ARM])
    if arm.get("type") != "OSC_POSE":
        raise RuntimeError(f"robosuite's BASIC config for the UR5e arm is {arm.get('type')!r}, expected OSC_POSE")
    arm.update(input_type="absolute", input_ref_frame="world", kp=float(cfg.osc_kp),
               damping_ratio=float(cfg.osc_damping_ratio), interpolation=None)
    cc["body_parts"] = {ARM: arm}  # the UR5e has no torso/head/base/legs/left arm
    return cc


class RobosuiteRobot:
    """The ``sim.robot`` the Executor sees, over robosuite's UR5e: implements ``sim.contract.ExecutionRobot``.
    All readings in robosuite's world frame. robosuite's OSC tracks the commanded pose with no Cartesian speed
    limit of its own (``max_speed_m_s`` = ``max_ang_speed_rad_s`` = inf)."""

    max_speed_m_s = math.inf
    max_ang_speed_rad_s = math.inf

    def __init__(self, env, cfg: RobosuiteConfig):
        self._env, self.cfg = env, cfg
        self.lo, self.hi = np.asarray(cfg.workspace_low, float), np.asarray(cfg.workspace_high, float)
        self.finger_range = np.tile([0.0, 1.0], (keys.FINGER_DIM, 1))  # closure fractions, see module docstring
        # the command's targets and limits in one array (kernels.CommandState: the same compiled command as
        # our own robot's); target_pos / target_quat / finger_target are views of it
        self._state = st = kernels.CommandState(self.lo, self.hi, self.finger_range)
        self.target_pos, self.target_quat, self.finger_target = st.target_pos, st.target_quat, st.finger_target
        self.bind()

    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """(low (3,), high (3,)) m, robosuite's world frame: the commanded F/T-site position is clamped to it."""
        return self.lo, self.hi

    @property
    def control_dt_s(self) -> float:
        return float(self.model.opt.timestep)

    # ------------------------------------------------------------------ references (after every robosuite reset)
    def bind(self) -> None:
        env = self._env
        self.rs_robot = rb = env.robots[0]
        self.gripper = g = rb.gripper[ARM]
        self.model, self.data = m, d = env.sim.model._model, env.sim.data._data
        self.site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, g.naming_prefix + FT_SITE)
        if self.site < 0:
            raise RuntimeError(f"robosuite gripper {type(g).__name__} has no site {g.naming_prefix + FT_SITE!r}")
        self.ft_body = int(m.site_bodyid[self.site])
        self.grip_site = int(rb.eef_site_id[ARM])
        adr = []
        for key in ("force_ee", "torque_ee"):
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, g.important_sensors[key])
            if m.sensor_objid[sid] != self.site:
                raise RuntimeError(f"robosuite sensor {g.important_sensors[key]!r} is not on {FT_SITE!r}")
            adr.append(slice(int(m.sensor_adr[sid]), int(m.sensor_adr[sid]) + 3))
        # the same F/T conversion and filter as our own robot (admitdiff.sim.robot.WristFT), bound to this MjData
        self.ft = WristFT(m, d, self.site, adr[0].start, adr[1].start, self.cfg.ft_cutoff_hz)
        self._weight = self.ft.weight
        # the robot base (OSC "base" reference), world frame: for the docs and tests, not used in control
        self.base_pos = np.asarray(rb.composite_controller.get_controller_base_pose(ARM)[0], float).copy()
        self._dof = int(g.dof)
        if self._dof not in (0, 1):
            raise RuntimeError(f"gripper {type(g).__name__} has {self._dof} DoF; the adapter maps fingers to 0 or 1")
        if self._dof:
            act = int(rb._ref_joint_gripper_actuator_indexes[ARM][0])
            self._g_qadr = int(m.jnt_qposadr[m.actuator_trnid[act, 0]])
            self._g_lo, self._g_hi = (float(x) for x in m.actuator_ctrlrange[act])
        self._g_qpos_idx = np.asarray(rb._ref_gripper_joint_pos_indexes.get(ARM, []) if self._dof else [], int)
        self._closure = self.measured_closure()  # robosuite resets the joints open; command what is there
        R_ft = self.ee_mat()
        self._off_pos = R_ft.T @ (d.site_xpos[self.grip_site] - self.ee_pos())  # m, F/T-site frame (rigid)
        self._off_mat = R_ft.T @ d.site_xmat[self.grip_site].reshape(3, 3)
        self._rs_action = np.zeros(6 + self._dof)
        self._q, self._R, self._rv = np.zeros(4), np.zeros(9), np.zeros(3)
        self.target_pos[:] = self.ee_pos()
        self.target_quat[:] = geo.matrix_to_quat(torch.as_tensor(self.ee_mat())).numpy()
        self.finger_target[:] = self.fingers()
        self.reset_filter()

    # ------------------------------------------------------------------ readings
    def ee_pos(self) -> np.ndarray:
        """(3,) m, F/T site position, world frame (a copy)."""
        return self.data.site_xpos[self.site].copy()

    def ee_mat(self) -> np.ndarray:
        """(3, 3) F/T site rotation, world frame (a copy)."""
        return self.data.site_xmat[self.site].reshape(3, 3).copy()

    def fingers(self) -> np.ndarray:
        """(16,) closure fractions: the gripper's COMMANDED closure on the flexion entries, 0 elsewhere.

        The command, not the joint angle: robosuite's Robotiq 85 is a weak P servo (kp = 20) against its
        linkage springs, so a 30 % command settles at 9 % of the joint range in free air; a hold point built
        from the measured angle would open the gripper. The measured joints are :meth:`gripper_qpos`."""
        out = np.zeros(keys.FINGER_DIM)
        if self._dof:
            out[FLEXION_IDX] = self._closure
        return out

    def measured_closure(self) -> float:
        """The gripper's driven joint, normalized by its actuator range and clipped to [0, 1] (0 without DoF)."""
        if not self._dof:
            return 0.0
        s = (self.data.qpos[self._g_qadr] - self._g_lo) / (self._g_hi - self._g_lo)
        return min(max(float(s), 0.0), 1.0)

    def gripper_qpos(self) -> np.ndarray:
        """(n,) rad, robosuite's gripper joint positions (its ``gripper_qpos`` observable; n = 0 for Wipe)."""
        return self.data.qpos[self._g_qpos_idx].copy()

    def wrench_raw(self) -> np.ndarray:
        """(6,) [F N | τ N·m] BY the environment ON the gripper, world frame, gripper weight removed, unfiltered."""
        return self.ft.raw()

    def wrench(self, frame: str = "world") -> np.ndarray:
        """Filtered wrench (6,) in ``frame``: 'world' or 'ee' (the F/T site frame)."""
        return self.ft.wrench(frame)

    def reset_filter(self) -> None:
        """Start the low-pass filter at the current raw reading (in place)."""
        self.ft.reset()

    def update_wrench_filter(self, dt: float) -> None:
        """Advance the low-pass by one physics step (``WristFT.update``)."""
        self.ft.update(dt)

    # ------------------------------------------------------------------ command
    def command(self, pos: np.ndarray, quat: np.ndarray, fingers: np.ndarray) -> bool:
        """The contract's one command: F/T-site target (pos (3,) m clamped to ``workspace``, quat (4,) w x y z,
        robosuite's world frame) and 16 closure fractions clamped to [0, 1], used by the next physics step's
        :meth:`robosuite_action`. Returns True if the workspace clamp acted; ValueError on NaN/inf or a zero
        quaternion (nothing set)."""
        code = kernels.set_command(*kernels.as_f64(pos, quat, fingers), self._state.buf)
        if code < 0:
            raise ValueError(f"robot command has NaN/inf or a zero quaternion: pos={np.asarray(pos).tolist()}, "
                             f"quat={np.asarray(quat).tolist()}, fingers={np.asarray(fingers).tolist()}")
        return bool(code)
    def robosuite_action(self) -> np.ndarray:
        """The robosuite action for the current targets: [grip-site pos (3) m | rotvec (3) rad, world frame |
        gripper (dof)], and robosuite's gripper state set to the commanded closure (see module docstring)."""
        p, q = np.asarray(self.target_pos, float), np.asarray(self.target_quat, float)
        if p.shape != (3,) or q.shape != (4,) or not (np.isfinite(p).all() and np.isfinite(q).all()):
            raise ValueError(f"robot target must be a finite pos (3,) m and quat (4,) wxyz, got {p} and {q}")
        mujoco.mju_quat2Mat(self._R, q / np.linalg.norm(q))
        R_t = self._R.reshape(3, 3)
        a = self._rs_action
        a[:3] = p + R_t @ self._off_pos
        mujoco.mju_mat2Quat(self._q, (R_t @ self._off_mat).ravel())
        mujoco.mju_quat2Vel(self._rv, self._q, 1.0)  # rotation vector of the grip-site goal
        a[3:6] = self._rv
        if self._dof:
            f = np.asarray(self.finger_target, float)
            if f.shape != (keys.FINGER_DIM,) or not np.isfinite(f).all():
                raise ValueError(f"finger_target must be 16 finite closure fractions, got {f}")
            self._closure = s = min(max(float(f[FLEXION_IDX].mean()), 0.0), 1.0)
            self.gripper.current_action = np.full_like(np.atleast_1d(self.gripper.current_action), 2.0 * s - 1.0,
                                                        dtype=float)
            a[6] = 0.0  # sign(0) = 0: robosuite's rate rule keeps current_action as set
        return a


class RobosuiteSim:
    """A robosuite env behind the interface ``Executor`` expects of our ``TaskSim``."""

    def __init__(self, cfg: RobosuiteConfig, seed: int | None = None):
        os.environ.setdefault("MUJOCO_GL", "egl")
        import robosuite

        self.cfg = cfg
        kw = dict(has_offscreen_renderer=False, use_camera_obs=False, use_object_obs=True)
        kw.update(cfg.robosuite_kwargs)
        # hard_reset=False: reset = sim.reset + robosuite's _reset_internal (no XML reload, ~1.5 s saved);
        # door placement, marker path and joint noise are still resampled every reset.
        self.env = robosuite.make(cfg.task, robots="UR5e", controller_configs=_controller_config(cfg),
                                  control_freq=round(1.0 / keys.PHYSICS_DT), has_renderer=False, ignore_done=True,
                                  hard_reset=False, seed=seed, **kw)
        dt = self.env.sim.model._model.opt.timestep
        if abs(dt - keys.PHYSICS_DT) > 1e-12:
            raise RuntimeError(f"robosuite's physics timestep is {dt} s; admitdiff runs at {keys.PHYSICS_DT} s")
        self.env.reset()
        self.robot = RobosuiteRobot(self.env, cfg)
        self._n = 0

    @property
    def task_name(self) -> str:
        """admitdiff's name of the task (``robosuite:door`` / ``robosuite:wipe``)."""
        return "robosuite:" + self.cfg.task.lower()

    @property
    def model(self) -> mujoco.MjModel:
        return self.env.sim.model._model

    @property
    def data(self) -> mujoco.MjData:
        return self.env.sim.data._data

    def seed(self, seed: int | None) -> None:
        """Re-seed robosuite's generator IN PLACE: its placement sampler, arena and robot share that object."""
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def reset(self) -> None:
        self.env.reset()
        r = self.robot
        r.bind()  # targets = the current pose and gripper closure (robosuite starts its gripper half-commanded)
        # robosuite's reset forwards the model with zero torques, so its F/T reading holds the free-fall
        # inertia of the gripper (0.1-0.3 N): apply the holding command and forward again before the
        # filter starts from that reading.
        r.rs_robot.control(r.robosuite_action(), policy_step=True)
        self.env.sim.forward()
        r.reset_filter()
        self._n = 0
        self.step(int(round(self.cfg.settle_seconds / self.model.opt.timestep)))  # hold the initial pose
        self._n = 0

    def step(self, n: int = 1) -> None:
        """n physics steps (0.002 s each) of robosuite's own substep: step1, robot.control, step2."""
        env, r = self.env, self.robot
        dt = self.model.opt.timestep
        for _ in range(n):
            action = r.robosuite_action()
            env.sim.step1()
            r.rs_robot.control(action, policy_step=True)
            env.sim.step2()
            env.timestep += 1
            env.cur_time += dt
            r.update_wrench_filter(dt)
            self._n += 1
            if self._n % self.cfg.task_check_every == 0:
                env._post_action(action)  # robosuite's own bookkeeping: Wipe wipes markers here

    def run_segment(self, seg: Segment, p: np.ndarray, v: np.ndarray) -> SegmentResult:
        """The contract's policy step as its plain stepwise loop: robosuite's own physics step is Python."""
        return run_segment_stepwise(self, seg, p, v)

    def success(self) -> bool:
        return bool(self.env._check_success())

    def failure(self) -> str | None:
        """robosuite's own early termination (Wipe: arm-table collision, joint limits), if not a success."""
        if self.cfg.task == "Wipe" and not self.success() and self.env._check_terminated():
            return "robosuite early termination (arm collision or joint limit)"
        return None

    def object_state(self) -> np.ndarray:
        """Low-dim object state: robosuite's object observables OBJECT_OBSERVABLES[task], concatenated (world
        frame); Wipe then the next NEXT_DIRT unwiped markers (``dirt_ahead``)."""
        obs = self.env._get_observations(force_update=True)
        parts = [np.atleast_1d(np.asarray(obs[name], dtype=np.float64)) for name in OBJECT_OBSERVABLES[self.cfg.task]]
        if self.cfg.task == "Wipe":
            parts.append(self.dirt_ahead(NEXT_DIRT).ravel())
        return np.concatenate(parts)

    def dirt_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Wipe: (positions (N, 3) m world, wiped (N,) bool) of robosuite's markers in the order the path was laid."""
        env = self.env
        markers = env.model.mujoco_arena.markers
        if getattr(self, "_marker_model", None) is not self.model:   # body ids: once per compiled model
            self._marker_model = self.model
            self._marker_bodies = np.array([env.sim.model.body_name2id(mk.root_body) for mk in markers])
        wiped = set(id(mk) for mk in env.wiped_markers)
        pos = self.data.xpos[self._marker_bodies].astype(np.float64)   # (N, 3) copy
        return pos, np.array([id(mk) in wiped for mk in markers], dtype=bool)

    def dirt_ahead(self, n: int) -> np.ndarray:
        """Wipe: (n, 3) m, world: the first n unwiped markers along the path; the last unwiped one repeated
        when fewer are left, the path's last marker when all are wiped."""
        pos, wiped = self.dirt_positions()
        left = np.flatnonzero(~wiped)
        idx = left[:n] if left.size else np.array([len(pos) - 1])
        return pos[np.concatenate([idx, np.full(n - idx.size, idx[-1])])]

    def check_warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters that fired (name -> count), as ``TaskSim.check_warnings``."""
        from admitdiff.sim.simulator import mujoco_warnings

        return mujoco_warnings(self.data)

    def close(self) -> None:
        self.env.close()


class RobosuiteEnv(ExecutionEnv):
    """robosuite ``Door`` / ``Wipe`` (UR5e), 10 Hz: one action point (28,) per step, 50 physics steps each."""

    def __init__(self, task: str, *, seed: int | None = None, device: str = "cpu",
                 config: RobosuiteConfig | None = None, admittance_overrides: dict | None = None,
                 sim: RobosuiteSim | None = None, end_on_success: bool = True, max_seconds: float | None = None):
        """``task``: "Door" / "Wipe" or "robosuite:door" / "robosuite:wipe". ``sim``: a built RobosuiteSim of
        that task to reuse (a collection worker's; the env then does not close it). ``end_on_success=False``:
        episodes run on after success (demonstrations). ``max_seconds``: time limit (default the config's)."""
        super().__init__(device=device, end_on_success=end_on_success, seed=seed)
        task = robosuite_name(task)
        cfg = sim.cfg if sim is not None else config if config is not None else RobosuiteConfig.load(task)
        if cfg.task != task:
            raise ValueError(f"config is for {cfg.task!r}, env asked for {task!r}")
        self.cfg, self._owns_sim = cfg, sim is None
        self.sim = sim if sim is not None else RobosuiteSim(cfg, seed=seed)
        self.task_name = self.sim.task_name
        adm = AdmittanceConfig.from_dict(cfg.admittance, admittance_overrides)
        self.executor = Executor(self.sim, adm)  # the mode is ChunkExecution's
        seconds = cfg.episode_seconds if max_seconds is None else float(max_seconds)
        self.max_steps = int(round(seconds / keys.POLICY_DT))
        self.params: dict[str, float] = {}   # no hidden world parameters of ours (robosuite draws its own)
        self._make_specs()

    def _finger_spec(self):
        return Bounded(low=0.0, high=1.0, shape=(keys.FINGER_DIM,), dtype=torch.float64)

    def _extra_specs(self) -> dict:
        if self.sim.robot._dof:
            return {GRIPPER_QPOS: Unbounded(shape=self.sim.robot.gripper_qpos().shape, dtype=torch.float64)}
        return {}

    def _extra_obs(self) -> dict[str, torch.Tensor]:
        r = self.sim.robot
        return {GRIPPER_QPOS: torch.as_tensor(r.gripper_qpos())} if r._dof else {}

    def _reset_world(self, seed: int) -> None:
        self.sim.seed(seed)   # robosuite's own generator: door placement, dirt path, joint noise
        self.sim.reset()


def make_robosuite_env(task: str, *, mode: str, action_horizon: int, **kw):
    """robosuite ``task`` ("Door" / "Wipe" or "robosuite:door" / "robosuite:wipe", UR5e) on admitdiff's one
    execution path:
    ``TransformedEnv(RobosuiteEnv(task), ChunkExecution(mode=mode, action_horizon=action_horizon))``.

    ``kw`` go to :class:`RobosuiteEnv` (seed, config, admittance_overrides, device).
    """
    from torchrl.envs import TransformedEnv

    from admitdiff.envs.transforms import ChunkExecution

    transform = ChunkExecution(mode=mode, action_horizon=action_horizon)
    return TransformedEnv(RobosuiteEnv(task, **kw), transform)

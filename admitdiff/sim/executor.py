"""The 500 Hz execution of 10 Hz chunk points: interpolate, bend by the measured force, track.

One call of :meth:`Executor.execute` is one policy step (0.1 s = 50 physics steps). It interpolates from
the previous desired point (reached at the end of the previous step) to the new point (reached at the end
of this one): interp1d for position, fingers and force, Slerp for rotation (``control.interpolate``).
In ``admittance`` mode every physics step runs the admittance law (``control.admittance``) against the live,
filtered F/T reading, and the compliant point is what the arm tracks; in ``position`` mode (the paper's
"w/o FC" ablation) the arm tracks the interpolated pose and F_d is ignored. The safety limits (deviation,
speed, and the force limit's back-off along F, ``conf/task/<task>.yaml``) act in BOTH modes, as a real
arm's protective limits do whatever its controller: the force tables compare controllers, not safety
settings (``control.admittance_numba.apply_limits``).

This is the single implementation of the execution loop: the TorchRL transform (``envs``), the scripted
demonstrators and teleoperation all call it. It drives any robot of the contract ``sim.contract``
(readings, limits and one command call; the robot clamps to its workspace and finger range) and keeps its
own state: the compliant point p (m) and its velocity (m/s), float64 numpy.

Speed: per policy step the executor makes two compiled calls, the segment's interpolation and the sim's
``run_segment`` (the contract's one call per policy step: law, command and physics for all 50 substeps; our
MuJoCo sims run them in one compiled loop that calls MuJoCo's C ``mj_step``), no torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from admitdiff import keys
from admitdiff.control import admittance_numba as anb
from admitdiff.control.admittance import AdmittanceConfig, feedforward_weight
from admitdiff.sim.contract import FLAG_NAMES, ExecutionSim, Segment

MODES = ("admittance", "position")

# (start, stop) of each block of the action layout, for the compiled interpolation
_SLICES = tuple(np.array([s.start, s.stop], np.int64) for s in
                (keys.ACTION_POS, keys.ACTION_ROT6D, keys.ACTION_FINGERS, keys.ACTION_FORCE))


@dataclass
class StepTrace:
    """Per-physics-step traces of one policy step, world frame. Each (n_sub, 3) unless noted."""

    force: np.ndarray          # N, measured F (filtered), FORCE SIGN of keys.py
    force_desired: np.ndarray  # N, interpolated F_d
    pos_cmd: np.ndarray        # m, commanded point (after admittance and limits)
    pos_desired: np.ndarray    # m, interpolated p_d
    pos: np.ndarray            # m, actual EE position
    limits: dict[str, int]     # how many substeps each safety limit acted


class Executor:
    """Executes chunk points on an ``ExecutionSim`` (``TaskSim``, ``RobotSim``, robosuite's) with one
    admittance law (its state: ``point_m`` (3,) m and ``velocity_m_s`` (3,) m/s, world frame; with
    ``feedforward_cutoff_hz`` also the low-passed desired velocity ``feedforward_m_s`` (3,) m/s)."""

    def __init__(self, sim: ExecutionSim, admittance: AdmittanceConfig, mode: str = "admittance",
                 substeps: int = keys.SUBSTEPS):
        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        self.sim, self.mode, self.substeps = sim, mode, int(substeps)
        self.config = admittance
        dt = sim.robot.control_dt_s
        # substep k ends at (k + 1) dt: the new point is reached at the end of the policy step
        self._t = np.arange(1, self.substeps + 1, dtype=np.float64) * dt
        self._t_end = float(self.substeps * dt)
        a = admittance
        self._law = anb.pack_law(a.mass, a.damping, a.stiffness, a.dt, a.max_deviation_m, a.max_speed_m_s,
                                 a.force_limit_n)
        # the desired velocity's low-pass (AdmittanceConfig.feedforward_cutoff_hz), one update per policy step
        self._ff_weight = feedforward_weight(a.feedforward_cutoff_hz, self._t_end)
        self.point_m, self.velocity_m_s, self.feedforward_m_s = np.zeros(3), np.zeros(3), np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """Start from the robot's current pose: the desired point = the current EE pose, fingers, zero force."""
        self.last_point = self.current_point()
        self.point_m[:] = self.sim.robot.ee_pos()
        self.velocity_m_s[:] = 0.0
        self.feedforward_m_s[:] = 0.0  # the robot starts at rest

    def current_point(self) -> np.ndarray:
        """(28,) the action that would hold the robot where it is (measured pose, finger positions, F)."""
        r = self.sim.robot
        a = np.zeros(keys.ACTION_DIM)
        R = np.asarray(r.ee_mat())
        a[keys.ACTION_POS] = r.ee_pos()
        a[keys.ACTION_ROT6D] = np.concatenate([R[:, 0], R[:, 1]])  # rotation6d: the first two columns
        a[keys.ACTION_FINGERS] = r.fingers()
        a[keys.ACTION_FORCE] = r.wrench()[:3]
        return a

    def _desired(self, point: np.ndarray) -> tuple[np.ndarray, ...]:
        """The segment from the last point to ``point`` at the substep times (compiled twin of
        ``control.interpolate``): p_d (n, 3) m, v_d (3,) m/s, quat (n, 4), fingers (n, 16), F_d (n, 3) N."""
        n = self.substeps
        p_d, v_d, quat, fingers, f_d = np.empty((n, 3)), np.empty(3), np.empty((n, 4)), np.empty((n, 16)), np.empty((n, 3))
        anb.segment(self.last_point, point, self._t, self._t_end, *_SLICES, p_d, v_d, quat, fingers, f_d)
        return p_d, v_d, quat, fingers, f_d

    def execute(self, point: np.ndarray) -> StepTrace:
        """Run one policy step toward ``point`` (28,). NaN or a wrong shape raises before any physics step."""
        # a COPY: the point is kept as the next step's first knot, and a caller's buffer may be reused (a
        # ParallelEnv worker's shared-memory action is overwritten by the next action before the next call;
        # keeping a view made every step interpolate from the new point to itself, with zero feed-forward)
        point = np.array(point, dtype=np.float64, copy=True)
        if point.shape != (keys.ACTION_DIM,):
            raise ValueError(f"action point must have shape ({keys.ACTION_DIM},) = "
                             f"[pos 3 | rot6d 6 | fingers 16 | force 3], got {point.shape}")
        if not np.isfinite(point).all():
            raise ValueError(f"action point contains NaN/inf (first at index {int(np.argmin(np.isfinite(point)))})")
        p_d, v_d, quats, fingers, f_d = self._desired(point)
        admit = self.mode == "admittance"
        if admit and self._ff_weight != 1.0:  # AdmittanceConfig.feedforward_cutoff_hz: low-passed p_dot_d
            self.feedforward_m_s += self._ff_weight * (v_d - self.feedforward_m_s)
            v_d = self.feedforward_m_s.copy()
        seg = Segment(p_d, v_d, quats, fingers, f_d, self._law, self.config.dt, admit)
        # the contract's one call per step; in position mode (p, v) is the commanded point, p_d itself
        # wherever no safety limit acts (control.admittance_numba.position_step)
        out = self.sim.run_segment(seg, self.point_m, self.velocity_m_s)
        limits = dict(zip(FLAG_NAMES, (int(x) for x in out.flags)))
        self.last_point = point
        return StepTrace(force=out.force, force_desired=f_d, pos_cmd=out.pos_cmd, pos_desired=p_d, pos=out.pos,
                         limits=limits)

"""The 500 Hz execution of 10 Hz chunk points: interpolate, bend by the measured force, track.

One call of :meth:`Executor.execute` is one policy step (0.1 s = 50 physics steps). It interpolates from
the previous desired point (reached at the end of the previous step) to the new point (reached at the end
of this one): interp1d for position, fingers and force, Slerp for rotation (``control.interpolate``).
In ``admittance`` mode every physics step runs the admittance law (``control.admittance``) against the live,
filtered F/T reading, and the compliant point is what the arm tracks; in ``position`` mode (the paper's
"w/o FC" ablation) the arm tracks the interpolated pose and F_d is ignored.

This is the single implementation of the execution loop: the TorchRL transform (``envs``), the scripted
demonstrators and teleoperation all call it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.control import admittance_numba
from admitdiff.control.admittance import AdmittanceConfig, AdmittanceController
from admitdiff.control.interpolate import Chunk, interpolate
from admitdiff.sim import kernels

MODES = ("admittance", "position")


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
    """Executes chunk points on a ``TaskSim``/``RobotSim`` with one admittance controller (batch of 1)."""

    def __init__(self, sim, admittance: AdmittanceConfig, mode: str = "admittance",
                 substeps: int = keys.SUBSTEPS):
        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        self.sim, self.mode, self.substeps = sim, mode, int(substeps)
        self.config = admittance
        self.controller = AdmittanceController(admittance, batch_size=1, dtype=torch.float64)
        dt = sim.model.opt.timestep
        # substep k ends at (k + 1) dt: the new point is reached at the end of the policy step
        self._t = torch.arange(1, self.substeps + 1, dtype=torch.float64) * dt
        self._t_end = float(self.substeps * dt)
        # the 500 Hz loop runs the compiled single-env step of the same law (control.admittance_numba);
        # the torch controller holds the state between policy steps and is the batched/differentiable reference
        mass, damping, stiffness = (g.reshape(-1, 3)[0].numpy() for g in self.controller.gains)
        self._coef = admittance_numba.coefficients(mass, damping, stiffness, admittance.dt)
        self._lim = admittance_numba.limits(admittance.max_deviation_m, admittance.max_speed_m_s,
                                            admittance.force_limit_n)
        self.reset()

    def reset(self) -> None:
        """Start from the robot's current pose: the desired point = the current EE pose, fingers, zero force."""
        r = self.sim.robot
        self.last_point = self.current_point()
        self.controller.reset(None, torch.as_tensor(r.ee_pos().copy(), dtype=torch.float64).view(1, 3))

    def current_point(self) -> np.ndarray:
        """(28,) the action that would hold the robot where it is (measured pose, finger positions, F)."""
        r = self.sim.robot
        a = np.zeros(keys.ACTION_DIM)
        a[keys.ACTION_POS] = r.ee_pos()
        a[keys.ACTION_ROT6D] = geo.matrix_to_rotation6d(torch.as_tensor(r.ee_mat().copy())).numpy()
        a[keys.ACTION_FINGERS] = r.fingers()
        a[keys.ACTION_FORCE] = r.wrench()[:3]
        return a

    def execute(self, point: np.ndarray) -> StepTrace:
        """Run one policy step toward ``point`` (28,). NaN or a wrong shape raises before any physics step."""
        # a COPY: the point is kept as the next step's first knot, and a caller's buffer may be reused (a
        # ParallelEnv worker's shared-memory action is overwritten by the next action before the next call;
        # keeping a view made every step interpolate from the new point to itself, with zero feed-forward)
        point = np.array(point, dtype=np.float64, copy=True)
        if point.shape != (keys.ACTION_DIM,):
            raise ValueError(f"action point must have shape ({keys.ACTION_DIM},) = "
                             f"[pos 3 | rot6d 6 | fingers 16 | force 3], got {point.shape}")
        knots = torch.as_tensor(np.stack([self.last_point, point]))[None]  # (1, 2, 28)
        chunk = Chunk.from_action(knots, t0=0.0, dt=self._t_end)           # validates NaN / shapes
        des = interpolate(chunk, self._t)                                  # (1, 50, ·)
        p_d, v_d, a_d = des.pos[0], des.vel[0], des.acc[0]                 # (50, 3)
        f_d = des.force[0]
        quats = des.quat[0].numpy()
        lo_f, hi_f = self.sim.robot.finger_range[:, 0], self.sim.robot.finger_range[:, 1]
        fingers = np.clip(des.fingers[0].numpy(), lo_f, hi_f)

        sim, r, ctrl = self.sim, self.sim.robot, self.controller
        n = self.substeps
        tr_f, tr_cmd, tr_pos = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        flags = np.zeros(3, np.int64)
        ws = 0
        admit = self.mode == "admittance"
        p_d_np, v_d_np, a_d_np, f_d_np = p_d.numpy(), v_d.numpy(), a_d.numpy(), f_d.numpy()
        p, v = ctrl.p[0].numpy().copy(), ctrl.v[0].numpy().copy()
        cf, cd, cs = self._coef
        dt, lim = self.config.dt, self._lim
        lo, hi = r.lo, r.hi
        f_now = r._wrench_filt  # filtered wrench, updated in place after every physics step
        ee = r.data.site_xpos[r.site]
        for k in range(n):
            tr_f[k] = f_now[:3]
            if admit:
                if not admittance_numba.step(p, v, f_now[:3], f_d_np[k], p_d_np[k], v_d_np[k], a_d_np[k],
                                             cf, cd, cs, dt, lim, flags):
                    raise FloatingPointError(f"admittance state became non-finite (F={f_now[:3]}, p_d={p_d_np[k]})")
                cmd = p.copy()
            else:
                cmd = p_d_np[k].copy()
            ws += kernels.clamp_box(cmd, lo, hi)
            r.target_pos = cmd
            r.target_quat = quats[k]
            r.finger_target = fingers[k]
            tr_cmd[k] = cmd
            sim.step(1)
            tr_pos[k] = ee
        if admit:
            ctrl.p[0] = torch.from_numpy(p)
            ctrl.v[0] = torch.from_numpy(v)
        else:  # position mode: the compliant point follows p_d, so a switch to admittance starts there
            ctrl.p[0] = torch.from_numpy(p_d_np[-1])
            ctrl.v[0] = 0.0
        limits = {"deviation_clamped": int(flags[0]), "speed_clamped": int(flags[1]),
                  "force_limited": int(flags[2]), "workspace_clamped": int(ws)}
        self.last_point = point
        return StepTrace(force=tr_f, force_desired=f_d.numpy().copy(), pos_cmd=tr_cmd,
                         pos_desired=p_d.numpy().copy(), pos=tr_pos, limits=limits)

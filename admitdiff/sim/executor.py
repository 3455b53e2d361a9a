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
from admitdiff.control.admittance import AdmittanceConfig, AdmittanceController
from admitdiff.control.interpolate import Chunk, interpolate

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
        self._F = torch.zeros(1, 3, dtype=torch.float64)
        self.reset()

    def reset(self) -> None:
        """Start from the robot's current pose: the desired point = the current EE pose, fingers, zero force."""
        r = self.sim.robot
        self.last_point = self.current_point()
        self.controller.reset(torch.as_tensor(r.ee_pos().copy(), dtype=torch.float64).view(1, 3))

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
        point = np.asarray(point, dtype=np.float64)
        if point.shape != (keys.ACTION_DIM,):
            raise ValueError(f"action point must have shape ({keys.ACTION_DIM},) = "
                             f"[pos 3 | rot6d 6 | fingers 16 | force 3], got {point.shape}")
        knots = torch.as_tensor(np.stack([self.last_point, point]))[None]  # (1, 2, 28)
        chunk = Chunk.from_action(knots, t0=0.0, dt=self._t_end)           # validates NaN / shapes
        des = interpolate(chunk, self._t)                                  # (1, 50, ·)
        p_d, v_d, a_d = des.pos[0], des.vel[0], des.acc[0]                 # (50, 3)
        f_d = des.force[0]
        quats = des.quat[0].numpy()
        fingers = des.fingers[0].numpy()

        sim, r, ctrl = self.sim, self.sim.robot, self.controller
        n = self.substeps
        tr_f, tr_cmd, tr_pos = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        limits = {"deviation_clamped": 0, "speed_clamped": 0, "force_limited": 0, "workspace_clamped": 0}
        F = self._F
        admit = self.mode == "admittance"
        for k in range(n):
            f_now = r.wrench()[:3]
            tr_f[k] = f_now
            if admit:
                F[0] = torch.from_numpy(f_now)
                p, info = ctrl.step(F, p_d[k:k + 1], v_d[k:k + 1], a_d[k:k + 1], f_d[k:k + 1])
                cmd = p[0].numpy()
                for key, flag in info.items():
                    if bool(flag[0]):
                        limits[key] += 1
            else:
                cmd = p_d[k].numpy()
            clipped = np.clip(cmd, r.lo, r.hi)
            if not np.array_equal(clipped, cmd):
                limits["workspace_clamped"] += 1
            r.target_pos = clipped
            r.target_quat = quats[k]
            r.finger_target = np.clip(fingers[k], r.finger_range[:, 0], r.finger_range[:, 1])
            tr_cmd[k] = clipped
            sim.step(1)
            tr_pos[k] = r.ee_pos()
        self.last_point = point
        return StepTrace(force=tr_f, force_desired=f_d.numpy().copy(), pos_cmd=tr_cmd,
                         pos_desired=p_d.numpy().copy(), pos=tr_pos, limits=limits)

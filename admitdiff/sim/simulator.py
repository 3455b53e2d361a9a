"""``RobotSim``: one scene (model + data) with its robot, cameras and home pose, for tasks and tools."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from admitdiff.sim import kernels
from admitdiff.sim.contract import Segment, SegmentResult, new_result, nonfinite_error
from admitdiff.sim.robot import Robot, RobotConfig, TargetError
from admitdiff.sim.scene import HOME_ARM_QPOS, HOME_EE_POS, HOME_EE_QUAT, SceneConfig, build_model


class RobotSim:
    """Arm + hand + table (+ task extras from ``scene_cfg.extras``), stepped at 500 Hz."""

    def __init__(self, scene_cfg: SceneConfig | None = None, robot_cfg: RobotConfig | None = None,
                 render: bool = True):
        self.scene_cfg = scene_cfg or SceneConfig()
        self.model = build_model(self.scene_cfg)
        self.data = mujoco.MjData(self.model)
        self.robot = Robot(self.model, self.data, robot_cfg)
        self.home_qpos = self.robot.solve_ik(HOME_EE_POS, HOME_EE_QUAT, seed=HOME_ARM_QPOS)
        self.cameras = None
        if render and self.scene_cfg.cameras:
            from admitdiff.sim.render import Cameras  # EGL only when images are wanted

            self.cameras = Cameras(self.model, self.scene_cfg.cameras, self.scene_cfg.image_size)
        self.reset_home()

    def reset_home(self, arm_qpos: np.ndarray | None = None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.robot.set_arm_qpos(self.home_qpos if arm_qpos is None else arm_qpos)

    def step(self, n: int = 1) -> None:
        self.robot.step(n)

    def run_segment(self, seg: Segment, p: np.ndarray, v: np.ndarray) -> SegmentResult:
        """The contract's policy step (``sim.contract.ExecutionSim.run_segment``) in compiled calls
        (``kernels.run_segment``): one for the whole step, or one more after each physics step whose task
        gate asks for the hook's Python part (:meth:`_physics_event`)."""
        m, d, r = self.model, self.data, self.robot
        ctl, ft, alpha = r.kernel_args(m.opt.timestep)
        gate, gate_st = self._physics_gate()
        out = new_result(seg.pos.shape[0])
        args = (seg.admit, seg.law, seg.law_dt, (seg.pos, seg.vel, seg.quat, seg.fingers, seg.force, p, v),
                (out.force, out.pos_cmd, out.pos), out.flags, ctl, ft, alpha)
        head = (kernels.mj_step_c(), m._address, d._address, gate, gate_st, self._mj_views())
        k = 0
        while True:
            k, code = kernels.run_segment(*head, k, *args)
            if code == kernels.SEG_DONE:
                return out
            if code == kernels.SEG_GATE:
                self._physics_event()
            elif code == kernels.SEG_NONFINITE:
                raise nonfinite_error(r.wrench(), seg.pos[k])
            else:
                raise TargetError(f"robot command has NaN/inf or a zero quaternion: pos={out.pos_cmd[k].tolist()}, "
                                  f"quat={seg.quat[k].tolist()}, fingers={seg.fingers[k].tolist()}")

    _views = None

    def _mj_views(self) -> tuple:
        """(qpos, sensordata, eq_active as uint8, xpos, xmat): the MjData arrays a task gate reads (bound once)."""
        if self._views is None:
            d = self.data
            self._views = (d.qpos, d.sensordata, d.eq_active.view(np.uint8), d.xpos, d.xmat)
        return self._views

    _NO_STATE = np.zeros(1)

    def _physics_gate(self) -> tuple:
        """(gate C function, its state array) run after every physics step of ``run_segment``: none here."""
        return kernels.gate_function_none(), self._NO_STATE

    def _physics_event(self) -> None:
        """The Python part of the per-step hook, when the gate asked for it: none here."""

    def render(self) -> dict[str, np.ndarray]:
        if self.cameras is None:
            return {}
        return self.cameras.render(self.data)

    def raw_step_rate(self, n: int = 2000) -> float:
        """mj_step alone on a copy of the current state, steps/s (for benchmarks)."""
        d = mujoco.MjData(self.model)
        mujoco.mj_copyData(d, self.model, self.data)
        t = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(self.model, d)
        return n / (time.perf_counter() - t)

    def check_warnings(self) -> dict[str, int]:
        """MuJoCo runtime warnings raised so far (name -> count); empty when clean."""
        return mujoco_warnings(self.data)

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()


def mujoco_warnings(data: mujoco.MjData) -> dict[str, int]:
    """MuJoCo's runtime warning counters of ``data`` that fired (name -> count); empty when clean."""
    return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}

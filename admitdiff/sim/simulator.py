"""``RobotSim``: one scene (model + data) with its robot, cameras and home pose, for tasks and tools."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from admitdiff.sim.robot import Robot, RobotConfig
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
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()

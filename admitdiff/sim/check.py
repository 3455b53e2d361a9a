"""``admitdiff check-sim``: build the scene, step it with random small targets, render, report rates."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from admitdiff.sim.scene import HOME_EE_POS, HOME_EE_QUAT, SceneConfig
from admitdiff.sim.simulator import RobotSim


def check_sim(out_dir: str | Path = "outputs/check-sim", seconds: float = 2.0, image_size: int = 96,
              seed: int = 0, n_frames: int = 20) -> dict:
    """Returns (and the CLI prints) a JSON-able report. Raises if the sim goes NaN or warns."""
    import imageio.v3 as iio

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sim = RobotSim(SceneConfig(image_size=image_size))
    rest_wrench = sim.robot.wrench_raw()
    raw_rate = sim.raw_step_rate()

    n_steps = int(round(seconds / sim.model.opt.timestep))
    t0 = time.perf_counter()
    for k in range(n_steps):
        if k % 50 == 0:  # a new random small target at the 10 Hz policy rate
            sim.robot.set_ee_target(HOME_EE_POS + rng.uniform(-0.03, 0.03, 3), HOME_EE_QUAT)
            sim.robot.set_finger_targets(rng.uniform(0.0, 0.4, 16))
        sim.step()
    loop_rate = n_steps / (time.perf_counter() - t0)
    if not np.all(np.isfinite(sim.data.qpos)):
        raise RuntimeError("simulation diverged (NaN in qpos)")

    frames = sim.render()  # warm-up
    t0 = time.perf_counter()
    for _ in range(n_frames):
        frames = sim.render()
    fps = n_frames * max(len(frames), 1) / (time.perf_counter() - t0)
    images = {}
    for cam, img in frames.items():
        path = out / f"{cam}.png"
        iio.imwrite(path, img.transpose(1, 2, 0))
        images[cam] = str(path)

    # settle at home and read the F/T sensor at rest
    sim.reset_home()
    sim.step(250)
    report = {
        "mj_step_per_s": round(raw_rate, 1),
        "control_loop_steps_per_s": round(loop_rate, 1),
        "control_loop_ratio": round(loop_rate / raw_rate, 3),
        "render_frames_per_s": round(fps, 1),
        "image_size": image_size,
        "images": images,
        "ft_at_rest_world": {"force_N": np.round(sim.robot.wrench()[:3], 4).tolist(),
                             "torque_Nm": np.round(sim.robot.wrench()[3:], 4).tolist()},
        "ft_at_reset_world_unfiltered_N": np.round(rest_wrench[:3], 4).tolist(),  # before any step
        "sim_seconds": seconds,
        "mujoco_warnings": sim.check_warnings(),
    }
    sim.close()
    (out / "check_sim.json").write_text(json.dumps(report, indent=2))
    return report

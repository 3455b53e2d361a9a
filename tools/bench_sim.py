"""Benchmark the simulation: raw mj_step vs. the shipped control loop (IK + actuator targets at 500 Hz).

Prints JSON. Both numbers come from one run on the same state, so their ratio is meaningful on a
shared, noisy machine. Tasks that are implemented are benchmarked too (their scene, their loop).

    python tools/bench_sim.py [--steps 3000] [--tasks door drawer]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import mujoco
import torch


def _loop_rate(sim, steps: int) -> float:
    t = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - t)


def bench_scene(sim, steps: int, repeats: int = 3) -> dict:
    # interleave raw and loop measurements so background load hits both alike; keep the best of each
    raw, loop = [], []
    for _ in range(repeats):
        raw.append(sim.raw_step_rate(steps))
        loop.append(_loop_rate(sim, steps))
    r, l = max(raw), max(loop)
    return {"mj_step_per_s": round(r, 1), "control_loop_steps_per_s": round(l, 1), "ratio": round(l / r, 3),
            "ncon": int(sim.data.ncon)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--tasks", nargs="*", default=None, help="tasks to include (default: all implemented)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from admitdiff import keys
    from admitdiff.sim.scene import SceneConfig
    from admitdiff.sim.simulator import RobotSim

    out = {"machine": platform.processor() or platform.machine(), "mujoco": mujoco.__version__, "results": {}}
    sim = RobotSim(SceneConfig(cameras=()), render=False)
    sim.step(100)
    out["results"]["robot_scene"] = bench_scene(sim, args.steps)
    from admitdiff.sim.tasks.base import TaskSim, task_class

    for task in args.tasks if args.tasks is not None else keys.TASKS:
        try:
            task_class(task)
        except NotImplementedError as e:
            out["results"][task] = {"skipped": str(e)}
            continue
        tsim = TaskSim(task, render=False, cameras=())
        tsim.reset(seed=0)
        tsim.step(100)
        out["results"][task] = bench_scene(tsim, args.steps)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

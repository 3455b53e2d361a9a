"""Benchmark the cameras' frame cost per task, with MuJoCo's 4x multisampling (what the scenes render with) and
without it, and how much switching it off changes what a policy sees.

Prints JSON. Per task: its cameras (``conf/task/<task>.yaml``) at the task's image size, after ``reset(seed)``;
ms per frame (``admitdiff.sim.render.Cameras.render``: scene update, draw, read-back) for
``vis.quality.offsamples`` 4 (MuJoCo's default, every scene here) and 0, each timed ``--frames`` times per
camera in one process, in the order given by ``--order`` (repeat a setting to see the drift of a shared
machine), and the mean absolute uint8 difference of the two settings' frames (0-255 scale).

    python tools/bench_render.py [--tasks draw insertion] [--frames 200] [--order 4 0 4]
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _frames(sim, samples: int, size: int, cameras: tuple[str, ...], n: int) -> tuple[float, dict]:
    """(ms per frame, the last frames) of the task's cameras rendered with ``samples`` multisamples."""
    from admitdiff.sim.render import Cameras

    sim.model.vis.quality.offsamples = samples          # read when the renderer's GL context is made
    cams = Cameras(sim.model, cameras, size)
    try:
        frames = cams.render(sim.data)                   # warm-up: the context's first frame
        t0 = time.perf_counter()
        for _ in range(n):
            frames = cams.render(sim.data)
        return 1e3 * (time.perf_counter() - t0) / (n * len(cameras)), frames
    finally:
        cams.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=None)
    ap.add_argument("--frames", type=int, default=200, help="frames per camera and setting")
    ap.add_argument("--order", nargs="*", type=int, default=[4, 0, 4], help="multisample settings, timed in order")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import numpy as np

    from admitdiff import keys
    from admitdiff.sim.tasks.base import TaskSim

    out = {"frames": args.frames, "order": args.order, "seed": args.seed, "results": {}}
    for task in args.tasks or list(keys.TASKS):
        sim = TaskSim(task, render=False)
        sim.reset(seed=args.seed)
        cameras, size = tuple(sim.task.cfg.cameras), int(sim.task.cfg.image_size)
        timed, frames = {}, {}
        for samples in args.order:
            ms, frames[samples] = _frames(sim, samples, size, cameras, args.frames)
            timed.setdefault(samples, []).append(round(ms, 3))
        cell = {"cameras": list(cameras), "image_size": size,
                "ms_per_frame": {str(k): v for k, v in timed.items()}}
        if 4 in frames and 0 in frames:
            diff = [np.abs(frames[4][c].astype(int) - frames[0][c].astype(int)) for c in cameras]
            cell["mean_abs_diff_uint8"] = round(float(np.mean([d.mean() for d in diff])), 3)
            cell["pixels_changed_over_20_frac"] = round(float(np.mean([(d.max(axis=0) > 20).mean() for d in diff])), 4)
            cell["speedup_without_multisampling"] = round(min(timed[4]) / min(timed[0]), 2)
        out["results"][task] = cell
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

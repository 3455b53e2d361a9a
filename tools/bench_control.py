"""Benchmark the 500 Hz control path on CPU; prints JSON.

Measured in ONE run, torch threads = 1:
    env            per task (all five by default): the full TorchRL env step through ChunkExecution in
                   admittance mode (a chunk of 8 hold points = 400 physics steps) as physics steps/s, raw
                   ``mj_step`` of the same scene and state (a copy of its MjData) as steps/s, and their ratio
                   (the issue's target: >= 0.7). The two are timed alternately, so a busy machine slows both.
    executor       per task: ``Executor.execute`` alone (no env layer), physics steps/s and its ratio to raw:
                   what the env layer costs is the difference
    torch_reference  the batched torch reference of the law (``control.admittance.admittance_step``) and of
                   the interpolation (``control.interpolate``) for 1 and 64 envs, env-steps/s (one env-step =
                   one 2 ms substep of one env): what gain tuning pays, and why the sim loop uses the twins
    numba_step     the compiled single-env law step the sim loop uses (``control.admittance_numba.step``)
Each figure is the best of ``--repeats`` timed loops, by wall clock ("wall") and by this process's CPU time
("cpu", robust to other jobs time-slicing a shared machine; the ratios use it); "load_avg_1min" says how busy
the machine was.

    python tools/bench_control.py [--repeats 7] [--tasks drawer door ...] [--seconds 0.3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Callable

import numpy as np
import torch

from admitdiff import keys
from admitdiff.keys import ACTION_DIM, ACTION_POS, ACTION_ROT6D, PHYSICS_DT, POLICY_DT, SUBSTEPS

CHUNK = 8  # points per env step in the env benchmark


def _timed(fn: Callable[[], None]) -> tuple[float, float]:
    """(wall s, this process's CPU s) of one call."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def _best_rate(fn: Callable[[], None], work_per_call: int, seconds: float, repeats: int) -> dict[str, float]:
    """Best (max) units of work per second over ``repeats`` loops of about ``seconds`` each."""
    t0 = time.perf_counter()
    n_cal = 0
    while time.perf_counter() - t0 < 0.05 or n_cal < 3:  # warm-up + calibration
        fn()
        n_cal += 1
    n = max(3, int(seconds / ((time.perf_counter() - t0) / n_cal)))
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        wall, cpu = _timed(lambda: [fn() for _ in range(n)])
        best_wall = max(best_wall, n * work_per_call / wall)
        best_cpu = max(best_cpu, n * work_per_call / max(cpu, 1e-9))
    return {"wall": round(best_wall), "cpu": round(best_cpu)}


def _bench_torch_reference(B: int, seconds: float, repeats: int) -> dict[str, dict[str, float]]:
    from admitdiff.control.admittance import admittance_step, step_coefficients
    from admitdiff.control.interpolate import Chunk, interpolate, query_times

    dtype = torch.float64
    gen = torch.Generator().manual_seed(0)
    action = torch.randn(B, CHUNK, ACTION_DIM, generator=gen, dtype=dtype) * 0.1
    action[..., ACTION_POS] = 0.4 + 0.003 * action[..., ACTION_POS]
    action[..., ACTION_ROT6D] = torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=dtype) + 0.05 * action[..., ACTION_ROT6D]
    tq = query_times(torch.zeros(B, dtype=dtype), SUBSTEPS, PHYSICS_DT, dtype=dtype)  # (B, 50)
    out = {"interpolate": _best_rate(lambda: interpolate(Chunk.from_action(action, 0.0, POLICY_DT), tq),
                                     B * SUBSTEPS, seconds, repeats)}
    g = lambda x: torch.full((3,), x, dtype=dtype)  # noqa: E731  (drawer gains and limits)
    coef = step_coefficients(g(6.0), g(550.0), g(3000.0), PHYSICS_DT, 0.03, 0.3, 30.0)
    p, v, zeros = torch.zeros(B, 3, dtype=dtype), torch.zeros(B, 3, dtype=dtype), torch.zeros(B, 3, dtype=dtype)
    force = torch.randn(B, 3, generator=gen, dtype=dtype)  # inside every limit: the usual case
    out["admittance_step"] = _best_rate(lambda: admittance_step(p, v, force, zeros, zeros, zeros, None, coef,
                                                                skip_inactive=True), B, seconds, repeats)
    return out


def _bench_numba(seconds: float, repeats: int) -> dict[str, float]:
    from admitdiff.control import admittance_numba as anb

    cf, cd, cs = anb.coefficients([6.0] * 3, [550.0] * 3, [3000.0] * 3, PHYSICS_DT)
    lim = anb.limits(0.05, 0.5, 60.0)
    p, v, z, flags = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3, np.int64)
    f = np.array([0.0, 0.0, 1.0])
    anb.step(p, v, f, z, z, z, z, cf, cd, cs, PHYSICS_DT, lim, flags)  # compile

    def run() -> None:
        for _ in range(1000):
            anb.step(p, v, f, z, z, z, z, cf, cd, cs, PHYSICS_DT, lim, flags)

    return _best_rate(run, 1000, seconds, repeats)


def _raw_steps(model, data, n: int) -> Callable[[], None]:
    """``n`` bare mj_step calls on a copy of ``data`` (the same scene and state, the original untouched)."""
    import mujoco

    d = mujoco.MjData(model)

    def run() -> None:
        mujoco.mj_copyData(d, model, data)
        for _ in range(n):
            mujoco.mj_step(model, d)

    return run


def _alternate(fns: dict[str, Callable[[], None]], repeats: int) -> dict[str, tuple[float, float]]:
    """Best (wall, cpu) seconds of each function, timed in turn ``repeats`` times (a busy spell hits all)."""
    best = {k: (np.inf, np.inf) for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            w, c = _timed(fn)
            best[k] = (min(best[k][0], w), min(best[k][1], c))
    return best


def _bench_task(task: str, repeats: int) -> dict[str, float]:
    """Env step through ChunkExecution, Executor.execute alone and raw mj_step, physics steps/s, alternated."""
    from admitdiff.envs import make_env

    env = make_env(task, mode="admittance", action_horizon=CHUNK, low_dim=True, seed=0)
    td = env.reset()
    base = env.base_env
    ex, sim = base.executor, base.sim
    hold = torch.as_tensor(ex.current_point()).expand(CHUNK, ACTION_DIM).clone()
    td["action"] = hold
    env.step(td)  # warm-up (numba compile, allocations)
    point = ex.current_point()
    n = CHUNK * SUBSTEPS
    best = _alternate({"env": lambda: env.step(td), "executor": lambda: [ex.execute(point) for _ in range(CHUNK)],
                       "raw": _raw_steps(sim.model, sim.data, n)}, repeats)
    env.close()
    rate = {k: (n / w, n / c) for k, (w, c) in best.items()}
    out = {f"{k}_physics_steps_per_s": {"wall": round(r[0]), "cpu": round(r[1])} for k, r in rate.items()}
    out["ratio_env_to_raw"] = round(rate["env"][1] / rate["raw"][1], 3)
    out["ratio_executor_to_raw"] = round(rate["executor"][1] / rate["raw"][1], 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=0.3, help="duration of each timed loop (micro benchmarks)")
    ap.add_argument("--tasks", nargs="+", default=list(keys.TASKS), choices=keys.TASKS)
    ap.add_argument("--no-micro", action="store_true", help="only the per-task env benchmark")
    args = ap.parse_args()
    torch.set_num_threads(1)
    results: dict[str, object] = {}
    if not args.no_micro:
        with torch.inference_mode():
            results["torch_reference"] = {f"envs_{B}": _bench_torch_reference(B, args.seconds, args.repeats)
                                          for B in (1, 64)}
        results["numba_step_1_env"] = _bench_numba(args.seconds, args.repeats)
    results["env"] = {task: _bench_task(task, args.repeats) for task in args.tasks}
    ratios = [r["ratio_env_to_raw"] for r in results["env"].values()]  # type: ignore[union-attr]
    print(json.dumps({
        "unit": "physics steps/s (env); env-steps/s (one env-step = one 2 ms substep of one env) otherwise",
        "results": results,
        "min_ratio_env_to_raw": min(ratios),
        "torch": torch.__version__, "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }, indent=2))


if __name__ == "__main__":
    main()

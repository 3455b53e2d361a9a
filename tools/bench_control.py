"""Benchmark the 500 Hz control path (chunk interpolation + admittance step) on CPU; prints JSON.

Rates are env-steps per second (one env-step = one 2 ms control substep of one environment), measured in one
run with torch threads = 1, for 1 env and a batch of 64:
    interpolate    Chunk.from_action + interpolate of 50 substep times, once per 0.1 s policy step
    controller     AdmittanceController.step, limits configured but inactive (the usual case) and active
                   (every env clamped, the worst case)
    control_path   one policy step: interpolate + 50 controller steps
    numba_step     the compiled single-env step the sim loop uses (control.admittance_numba)
    env            the full TorchRL env step through ChunkExecution (admittance mode) on a task scene,
                   as physics steps/s, against raw mj_step of the same scene in the same run
Each figure is the best of ``--repeats`` timed loops, by wall clock ("wall") and by this process's CPU time
("cpu", robust to other jobs time-slicing a shared machine); "load_avg_1min" says how busy the machine was.

    python tools/bench_control.py [--repeats 5] [--seconds 0.5] [--dtype float64] [--task drawer]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Callable

import torch

from admitdiff.control.admittance import AdmittanceConfig, AdmittanceController
from admitdiff.control.interpolate import Chunk, interpolate, query_times
from admitdiff.keys import ACTION_DIM, ACTION_POS, ACTION_ROT6D, PHYSICS_DT, POLICY_DT, SUBSTEPS


def _best_rate(fn: Callable[[], None], work_per_call: int, seconds: float, repeats: int) -> dict[str, float]:
    """Best (max) units of work per second over ``repeats`` loops of about ``seconds`` each, by wall clock and
    by this process's CPU time (the latter is robust to other jobs time-slicing a shared machine)."""
    t0 = time.perf_counter()
    n_cal = 0
    while time.perf_counter() - t0 < 0.05 or n_cal < 3:  # warm-up + calibration
        fn()
        n_cal += 1
    per_call = (time.perf_counter() - t0) / n_cal
    n = max(3, int(seconds / per_call))
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(n):
            fn()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        best_wall = max(best_wall, n * work_per_call / wall)
        best_cpu = max(best_cpu, n * work_per_call / max(cpu, 1e-9))
    return {"wall": round(best_wall), "cpu": round(best_cpu)}


def _bench_batch(B: int, dtype: torch.dtype, seconds: float, repeats: int) -> dict[str, dict[str, float]]:
    gen = torch.Generator().manual_seed(0)
    N = 8
    # a chunk that stays within ~1 cm of a hold point (so repeating it every policy step makes no jumps of p_d)
    action = torch.randn(B, N, ACTION_DIM, generator=gen, dtype=dtype) * 0.1
    action[..., ACTION_POS] = 0.4 + 0.003 * action[..., ACTION_POS]
    action[..., ACTION_ROT6D] = torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=dtype) + 0.05 * action[..., ACTION_ROT6D]
    t0 = torch.zeros(B, dtype=dtype)
    tq = query_times(t0, SUBSTEPS, PHYSICS_DT, dtype=dtype)  # (B, 50)

    def interp() -> None:
        interpolate(Chunk.from_action(action, t0, POLICY_DT), tq)

    out: dict[str, dict[str, float]] = {"interpolate": _best_rate(interp, B * SUBSTEPS, seconds, repeats)}

    des = interpolate(Chunk.from_action(action, t0, POLICY_DT), tq)
    zeros = torch.zeros(B, 3, dtype=dtype)
    for mode in ("controller_limits_inactive", "controller_limits_active"):
        active = mode.endswith("_active")
        ctrl = AdmittanceController(AdmittanceConfig.for_task("drawer"), B, dtype=dtype)
        ctrl.reset(None, des.pos[:, 0])
        # active: 200 N (> 60 N limit), 10 cm from p_d (> 5 cm) and moving at 2 m/s (> 0.5 m/s); the state is
        # put back before every step (two attribute writes) so that all three limits act in every step
        force = torch.randn(B, 3, generator=gen, dtype=dtype) * (5.0 if not active else 0.0)
        if active:
            force[:, 2] = 200.0
        p_d = des.pos[:, 0]
        p_far, v_fast = p_d + 0.1, torch.full((B, 3), -2.0, dtype=dtype)

        def step() -> None:
            if active:
                ctrl.p, ctrl.v = p_far, v_fast
            ctrl.step(force, p_d, zeros, None, des.force[:, 0])

        out[mode] = _best_rate(step, B, seconds, repeats)
        step()
        _, info = ctrl.step(force, p_d, zeros, None, des.force[:, 0]) if not active else (None, None)
        if active:
            ctrl.p, ctrl.v = p_far, v_fast
            _, info = ctrl.step(force, p_d, zeros, None, des.force[:, 0])
        ok = all(bool(x.all()) for x in info.values()) if active else not any(bool(x.any()) for x in info.values())
        if not ok:
            raise RuntimeError(f"benchmark scenario {mode} did not produce the intended limit state: {info}")

    ctrl = AdmittanceController(AdmittanceConfig.for_task("drawer"), B, dtype=dtype)
    ctrl.reset(None, des.pos[:, 0])
    force = torch.randn(B, 3, generator=gen, dtype=dtype) * 5.0

    def policy_step() -> None:
        d = interpolate(Chunk.from_action(action, t0, POLICY_DT), tq)
        pos, vel, fd = d.pos.unbind(1), d.vel.unbind(1), d.force.unbind(1)
        for k in range(SUBSTEPS):
            ctrl.step(force, pos[k], vel[k], None, fd[k])  # d.acc is zero: None skips one op

    out["control_path"] = _best_rate(policy_step, B * SUBSTEPS, seconds, repeats)
    _, info = ctrl.step(force, des.pos[:, 0], des.vel[:, 0], None, des.force[:, 0])
    out["control_path_limits_acted"] = {k: bool(v.any()) for k, v in info.items()}  # type: ignore[assignment]
    return out


def _bench_numba(seconds: float, repeats: int) -> dict[str, float]:
    import numpy as np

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


def _bench_env(task: str, repeats: int) -> dict[str, float]:
    """Full env step (ChunkExecution, 8 points = 400 physics steps) vs raw mj_step, physics steps/s."""
    from admitdiff.envs import make_env

    env = make_env(task, low_dim=True, chunk=True, action_horizon=8, seed=0)
    td = env.reset()
    base = env.base_env
    hold = torch.as_tensor(base.executor.current_point()).expand(8, ACTION_DIM).clone()
    td["action"] = hold
    env.step(td)  # warm-up (numba compile, allocations)
    env_rate, raw_rate = 0.0, 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        env.step(td)
        env_rate = max(env_rate, 8 * SUBSTEPS / (time.perf_counter() - t))
        raw_rate = max(raw_rate, base.sim.raw_step_rate(8 * SUBSTEPS))
    env.close()
    return {"env_physics_steps_per_s": round(env_rate, 1), "mj_step_per_s": round(raw_rate, 1),
            "ratio": round(env_rate / raw_rate, 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=0.5, help="duration of each timed loop")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    ap.add_argument("--task", default="drawer", help="task scene for the full env step")
    args = ap.parse_args()
    torch.set_num_threads(1)
    dtype = getattr(torch, args.dtype)
    with torch.inference_mode():
        results = {f"envs_{B}": _bench_batch(B, dtype, args.seconds, args.repeats) for B in (1, 64)}
    results["numba_step_1_env"] = _bench_numba(args.seconds, args.repeats)
    results[f"env_{args.task}"] = _bench_env(args.task, args.repeats)
    print(json.dumps({
        "unit": "env-steps/s (one env-step = one 2 ms control substep of one env)",
        "results": results,
        "torch": torch.__version__, "threads": torch.get_num_threads(), "dtype": args.dtype,
        "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }, indent=2))


if __name__ == "__main__":
    main()

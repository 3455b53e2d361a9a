"""Success rate of the scripted demonstrators over randomized episodes; prints one JSON object.

    python tools/demo_success.py --tasks door drawer --episodes 50 [--seed 0] [--out results.json]

Per task: episodes, successes, rate, mean/min/max episode duration (s, simulated), the steady contact force
(mean and spread over episodes of each episode's mean labelled force on the demonstrator's force axis during
its force phase, N, FORCE SIGN of admitdiff.keys), and the failed seeds with their final object state.
Used to fill the table in docs/tasks.md. Single-threaded (torch threads = 1): the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def task_summary(task: str, episodes: int, seed0: int) -> dict:
    from admitdiff.demos import make_sim, run_episode

    sim = make_sim(task)
    durations, forces, stds, failed = [], [], [], []
    t0 = time.perf_counter()
    successes = 0
    axis = phase = None
    for seed in range(seed0, seed0 + episodes):
        rec = run_episode(task, seed, sim=sim)
        info = rec.meta["info"]
        axis, phase = info["force_axis"], info["force_phase"]
        durations.append(rec.duration_s)
        if info["steady_force_n"] is not None:
            forces.append(info["steady_force_n"])
            stds.append(info["steady_force_std_n"])
        if rec.success:
            successes += 1
        else:
            failed.append({"seed": seed, "failure": info["failure"], "final_object_state": info["final_object_state"],
                           "phase_steps": info["phase_steps"]})
    sim.close()
    f = np.asarray(forces)
    return {
        "task": task, "episodes": episodes, "successes": successes, "rate": successes / episodes,
        "duration_s_mean": float(np.mean(durations)), "duration_s_min": float(np.min(durations)),
        "duration_s_max": float(np.max(durations)),
        "steady_force_axis": axis, "steady_force_phase": phase,
        "steady_force_n_mean": float(f.mean()) if len(f) else None,
        "steady_force_n_min": float(f.min()) if len(f) else None,
        "steady_force_n_max": float(f.max()) if len(f) else None,
        "steady_force_within_episode_std_n_mean": float(np.mean(stds)) if stds else None,
        "failed": failed, "wall_s": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["door", "drawer"], help="task names (default: door drawer)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per task (seeds seed .. seed+episodes-1)")
    p.add_argument("--seed", type=int, default=0, help="first world seed")
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    torch.set_num_threads(1)
    result = {"tasks": [task_summary(t, args.episodes, args.seed) for t in args.tasks]}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

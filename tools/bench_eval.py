"""Benchmark the paper's evaluation cell: 20 trials of one task and one method with the one-step student,
low-dimensional observations, 2 workers. Prints JSON (wall time, episodes/min, policy latency).

    python tools/bench_eval.py [--policy EXPORT] [--task drawer] [--trials 20] [--workers 2[,8,...]]
                               [--mode admittance|position] [--seconds S] [--execute-points N --ensemble M]
                               [--backend ray]

Several ``--workers`` counts measure one cell per count in the same run, on the same world seeds, and report
each one's episodes per minute against the first count's, and whether every episode's outcome agreed (the
sampler noise is drawn per episode, so only the batched forward passes' rounding differs). A network-bound
policy (DP's 100 DDPM steps) amortises its forward pass over more envs than there are cores.

``--backend ray`` measures, in the same run and on the same episodes (the same seeds), the local path
(a ``ParallelEnv`` of ``--workers`` envs) and Ray's (TorchRL's ``RayCollector`` on a local Ray cluster) with 1
and ``--workers`` workers, and reports each one's episodes per minute and Ray's ratio to the local path at the
same worker count. The Ray cluster is started once before the cells (as a lab's cluster is already up); its
start-up time is reported apart (``ray_start_s``).

Without ``--policy`` it exports a demo-preset-sized AdmitDiff student with untrained weights (normalizer
stats from a freshly collected 2-episode store), so the figure measures the machinery (env, execution,
collector, inference), not the policy's skill: an untrained policy runs every episode to its time limit,
which is the slowest case.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path


def _untrained_student(task: str, root: Path) -> Path:
    from admitdiff.data import EpisodeStore, compute_stats
    from admitdiff.demos.collect import CollectConfig, collect
    from admitdiff.models.config import EncoderConfig, PolicyConfig, UNetConfig
    from admitdiff.models.policy import AdmitDiffPolicy
    from admitdiff.pipeline import PRESETS
    from admitdiff.sim.tasks.base import task_class
    from admitdiff.training.export import export_policy

    p = PRESETS["demo"]
    collect(CollectConfig(task=task, episodes=2, out=str(root / task)), progress=False)
    stats = compute_stats(EpisodeStore.open(root / task), save=False)
    cfg = PolicyConfig(method="admitdiff", sampler="student", task=task, cameras=(),
                       object_state_dim=task_class(task).object_state_dim,
                       unet=UNetConfig(down_dims=p.unet_down_dims),
                       encoder=EncoderConfig(lowdim_hidden_dim=p.lowdim_hidden_dim, lowdim_feature_dim=p.lowdim_feature_dim))
    pol = AdmitDiffPolicy(cfg)
    pol.set_stats(stats)
    return export_policy(pol, stats, root / "export")


def _cell(task: str, policy: Path, trials: int, workers: int, out: Path, backend: str = "local",
          mode: str = "admittance", seconds: float | None = None, execution=None) -> dict:
    from admitdiff.evaluation.rollout import evaluate

    t0 = time.perf_counter()
    s = evaluate(task, policy, mode=mode, trials=trials, workers=workers, out=out, progress=False,
                 backend=backend, max_seconds=seconds, execution=execution)
    wall = time.perf_counter() - t0
    return {"backend": backend, "workers": workers, "wall_s": round(wall, 1),
            "episodes_per_min": round(60 * trials / wall, 2), "mean_episode_s_sim": round(s["duration_s"], 2),
            "latency_ms_p50": round(s["latency_ms_p50"], 2), "success_rate": s["success_rate"]}


def _ray_comparison(task: str, policy: Path, trials: int, workers: int, root: Path) -> dict:
    from admitdiff.evaluation.ray_backend import ray_cluster

    local = _cell(task, policy, trials, workers, root / "local")
    t0 = time.perf_counter()
    with ray_cluster(None, workers):
        start = time.perf_counter() - t0
        cells = [_cell(task, policy, trials, w, root / f"ray{w}", "ray") for w in sorted({1, workers})]
    same = cells[-1]["workers"] == workers
    return {"task": task, "trials": trials, "ray_start_s": round(start, 1), "cells": [local, *cells],
            "ray_vs_local_episodes_per_min": round(cells[-1]["episodes_per_min"] / local["episodes_per_min"], 3)
            if same else None, "target_ratio": 0.8}


def _outcomes(out: Path) -> list[tuple[int, str]]:
    from admitdiff.evaluation.results import read_episodes_csv

    return [(r["seed"], r["outcome"]) for r in read_episodes_csv(out / "episodes.csv")]


def _worker_comparison(task: str, policy: Path, trials: int, counts: list[int], root: Path, mode: str,
                       seconds: float | None, execution) -> dict:
    cells = [_cell(task, policy, trials, w, root / f"w{w}", mode=mode, seconds=seconds, execution=execution)
             for w in counts]
    first = _outcomes(root / f"w{counts[0]}")
    for c, w in zip(cells, counts):
        c["episodes_per_min_vs_first"] = round(c["episodes_per_min"] / cells[0]["episodes_per_min"], 3)
        c["outcomes_equal_first"] = _outcomes(root / f"w{w}") == first
    return {"task": task, "trials": trials, "mode": mode, "execution": dataclasses.asdict(execution), "cells": cells}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None)
    ap.add_argument("--task", default="drawer")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", default="2", help="envs of the cell, or several (2,8): one cell each")
    ap.add_argument("--mode", choices=["admittance", "position"], default="admittance")
    ap.add_argument("--seconds", type=float, default=None, help="episode time limit (default: the task's)")
    ap.add_argument("--execute-points", type=int, default=None, help="as admitdiff eval's (default: the export's Ta)")
    ap.add_argument("--ensemble", type=float, default=None, help="as admitdiff eval's (default: off)")
    ap.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="ray: compare Ray's workers with the local path in one run")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    from admitdiff.evaluation.policy_module import ChunkOptions

    execution = ChunkOptions(execute_points=args.execute_points, ensemble=args.ensemble)
    with tempfile.TemporaryDirectory() as d:
        policy = Path(args.policy) if args.policy else _untrained_student(args.task, Path(d))
        if len(counts) > 1:
            out = _worker_comparison(args.task, policy, args.trials, counts, Path(d), args.mode, args.seconds,
                                     execution)
            print(json.dumps({**out, "trained_policy": bool(args.policy)}, indent=2))
            return
        args.workers = counts[0]
        if args.backend == "ray":
            out = _ray_comparison(args.task, policy, args.trials, args.workers, Path(d))
            print(json.dumps({**out, "trained_policy": bool(args.policy)}, indent=2))
            return
        cell = _cell(args.task, policy, args.trials, args.workers, Path(d) / "results", mode=args.mode,
                     seconds=args.seconds, execution=execution)
    print(json.dumps({"task": args.task, "trials": args.trials, "trained_policy": bool(args.policy), **cell,
                      "target_wall_s": 180}, indent=2))


if __name__ == "__main__":
    main()

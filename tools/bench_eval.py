"""Benchmark the paper's evaluation cell: 20 trials of one task and one method with the one-step student,
low-dimensional observations, 2 workers. Prints JSON (wall time, episodes/min, policy latency).

    python tools/bench_eval.py [--policy EXPORT] [--task drawer] [--trials 20] [--workers 2]

Without ``--policy`` it exports a demo-preset-sized AdmitDiff student with untrained weights (normalizer
stats from a freshly collected 2-episode store), so the figure measures the machinery (env, execution,
collector, inference), not the policy's skill: an untrained policy runs every episode to its time limit,
which is the slowest case.
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None)
    ap.add_argument("--task", default="drawer")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from admitdiff.evaluation.rollout import evaluate

    with tempfile.TemporaryDirectory() as d:
        policy = Path(args.policy) if args.policy else _untrained_student(args.task, Path(d))
        t0 = time.perf_counter()
        s = evaluate(args.task, policy, mode="admittance", trials=args.trials, workers=args.workers,
                     out=Path(d) / "results", progress=False)
        wall = time.perf_counter() - t0
    print(json.dumps({"task": args.task, "trials": args.trials, "workers": args.workers,
                      "trained_policy": bool(args.policy), "wall_s": round(wall, 1),
                      "episodes_per_min": round(60 * args.trials / wall, 2),
                      "mean_episode_s_sim": round(s["duration_s"], 2), "latency_ms_p50": round(s["latency_ms_p50"], 2),
                      "target_wall_s": 180}, indent=2))


if __name__ == "__main__":
    main()

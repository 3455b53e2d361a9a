"""Two study trainings one after another on all threads vs side by side on one thread each, as JSON.

    python tools/bench_parallel_train.py [--task drawer] [--obs vision|lowdim] [--preset demo] [--steps 200]
                                         [--runs admitdiff_teacher,dp] [--store DIR] [--episodes 10]
                                         [--threads 2] [--rounds 1]

Both trainings are real ``admitdiff fit`` runs (``pipeline.train_overrides``: the preset's networks, batch size and
learning rate; ``--steps`` optimizer steps each instead of the preset's budget), each in its own process, on one
store (``--store``, else ``--episodes`` demonstrations collected into a temporary folder, with images for
``--obs vision``). ``sequential``: one run after the other, each with ``--threads`` torch threads; ``parallel``:
both started at once, each with ``--threads / 2`` (at least 1). The wall time of a run includes its start
(imports, loading the store), which a study pays per run too. Prints {"sequential_s", "parallel_s", "ratio"
(parallel / sequential, measured in this run; < 1: side by side is faster), "runs": {...}, "config": {...}}.
The question it answers (issue 19, item 5): whether the demo's independent trainings (the two teachers and DP)
finish sooner side by side on a 2-core CPU, where small networks use a second thread poorly.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from admitdiff import keys
from admitdiff.pipeline import PRESETS, TRAININGS, train_overrides

_CHILD = ("import sys, torch; torch.set_num_threads(int(sys.argv[1])); "
          "from admitdiff.training.cli import cli_main; cli_main(sys.argv[2:])")


def _command(task: str, run: str, preset, store: Path, out: Path, threads: int) -> list[str]:
    args = train_overrides(task, run, preset, store, out / run, out)
    args += ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]
    return [sys.executable, "-c", _CHILD, str(threads), *args]


def _env(threads: int) -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), WANDB_SILENT="true")


def _wait(procs: dict[str, tuple[subprocess.Popen, float]], logs: Path) -> dict[str, float]:
    """Wait for every run; its own wall time (s), taken when it exits. A failed run is an error (its log's tail
    in the message)."""
    walls, left = {}, dict(procs)
    while left:
        for run, (proc, t0) in list(left.items()):
            if proc.poll() is None:
                continue
            if proc.returncode != 0:
                tail = (logs / f"{run}.log").read_text()[-2000:]
                raise RuntimeError(f"training {run} exited with {proc.returncode}:\n{tail}")
            walls[run] = round(time.perf_counter() - t0, 2)
            del left[run]
        time.sleep(0.05)
    return walls


def _start(cmd: list[str], threads: int, log: Path) -> tuple[subprocess.Popen, float]:
    with open(log, "w") as f:   # the child keeps its own descriptor
        return subprocess.Popen(cmd, env=_env(threads), stdout=f, stderr=subprocess.STDOUT), time.perf_counter()


def measure(task: str, runs: list[str], preset, store: Path, work: Path, threads: int) -> dict:
    """One sequential and one parallel pass over ``runs``; fresh run folders for each pass."""
    half = max(1, threads // 2)
    seq_dir, par_dir = work / "sequential", work / "parallel"
    seq_dir.mkdir(parents=True), par_dir.mkdir(parents=True)
    t0, seq = time.perf_counter(), {}
    for run in runs:
        seq.update(_wait({run: _start(_command(task, run, preset, store, seq_dir, threads), threads,
                                      seq_dir / f"{run}.log")}, seq_dir))
    sequential_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    procs = {run: _start(_command(task, run, preset, store, par_dir, half), half, par_dir / f"{run}.log")
             for run in runs}
    par = _wait(procs, par_dir)
    parallel_s = time.perf_counter() - t0
    return {"sequential_s": round(sequential_s, 2), "parallel_s": round(parallel_s, 2),
            "ratio": round(parallel_s / sequential_s, 3),
            "runs": {run: {"sequential_s": seq[run], "parallel_s": par[run]} for run in runs}}


def _store(args, work: Path) -> Path:
    if args.store:
        return Path(args.store)
    from admitdiff.demos.collect import CollectConfig, collect

    store = work / "data"
    collect(CollectConfig(task=args.task, episodes=args.episodes, out=str(store), workers=min(2, args.threads),
                          images=args.obs == "vision"), progress=False)
    return store


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="drawer")
    ap.add_argument("--obs", choices=("vision", "lowdim"), default="vision")
    ap.add_argument("--preset", default="demo", choices=sorted(PRESETS))
    ap.add_argument("--steps", type=int, default=200, help="optimizer steps per training run")
    ap.add_argument("--runs", default="admitdiff_teacher,dp", help="independent runs (no students)")
    ap.add_argument("--store", default=None, help="an episode store of the task (default: collect one)")
    ap.add_argument("--episodes", type=int, default=10, help="demonstrations to collect without --store")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads of a sequential run")
    ap.add_argument("--rounds", type=int, default=1, help="sequential + parallel passes (each reported)")
    args = ap.parse_args(argv)
    runs = args.runs.split(",")
    bad = [r for r in runs if r not in TRAININGS or TRAININGS[r][1] is not None]
    if bad:
        raise SystemExit(f"--runs: {bad} are not teacher or DP runs; choices are "
                         f"{[r for r, v in TRAININGS.items() if v[1] is None]}")
    preset = dataclasses.replace(PRESETS[args.preset], low_dim=args.obs == "lowdim", logger="csv",
                                 steps={**PRESETS[args.preset].steps, **{r: args.steps for r in runs}},
                                 warmup_steps=min(PRESETS[args.preset].warmup_steps, args.steps // 2))
    with tempfile.TemporaryDirectory(prefix="bench_parallel_train_") as tmp:
        work = Path(tmp)
        store = _store(args, work)
        passes = [measure(args.task, runs, preset, store, work / f"round{i}", args.threads)
                  for i in range(args.rounds)]
    out = {**passes[-1], "rounds": passes if args.rounds > 1 else None,
           "config": {"task": keys.task_slug(args.task), "obs": args.obs, "preset": args.preset,
                      "steps": args.steps, "runs": runs, "threads_sequential": args.threads,
                      "threads_parallel": max(1, args.threads // 2), "cpus": os.cpu_count()}}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()

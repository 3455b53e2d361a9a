"""Stages side by side: the study's stage graph and a runner that keeps ``lanes`` stages going at once.

On a small CPU the demo's networks use a second thread poorly: two trainings side by side on one thread each
finished in 0.68 of the time the same two took one after the other on two threads (``tools/bench_parallel_train.py``,
docs/results.md). ``Preset.lanes`` (or ``--lanes``) > 1 runs a study's pending stages so: each stage in its own
spawned process with ``cpu_count // lanes`` torch threads, a stage starting as soon as what it needs is done
(:func:`dependencies`), the one heading the longest chain of expected work first (:func:`critical_path`).

A stage's result does not depend on which lane ran it, but a training's floating-point sums depend on its
thread count, so a study run with lanes trains networks that differ slightly from one run without.

Notes:
    The budget curve's stages and the Ray backend run one at a time (``lanes_for``). A failed stage stops new
    ones from starting; the running ones finish (a rerun resumes past them), then its error is raised: a
    user's mistake as a :class:`~admitdiff.errors.UserError` with its message, a bug as a RuntimeError
    with the child's traceback.
"""

from __future__ import annotations

import os
import queue as queue_mod
import time
import traceback
from typing import Callable, Sequence

from admitdiff.errors import UserError
from admitdiff.presets import EVALS, TRAININGS

# a plan entry: (progress Stage, kind, task, name), as pipeline._pending makes them


def dependencies(plan: Sequence[tuple]) -> list[set[int]]:
    """For each plan entry, the indices of the entries it must wait for: a task's collection before its
    trainings; a student's teacher before the student; a cell's training before the cell. Stages of other
    tasks, and stages already done (not in the plan), are not waited for."""
    where = {(kind, task, name): i for i, (_, kind, task, name) in enumerate(plan)}
    deps: list[set[int]] = []
    for _, kind, task, name in plan:
        need = set()
        if kind == "train":
            need |= {("collect", task, ""), ("train", task, TRAININGS[name][1])}
        elif kind == "eval":
            need |= {("collect", task, ""), ("train", task, EVALS[name][0])}
        elif kind != "collect":
            raise ValueError(f"schedule: a {kind!r} stage cannot run side by side (run it with lanes=1)")
        deps.append({where[k] for k in need if k in where})
    return deps


def critical_path(plan: Sequence[tuple], deps: Sequence[set[int]]) -> list[float]:
    """Each entry's expected seconds plus the longest chain of expected seconds that waits on it (its
    Stage's ``weight_s``): starting the entry with the largest value first keeps the long chains moving."""
    children: list[list[int]] = [[] for _ in plan]
    for i, d in enumerate(deps):
        for j in d:
            children[j].append(i)
    rank: list[float | None] = [None] * len(plan)

    def visit(i: int) -> float:
        if rank[i] is None:
            rank[i] = plan[i][0].weight_s + max((visit(c) for c in children[i]), default=0.0)
        return rank[i]

    return [visit(i) for i in range(len(plan))]


def _child(results, index: int, threads: int, target: Callable, args: tuple) -> None:
    """One stage in its own process: ``threads`` torch threads, then ``target(*args)``; the outcome goes to
    ``results`` as (index, "ok" | "user" | "bug", value)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)
    try:
        results.put((index, "ok", target(*args)))
    except UserError as e:
        results.put((index, "user", str(e)))
    except BaseException:   # noqa: BLE001  (a bug: its traceback goes to the parent, which raises it)
        results.put((index, "bug", traceback.format_exc()))


def threads_per_lane(lanes: int) -> int:
    """Torch threads of each of ``lanes`` side-by-side stages: the machine's cores shared out (at least 1)."""
    return max(1, (os.cpu_count() or 1) // max(1, lanes))


def run_side_by_side(plan: Sequence[tuple], lanes: int, target: Callable, args_of: Callable[[tuple], tuple],
                     on_start: Callable[[int], None], on_end: Callable[[int, object, float], None]) -> None:
    """Run every entry of ``plan`` as ``target(*args_of(entry))`` in a spawned process, at most ``lanes`` at once,
    each after its :func:`dependencies`; ``on_start(i)`` as entry i starts, ``on_end(i, returned, wall_s)``
    as it ends. ``target`` must be importable (a module-level function): the child imports it."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")   # a fork would copy the parent's threads and EGL context
    results = ctx.Queue()
    deps = dependencies(plan)
    rank = critical_path(plan, deps)
    pending, done, running = set(range(len(plan))), set(), {}
    failure: tuple[str, str, str] | None = None
    threads = threads_per_lane(lanes)
    try:
        while pending or running:
            ready = sorted((i for i in pending if deps[i] <= done), key=lambda i: (-rank[i], i))
            for i in (ready[:max(0, lanes - len(running))] if failure is None else ()):
                proc = ctx.Process(target=_child, args=(results, i, threads, target, args_of(plan[i])))
                on_start(i)
                proc.start()
                running[i] = (proc, time.perf_counter())
                pending.discard(i)
            if not running:
                break    # a failure left the rest waiting on it
            failure = _collect_one(results, running, done, on_end, plan) or failure
    finally:
        for proc, _ in running.values():   # only on an interrupt or an error here: stop what still runs
            proc.terminate()
    if failure is not None:
        label, kind, message = failure
        if kind == "user":
            raise UserError(message)
        raise RuntimeError(f"stage {label!r} failed:\n{message}")


def _collect_one(results, running: dict, done: set, on_end, plan) -> tuple[str, str, str] | None:
    """Wait for one running stage to end; returns (label, kind, message) if it failed."""
    try:
        index, kind, value = results.get(timeout=1.0)
    except queue_mod.Empty:   # a child that died without a word (killed, out of memory) is a failure too
        for i, (proc, _) in list(running.items()):
            if proc.exitcode is not None:
                time.sleep(0.5)   # its last message may still be in the pipe
                if results.empty():
                    del running[i]
                    return plan[i][0].label, "bug", f"the process exited with code {proc.exitcode} and no result"
        return None
    proc, t0 = running.pop(index)
    proc.join()
    if kind != "ok":
        return plan[index][0].label, kind, value
    done.add(index)
    on_end(index, value, time.perf_counter() - t0)
    return None

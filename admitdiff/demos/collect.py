"""``admitdiff collect``: scripted demonstrations into the TensorDict demonstration store, resumable.

Episode ``i`` of a collection uses world seed ``seed + i``. Every episode is published atomically by the
store (temp folder + rename + fsynced manifest), so a killed collection leaves whole episodes only; a
rerun skips the seeds the store already holds and continues until it holds ``episodes`` episodes; every run
that ends with enough episodes (a rerun with nothing left to collect included) writes ``stats.safetensors`` if it
is missing or not that of the store's current episodes, so a kill between the last episode and the stats heals.
Workers are processes, each with its own simulator, writing to the same store (the store serializes
manifest updates with a file lock).

Failed demonstrations are KEPT and marked (``success=False`` in their metadata) by default: training
drops them (``data.sampler.window_buffer(include_failed=False)``), analysis can still see them. ``--drop-failed``
does not store them at all.

Evaluation seeds start at ``EVAL_SEED_BASE`` so that no evaluation seed occurs in the training data.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from admitdiff.envs.base import EPISODE_SEED_MIN as EVAL_SEED_BASE  # noqa: E402  (one constant)

_worker_sim = None
_worker_cfg: "CollectConfig | None" = None


@dataclass
class CollectConfig:
    task: str
    episodes: int = 50
    out: str | None = None           # default data/<task>
    seed: int = 0
    workers: int = 1
    images: bool = False             # render the task's cameras at the policy rate
    image_size: int = 96
    drop_failed: bool = False

    def __post_init__(self) -> None:
        from admitdiff import keys
        from admitdiff.errors import UserError

        from admitdiff.demos import DEMONSTRATORS

        if self.task not in DEMONSTRATORS:
            raise UserError(f"collect: no scripted demonstrator for task {self.task!r}; choices are "
                            f"{sorted(DEMONSTRATORS)}")
        if self.episodes < 1:
            raise UserError(f"collect: episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise UserError(f"collect: workers must be >= 1, got {self.workers}")
        if not (0 <= self.seed and self.seed + 10 * self.episodes < EVAL_SEED_BASE):
            raise UserError(f"collect: seeds must stay in [0, {EVAL_SEED_BASE}) (evaluation seeds start there)")
        if self.out is None:
            self.out = str(Path("data") / keys.task_slug(self.task))


def _store_episode(store, record, drop_failed: bool) -> bool:
    from admitdiff.data import EpisodeMeta

    if drop_failed and not record.success:
        return False
    import torch

    steps = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in record.steps.items()}
    store.append_episode(steps, EpisodeMeta(**record.meta))
    return True


def _init_worker(cfg: CollectConfig) -> None:
    global _worker_sim, _worker_cfg
    import torch

    torch.set_num_threads(1)
    from admitdiff.demos.base import make_sim

    _worker_cfg = cfg
    _worker_sim = make_sim(cfg.task, render=cfg.images, image_size=cfg.image_size if cfg.images else None)


def _work(seed: int) -> tuple[int, bool, bool, float]:
    from admitdiff.data import EpisodeStore
    from admitdiff.demos.base import run_episode

    cfg = _worker_cfg
    t0 = time.perf_counter()
    rec = run_episode(cfg.task, seed, sim=_worker_sim, render=cfg.images)
    store = EpisodeStore.open_or_create(cfg.out, cfg.task)
    kept = _store_episode(store, rec, cfg.drop_failed)
    return seed, rec.success, kept, time.perf_counter() - t0


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Collect until the store holds ``cfg.episodes`` episodes; returns a summary dict."""
    from tqdm import tqdm

    from admitdiff.data import EpisodeStore
    from admitdiff.envs import task_config

    task_config(cfg.task)   # a bad task YAML is refused before the store is created
    store = EpisodeStore.open_or_create(cfg.out, cfg.task)
    have = store.num_episodes
    done_seeds = store.completed_seeds()
    todo = max(0, cfg.episodes - have)
    summary = {"task": cfg.task, "store": str(Path(cfg.out).resolve()), "already": have, "collected": 0,
               "kept": 0, "successes": 0, "attempted_seeds": []}
    if todo == 0:
        summary["episodes"] = have
        _ensure_stats(store, summary)   # a run killed after its last episode but before its stats
        return summary
    # candidate seeds in order, skipping those already stored; with --drop-failed a failure is retried
    # with the next seed, so take a generous window and stop when enough are kept
    candidates = [s for s in range(cfg.seed, cfg.seed + 10 * cfg.episodes) if s not in done_seeds]
    t0 = time.perf_counter()
    bar = tqdm(total=todo, desc=f"collect {cfg.task}", unit="ep", disable=not progress)
    kept = 0
    if cfg.workers == 1:
        _init_worker(cfg)
        it = (_work(s) for s in candidates)
        pool = None
    else:
        ctx = mp.get_context("spawn")
        pool = ctx.Pool(cfg.workers, initializer=_init_worker, initargs=(cfg,))
        it = pool.imap(_work, candidates)
    try:
        for seed, ok, was_kept, _dt in it:
            summary["collected"] += 1
            summary["successes"] += int(ok)
            summary["attempted_seeds"].append(seed)
            if was_kept:
                kept += 1
                bar.update(1)
            bar.set_postfix(success=f"{summary['successes']}/{summary['collected']}")
            if kept >= todo:
                break
    finally:
        if pool is not None:
            pool.terminate()  # in-flight episodes are discarded whole (atomic publish); a rerun resumes
            pool.join()
        bar.close()
    summary["kept"] = kept
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    store.refresh()
    summary["episodes"] = store.num_episodes
    if kept >= todo:
        _ensure_stats(store, summary)
    return summary


def _ensure_stats(store, summary: dict) -> None:
    """(Re)compute the normalizer statistics, saved with the store, when they are missing, unreadable or not
    those of the store's current episodes (``data.stats.stats_problem``); records why in ``summary``."""
    from admitdiff.data.stats import STATS_FILE, compute_stats, stats_problem

    problem = stats_problem(store)
    if problem is not None:
        compute_stats(store, save=True)
        summary["stats_recomputed"] = problem
    summary["stats"] = str(store.root / STATS_FILE)

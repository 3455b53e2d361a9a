"""Evaluation on a Ray cluster: the same episodes as the local path, through TorchRL's ``RayCollector``.

Each Ray worker (a remote TorchRL ``Collector``, one CPU) builds the evaluation's own env,
``TransformedEnv(base_env, ChunkExecution)`` (``rollout._make_env``), with its share of the evaluation's world
seeds, and its own ``ChunkPolicy`` from a factory that carries the policy's weights (no shared filesystem is
needed). Its batches of chunk steps come back to the driver as they are ready (``sync=False``) and are merged by
world seed (``rollout.EpisodeAssembler``), so the merge is idempotent and the order of arrival does not matter.
Every episode draws its sampler noise from (seed, world seed): its result is the local path's for that seed,
up to the float rounding of a batched forward pass (the local path batches the policy over its envs).

A worker that is lost (its process or node dies: ``RayActorError``) is reported; the episodes not yet complete
are dealt again to a fresh set of workers and rerun (an episode that was complete is kept, one that was cut off
is dropped and run again from its seed). An error raised inside a worker (a bug) is not retried.

Cluster: ``address=None`` starts a local Ray instance with ``max(workers, cpu_count)`` CPUs for this call;
``"auto"`` or ``"HOST:PORT"`` joins a running cluster (``ray start --head`` on one node, ``ray start
--address=HOST:PORT`` on the others; every node needs this package installed, the robot models
(``admitdiff assets``) and EGL for cameras). Results are written by the driver only.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import socket
import sys
import warnings
from typing import Callable, Iterator

from admitdiff.errors import UserError
from admitdiff.evaluation.rollout import EpisodeAssembler, shares

# environment variables a worker needs to build the env as the driver does (rendering backend, model cache)
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "ADMITDIFF_CACHE")   # threads: Ray sets 1 per 1-CPU worker
MAX_LOSSES = 3   # workers lost in a row without a new complete episode before the evaluation gives up


@contextlib.contextmanager
def ray_cluster(address: str | None, workers: int) -> Iterator[dict]:
    """Connect to (``address``) or start (None) a Ray cluster for the duration; a no-op if Ray is already
    initialized in this process. Yields ``ray.cluster_resources()``. A cluster with fewer CPUs than
    ``workers`` (each worker takes one) is a one-line :class:`UserError`, not a hang."""
    import ray

    started = False
    if not ray.is_initialized():
        # log_to_driver off: each worker logs its whole policy at start; a worker's error still comes back whole
        kw = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        try:
            if address is None:
                ray.init(num_cpus=max(workers, os.cpu_count() or 1), **kw)
            else:
                _probe(address)   # ray.init retries an address that does not answer for minutes
                ray.init(address=address, **kw)
        except ConnectionError as e:
            raise UserError(f"--address {address}: no Ray cluster there ({e}); start one with `ray start --head` "
                            "or leave --address out for a local one") from None
        started = True
    try:
        resources = ray.cluster_resources()
        if resources.get("CPU", 0) < workers:
            raise UserError(f"--workers {workers}: the Ray cluster has {resources.get('CPU', 0):g} CPUs and each "
                            "worker takes one; use fewer workers or add nodes")
        yield resources
    finally:
        if started:
            ray.shutdown()


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT address must accept a TCP connection within ``timeout_s``; else a ConnectionError."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return   # "auto" and other forms: ray.init answers those at once
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"{host}:{port} does not answer: {e}") from None


def _remote_config() -> dict:
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
    return {"num_cpus": 1, "runtime_env": {"env_vars": env}} if env else {"num_cpus": 1}


def _collector(fns: list[Callable], module_factory: Callable, total_frames: int):
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    with warnings.catch_warnings():
        # each worker builds its own policy from the factory: there are no weights to synchronize
        warnings.filterwarnings("ignore", message=".*weight.*", category=UserWarning)
        return RayCollector(fns, policy_factory=[module_factory] * len(fns), frames_per_batch=4,
                            total_frames=total_frames,
                            collector_class=Collector, sync=False, remote_configs=_remote_config(),
                            collector_kwargs={"trust_policy": True, "auto_register_policy_transforms": False})


def _run_round(fns: list[Callable], module_factory: Callable, episodes: EpisodeAssembler, cap_steps: int,
               bar) -> None:
    """One RayCollector over ``fns`` until ``episodes`` is complete; a lost worker's error propagates.
    ``cap_steps``: the chunk steps after which the round gives up (a runaway guard: RayCollector's frame budget)."""
    collector = _collector(fns, module_factory, cap_steps)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*weight synchronization.*", category=UserWarning)
            for batch in collector:
                episodes.add(batch)
                bar.update(len(episodes.complete) - bar.n)
                if not episodes.missing:
                    return
    finally:
        collector.shutdown()
    raise RuntimeError(f"evaluation did not finish its episodes in {cap_steps} chunk steps (env never done?)")


def collect_on_ray(factory: Callable, module_factory: Callable, episodes: EpisodeAssembler, workers: int,
                   address: str | None, max_chunks: int, progress: str | None) -> dict:
    """Run ``episodes.wanted`` on ``workers`` Ray workers until every one is complete.

    Args:
        factory: ``rollout._make_env`` with everything but ``episode_seeds`` bound (picklable).
        module_factory: builds the worker's ``ChunkPolicy`` (a ``functools.partial`` carrying the policy).
        episodes: the assembler the batches are merged into (keyed by world seed).
        workers: Ray workers (one env, one CPU each).
        address: a running cluster (``"auto"``, ``"HOST:PORT"``) or None for a local one.
        max_chunks: the longest episode in chunks (a runaway guard).
        progress: a progress-bar label, or None.

    Returns ``{"workers_lost": n, "episodes_rerun": m}`` (m: episodes dealt again after a loss).
    """
    from ray.exceptions import RayActorError
    from tqdm import tqdm

    lost = rerun = in_a_row = 0
    bar = tqdm(total=len(episodes.wanted), desc=progress or "", unit="ep", disable=progress is None)
    try:
        with ray_cluster(address, workers):
            while episodes.missing:
                todo = episodes.missing
                fns = [functools.partial(factory, episode_seeds=tuple(s)) for s in shares(todo, workers)]
                before = len(episodes.complete)
                try:
                    _run_round(fns, module_factory, episodes, 20 * (len(todo) + workers) * max_chunks, bar)
                except RayActorError as e:
                    lost += 1
                    in_a_row = 0 if len(episodes.complete) > before else in_a_row + 1
                    cut = episodes.drop_partial()
                    rerun += len(episodes.missing)
                    print(f"[eval] a Ray worker was lost ({type(e).__name__}); {cut} episodes were cut off, "
                          f"rerunning the {len(episodes.missing)} not yet complete", file=sys.stderr)
                    if in_a_row >= MAX_LOSSES:
                        raise RuntimeError(f"{MAX_LOSSES} Ray workers lost in a row without a complete episode; "
                                           "giving up") from e
    finally:
        bar.close()
    return {"workers_lost": lost, "episodes_rerun": rerun}

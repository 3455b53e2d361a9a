"""TorchRL environments: ``make_env(task, **options)`` builds one task env, optionally with ``ChunkExecution``."""

from __future__ import annotations

from admitdiff import keys


def make_env(task: str, *, mode: str = "admittance", chunk: bool = False, action_horizon: int = 8,
             low_dim: bool = False, image_size: int | None = None, cameras: tuple[str, ...] | None = None,
             seed: int | None = None, **kwargs):
    """The env of ``task`` (one of keys.TASKS).

    chunk=False: a 10 Hz env taking one action point (28,) per step (for step-wise policies with an
    action queue, e.g. the policy facade). chunk=True: wrapped in ``ChunkExecution`` so a step takes a
    chunk (Ta, 28) and executes ``action_horizon`` points.
    """
    if task not in keys.TASKS:
        raise ValueError(f"unknown task {task!r}; choices are {list(keys.TASKS)}")
    from admitdiff.envs.base import AdmitDiffEnv

    env = AdmitDiffEnv(task, mode=mode, low_dim=low_dim, image_size=image_size, cameras=cameras, seed=seed, **kwargs)
    if chunk:
        from torchrl.envs import TransformedEnv

        from admitdiff.envs.transforms import ChunkExecution

        env = TransformedEnv(env, ChunkExecution(mode=mode, action_horizon=action_horizon))
    return env


def make_robosuite_env(task: str, mode: str = "admittance", chunk: bool = False, action_horizon: int = 8, **kwargs):
    """robosuite 1.5's own ``Door`` or ``Wipe`` (UR5e) through admitdiff's execution layer (outside benchmark)."""
    from admitdiff.envs.robosuite_env import make_robosuite_env as _make

    return _make(task, mode=mode, chunk=chunk, action_horizon=action_horizon, **kwargs)

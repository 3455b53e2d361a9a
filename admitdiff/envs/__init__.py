"""TorchRL environments: ``make_env(task, mode=..., action_horizon=...)`` is the one execution path,
``TransformedEnv(AdmitDiffEnv(task), ChunkExecution(mode, action_horizon))``."""

from __future__ import annotations

from admitdiff import keys


def make_env(task: str, *, mode: str, action_horizon: int, low_dim: bool = False, image_size: int | None = None,
             cameras: tuple[str, ...] | None = None, seed: int | None = None, **kwargs):
    """The env of ``task`` (one of keys.TASKS): a step takes a chunk (action_horizon, 28) and executes its
    points in ``mode`` ("admittance" or "position"). Other keyword args go to ``AdmitDiffEnv``."""
    if task not in keys.TASKS:
        raise ValueError(f"unknown task {task!r}; choices are {list(keys.TASKS)}")
    from torchrl.envs import TransformedEnv

    from admitdiff.envs.base import AdmitDiffEnv
    from admitdiff.envs.transforms import ChunkExecution

    transform = ChunkExecution(mode=mode, action_horizon=action_horizon)  # validates before the sim is built
    env = AdmitDiffEnv(task, low_dim=low_dim, image_size=image_size, cameras=cameras, seed=seed, **kwargs)
    return TransformedEnv(env, transform)


def make_robosuite_env(task: str, *, mode: str, action_horizon: int, **kwargs):
    """robosuite 1.5's own ``Door`` or ``Wipe`` (UR5e) through admitdiff's execution layer (outside benchmark)."""
    from admitdiff.envs.robosuite_env import make_robosuite_env as _make

    return _make(task, mode=mode, action_horizon=action_horizon, **kwargs)

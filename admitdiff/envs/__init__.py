"""TorchRL environments: ``make_env(task, mode=..., action_horizon=...)`` is the one execution path,
``TransformedEnv(AdmitDiffEnv(task), ChunkExecution(mode, action_horizon))``."""

from __future__ import annotations

from admitdiff import keys


def make_env(task: str, *, mode: str, action_horizon: int, low_dim: bool = False, image_size: int | None = None,
             cameras: tuple[str, ...] | None = None, seed: int | None = None, **kwargs):
    """The env of ``task`` (one of keys.ALL_TASKS): a step takes a chunk (action_horizon, 28) and executes its
    points in ``mode`` ("admittance" or "position"). Other keyword args go to ``AdmitDiffEnv`` (ours) or
    ``RobosuiteEnv`` (``robosuite:door`` / ``robosuite:wipe``: low-dimensional only, no cameras)."""
    if keys.is_robosuite(task):
        if cameras:
            raise ValueError(f"{task}: robosuite tasks run with low-dimensional observations only (no cameras)")
        return make_robosuite_env(task, mode=mode, action_horizon=action_horizon, seed=seed, **kwargs)
    if task not in keys.TASKS:
        raise ValueError(f"unknown task {task!r}; choices are {list(keys.ALL_TASKS)}")
    from torchrl.envs import TransformedEnv

    from admitdiff.envs.base import AdmitDiffEnv
    from admitdiff.envs.transforms import ChunkExecution

    transform = ChunkExecution(mode=mode, action_horizon=action_horizon)  # validates before the sim is built
    env = AdmitDiffEnv(task, low_dim=low_dim, image_size=image_size, cameras=cameras, seed=seed, **kwargs)
    return TransformedEnv(env, transform)


def task_config(task: str):
    """The task's validated YAML: ``TaskConfig`` (``conf/task/<task>.yaml``, with the task's own check of its
    params) or, for a robosuite task, ``RobosuiteConfig`` (``conf/robosuite/<name>.yaml``). Both have
    ``episode_seconds``."""
    if keys.is_robosuite(task):
        from admitdiff.envs.robosuite_env import RobosuiteConfig, robosuite_name

        return RobosuiteConfig.load(robosuite_name(task))
    from admitdiff.sim.tasks.base import load_task_config

    return load_task_config(task)


def object_state_dim(task: str) -> int:
    """Length of the task's ``object_state`` observation."""
    if keys.is_robosuite(task):
        from admitdiff.envs.robosuite_env import object_state_dim as dim

        return dim(task)
    from admitdiff.sim.tasks.base import task_class

    return int(task_class(task).object_state_dim)


def make_robosuite_env(task: str, *, mode: str, action_horizon: int, **kwargs):
    """robosuite 1.5's own ``Door`` or ``Wipe`` (UR5e) through admitdiff's execution layer (outside benchmark);
    ``task`` is robosuite's class name or admitdiff's task name (``robosuite:door``, ``robosuite:wipe``)."""
    from admitdiff.envs.robosuite_env import make_robosuite_env as _make

    return _make(task, mode=mode, action_horizon=action_horizon, **kwargs)

"""TorchRL environments over the MuJoCo tasks.

``AdmitDiffEnv`` is the 10 Hz base env: one ``step`` consumes ONE action point (28,) = [pos 3 | rot6d 6 |
fingers 16 | F_d 3] (world frame, SI, FORCE SIGN of keys.py) and runs the 50 physics steps of one policy
step through ``sim.executor.Executor``. It is always stepped through ``envs.transforms.ChunkExecution``
(``envs.make_env`` builds the pair), which owns the execution mode and the action horizon. The
per-physics-step traces of a step (measured and desired force, desired, commanded and actual position;
each (50, 3)) and the safety-limit counts are part of the observation, for metrics.

World seeds: every reset draws the episode's world seed from the env's RNG (seeded by ``set_seed``) in
[EPISODE_SEED_MIN, 2^31), and reports it as ``episode_seed``; demonstration collection uses seeds below
EPISODE_SEED_MIN, so no evaluation episode replays a training world. A caller that must replay a given
world (a demonstrator) names it with ``base_env.seed_next_episode(seed)`` before ``reset``.

Reward: 1.0 on the step the success predicate first holds, else 0. ``terminated`` on success (unless
``end_on_success=False``, as demonstrations run to their end) or on a task failure (jam, broken tip);
``truncated`` at the task's time limit.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from admitdiff import geometry_np as gnp
from admitdiff import keys
from admitdiff.sim.executor import MODES, Executor

EPISODE_SEED = "episode_seed"
EPISODE_SEED_MIN = 1_000_000  # world seeds of env episodes; demonstration collection stays below
# the 500 Hz trace keys of the observation and the StepTrace field each one holds
TRACE_FIELDS = {keys.TRACE_FORCE: "force", keys.TRACE_FORCE_DESIRED: "force_desired",
                keys.TRACE_POS_DESIRED: "pos_desired", keys.TRACE_POS_CMD: "pos_cmd", keys.TRACE_POS: "pos"}
TRACE_KEYS = tuple(TRACE_FIELDS)


def _world_seed(seed) -> int:
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"world seed must be an int >= 0, got {seed!r}")
    return int(seed)


class ExecutionEnv(EnvBase):
    """The 10 Hz env around any sim the ``Executor`` drives (our MuJoCo tasks, robosuite's): one action point
    per step, the common observation keys, the 500 Hz traces and limit counts, reward and termination.

    A subclass sets ``self.sim`` (``robot``, ``object_state()``, ``success()``, ``failure()``, ``close()``),
    ``self.executor``, ``self.max_steps``, then calls ``_make_specs``; it may add observation keys through
    ``_extra_specs`` / ``_extra_obs`` and builds the world of a world seed in ``_reset_world(seed)``. Every
    reset's world seed is the one named by ``seed_next_episode`` or else drawn from the env's RNG (seeded by
    ``set_seed``) in [EPISODE_SEED_MIN, 2^31), and observed as ``episode_seed``.
    ``ChunkExecution`` sets the execution mode through :meth:`set_execution_mode` (the one place it is set).
    """

    batch_locked = True

    def __init__(self, device: str = "cpu", end_on_success: bool = True, seed: int | None = None):
        super().__init__(device=device, batch_size=torch.Size([]))
        self._t = 0
        self._succeeded = False
        self.end_on_success = bool(end_on_success)
        self._rng = np.random.default_rng(seed)   # the stream the episodes' world seeds are drawn from
        self.episode_seed = -1

    # the execution settings the transform drives
    def set_execution_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        self.executor.mode = mode

    @property
    def execution_mode(self) -> str:
        return self.executor.mode

    @property
    def substeps(self) -> int:
        """Physics steps per policy step (50)."""
        return self.executor.substeps

    # hooks
    def _extra_specs(self) -> dict:
        return {}

    def _extra_obs(self) -> dict[str, torch.Tensor]:
        return {}

    def _reset_world(self, seed: int) -> None:
        raise NotImplementedError

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _finger_spec(self):
        return Unbounded(shape=(keys.FINGER_DIM,), dtype=torch.float64)

    # specs
    def _make_specs(self) -> None:
        f64 = torch.float64
        n = self.executor.substeps
        obs = {
            keys.EE_POS: Unbounded(shape=(3,), dtype=f64),
            keys.EE_ROT6D: Bounded(low=-1.0, high=1.0, shape=(6,), dtype=f64),
            keys.FINGERS: self._finger_spec(),
            keys.WRENCH: Unbounded(shape=(6,), dtype=f64),
            keys.WRENCH_EE: Unbounded(shape=(6,), dtype=f64),
            keys.OBJECT_STATE: Unbounded(shape=(int(np.asarray(self.sim.object_state()).shape[0]),), dtype=f64),
            keys.SUCCESS: Bounded(low=0, high=1, shape=(1,), dtype=torch.bool),
            keys.TRACE_LIMITS: Unbounded(shape=(len(keys.LIMIT_NAMES),), dtype=torch.int64),
            EPISODE_SEED: Unbounded(shape=(1,), dtype=torch.int64),
            **self._extra_specs(),
        }
        for k in TRACE_KEYS:
            obs[k] = Unbounded(shape=(n, 3), dtype=f64)
        self.observation_spec = Composite(obs, shape=())
        r = self.sim.robot
        lo, hi = r.workspace   # the robot contract's box (m, world)
        low = np.concatenate([lo, -np.ones(6), r.finger_range[:, 0], -np.full(3, 200.0)])
        high = np.concatenate([hi, np.ones(6), r.finger_range[:, 1], np.full(3, 200.0)])
        self.action_spec = Bounded(low=torch.as_tensor(low), high=torch.as_tensor(high), shape=(keys.ACTION_DIM,),
                                   dtype=f64)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        flag = lambda: Bounded(low=0, high=1, shape=(1,), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=())

    def _observation(self, trace=None) -> dict[str, torch.Tensor]:
        # numpy then one torch.from_numpy per key: torch.tensor / torch ops on these tiny arrays cost ~10x more,
        # and this runs once per policy step
        r = self.sim.robot
        obs = {
            keys.EE_POS: _f64(r.ee_pos(), copy=True),
            keys.EE_ROT6D: _f64(_rotation6d(r.ee_mat())),
            keys.FINGERS: _f64(r.fingers(), copy=True),
            keys.WRENCH: _f64(r.wrench("world"), copy=True),
            keys.WRENCH_EE: _f64(r.wrench("ee"), copy=True),
            keys.OBJECT_STATE: _f64(self.sim.object_state(), copy=True),
            keys.SUCCESS: _flag(self._succeeded),
            EPISODE_SEED: torch.from_numpy(np.array([self.episode_seed], np.int64)),
            **self._extra_obs(),
        }
        if trace is None:
            zeros = np.zeros((self.executor.substeps, 3))
            obs.update({k: torch.from_numpy(zeros.copy()) for k in TRACE_KEYS})
            obs[keys.TRACE_LIMITS] = torch.zeros(len(keys.LIMIT_NAMES), dtype=torch.int64)
        else:
            for key, field in TRACE_FIELDS.items():
                obs[key] = _f64(getattr(trace, field))  # a step's traces are its own new arrays: no copy
            obs[keys.TRACE_LIMITS] = torch.from_numpy(np.array([trace.limits[k] for k in keys.LIMIT_NAMES], np.int64))
        return obs

    # EnvBase API
    def seed_next_episode(self, seed: int) -> None:
        """The world seed of the next reset only (a demonstration's ``seed + i``); later resets draw again."""
        self._queued = (_world_seed(seed), *self._queued)

    def schedule_episodes(self, seeds) -> None:
        """The world seeds of the next resets, in order (an evaluation's share of its episode seeds); once they
        are used up, resets draw from the env's RNG again."""
        self._queued = (*self._queued, *(_world_seed(s) for s in seeds))

    _queued: tuple[int, ...] = ()   # the world seeds of the next resets, in order

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if self._queued:
            seed, self._queued = self._queued[0], self._queued[1:]
        else:
            seed = int(self._rng.integers(EPISODE_SEED_MIN, 2**31 - 1))
        self.episode_seed = int(seed)
        self._reset_world(self.episode_seed)
        self.executor.reset()
        # the first knot asks for no force, not for the sensor's noise at rest
        self.executor.last_point[keys.ACTION_FORCE] = 0.0
        self._t = 0
        self._succeeded = False
        td = TensorDict(self._observation(), batch_size=())
        for k in ("done", "terminated", "truncated"):
            td.set(k, torch.tensor([False]))
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != (keys.ACTION_DIM,):
            raise ValueError(f"{self.task_name}: action must have shape ({keys.ACTION_DIM},), got {tuple(action.shape)}")
        trace = self.executor.execute(action.detach().to(torch.float64).cpu().numpy())
        self._t += 1
        newly = False
        if not self._succeeded and self.sim.success():
            self._succeeded = newly = True
        failed = self.sim.failure() is not None
        terminated = (self._succeeded and self.end_on_success) or failed
        truncated = (self._t >= self.max_steps) and not terminated
        obs = self._observation(trace)
        obs["reward"] = torch.from_numpy(np.array([1.0 if newly else 0.0], np.float32))
        obs["done"], obs["terminated"], obs["truncated"] = (_flag(terminated or truncated), _flag(terminated),
                                                            _flag(truncated))
        return TensorDict(obs, batch_size=())

    _owns_sim = True  # a sim handed in by the caller (a collection worker's) outlives the env

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._owns_sim:
            self.sim.close()
        super().close(raise_if_closed=raise_if_closed)


def _rotation6d(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (6,) rotation6d: the first two columns of R (keys.py convention)."""
    return gnp.matrix_to_rotation6d(np.asarray(R, dtype=np.float64).reshape(3, 3))


def _f64(x, copy: bool = False) -> torch.Tensor:
    """A float64 tensor over ``x`` (a copy with ``copy``: a robot reading may be a live view of MjData)."""
    return torch.from_numpy(np.array(x, dtype=np.float64) if copy else np.ascontiguousarray(x, dtype=np.float64))


def _flag(b: bool) -> torch.Tensor:
    """(1,) bool tensor."""
    return torch.from_numpy(np.array([bool(b)]))


class AdmitDiffEnv(ExecutionEnv):
    """One task of admitdiff as a TorchRL env (batch size [], CPU). Step it through ``ChunkExecution``.

    Keyword Args:
        image_size (int, optional): camera image side (px); default the task YAML's.
        cameras (tuple of str, optional): cameras to render each step (default the task's); ``low_dim``
            renders none.
        seed (int, optional): seeds the RNG the episodes' world seeds are drawn from.
        sim (TaskSim, optional): reuse a built sim of this task (a collection worker's); it is closed
            with the env.
        end_on_success (bool): terminate on the step the task succeeds (default True; demonstrations run
            until the demonstrator is done).
        max_seconds (float, optional): time limit (s) of an episode; default the task's ``episode_seconds``.
        admittance_overrides (dict, optional): fields of the task's admittance config to replace.
    """

    def __init__(self, task: str, *, image_size: int | None = None, cameras: tuple[str, ...] | None = None,
                 low_dim: bool = False, seed: int | None = None, device: str = "cpu", sim=None,
                 end_on_success: bool = True, max_seconds: float | None = None,
                 admittance_overrides: dict | None = None):
        super().__init__(device=device, end_on_success=end_on_success, seed=seed)
        from admitdiff.control.admittance import AdmittanceConfig
        from admitdiff.sim.tasks.base import TaskConfig, TaskSim

        owns_sim = sim is None
        if sim is not None:
            if sim.task.name != task:
                raise ValueError(f"AdmitDiffEnv({task!r}): the given sim runs task {sim.task.name!r}")
            cfg = sim.task.cfg
            cams = tuple(sim.scene_cfg.cameras) if sim.cameras is not None else ()
        else:
            cfg = TaskConfig.load(task)
            cams = () if low_dim else tuple(cameras if cameras is not None else cfg.cameras)
            sim = TaskSim(task, cfg, render=bool(cams), image_size=image_size, cameras=cams)
        self._owns_sim = owns_sim
        self.task_name, self.low_dim, self.cameras, self.sim = task, not cams, cams, sim
        self.executor = Executor(self.sim, AdmittanceConfig.from_dict(cfg.admittance, admittance_overrides))
        seconds = cfg.episode_seconds if max_seconds is None else float(max_seconds)
        self.max_steps = max(1, int(round(seconds / keys.POLICY_DT)))
        self.params: dict[str, float] = {}
        self._make_specs()

    def _extra_specs(self) -> dict:
        s = self.sim.scene_cfg.image_size
        out = {}
        for cam in self.cameras:
            out[keys.CAMERA_KEYS[cam]] = Bounded(low=0, high=255, shape=(3, s, s), dtype=torch.uint8)
        return out

    def _extra_obs(self) -> dict[str, torch.Tensor]:
        out = {}
        for cam, img in self.sim.render().items():
            out[keys.CAMERA_KEYS[cam]] = torch.from_numpy(img)
        return out

    def _reset_world(self, seed: int) -> None:
        self.params = self.sim.reset(seed=seed)

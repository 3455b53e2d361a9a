"""TorchRL environments over the MuJoCo tasks.

``AdmitDiffEnv`` is a 10 Hz env: one ``step`` consumes ONE action point (28,) = [pos 3 | rot6d 6 |
fingers 16 | F_d 3] (world frame, SI, FORCE SIGN of keys.py) and runs the 50 physics steps of one policy
step through ``sim.executor.Executor`` (interpolation from the previous point, admittance against the live
F/T at 500 Hz, or plain position tracking in ``position`` mode). The per-physics-step traces of that step
(measured and desired force, desired, commanded and actual position; each (50, 3)) are part of the
observation, for metrics.

``ChunkExecution`` (``envs.transforms``) is the transform a chunk policy uses: it takes a (Ta, 28) chunk
and executes its points one policy step each.

World seeds: every reset draws the episode's world seed from the env's RNG (seeded by ``set_seed``) in
[EPISODE_SEED_MIN, 2^31), and reports it as ``episode_seed``; demonstration collection uses seeds below
EPISODE_SEED_MIN, so no env episode (evaluation) replays a training world.

Reward: 1.0 on the step the success predicate first holds, else 0. ``terminated`` on success or on a task
failure (jam, broken tip); ``truncated`` at the task's time limit.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.sim.executor import MODES, Executor

EPISODE_SEED = "episode_seed"
EPISODE_SEED_MIN = 1_000_000  # world seeds of env episodes; demonstration collection stays below
TRACE_KEYS = (keys.TRACE_FORCE, keys.TRACE_FORCE_DESIRED, keys.TRACE_POS_DESIRED, keys.TRACE_POS_CMD, keys.TRACE_POS)


class ExecutionEnv(EnvBase):
    """The 10 Hz env around any sim the ``Executor`` drives (our MuJoCo tasks, robosuite's): one action point
    per step, the common observation keys and the 500 Hz traces, reward/termination, ChunkExecution support.

    A subclass sets ``self.sim`` (``robot``, ``object_state()``, ``success()``, ``failure()``, ``close()``),
    ``self.executor``, ``self.max_steps``, then calls ``_make_specs``; it may add observation keys through
    ``_extra_specs`` / ``_extra_obs`` and randomizes the world in ``_reset_world``.
    """

    batch_locked = True

    def __init__(self, device: str = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([]))
        self._t = 0
        self._succeeded = False
        self.chunk_traces: list | None = None  # set by ChunkExecution to collect a chunk's traces

    # hooks
    def _extra_specs(self) -> dict:
        return {}

    def _extra_obs(self) -> dict[str, torch.Tensor]:
        return {}

    def _reset_world(self) -> None:
        raise NotImplementedError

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
            keys.OBJECT_STATE: Unbounded(shape=(int(np.asarray(self.sim.object_state()).shape[0]),), dtype=f64),
            keys.SUCCESS: Bounded(low=0, high=1, shape=(1,), dtype=torch.bool),
            **self._extra_specs(),
        }
        for k in TRACE_KEYS:
            obs[k] = Unbounded(shape=(n, 3), dtype=f64)
        self.observation_spec = Composite(obs, shape=())
        r = self.sim.robot
        low = np.concatenate([r.lo, -np.ones(6), r.finger_range[:, 0], -np.full(3, 200.0)])
        high = np.concatenate([r.hi, np.ones(6), r.finger_range[:, 1], np.full(3, 200.0)])
        self.action_spec = Bounded(low=torch.as_tensor(low), high=torch.as_tensor(high), shape=(keys.ACTION_DIM,),
                                   dtype=f64)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        flag = lambda: Bounded(low=0, high=1, shape=(1,), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=())

    def _observation(self, traces=None) -> dict[str, torch.Tensor]:
        r = self.sim.robot
        obs = {
            keys.EE_POS: torch.as_tensor(np.array(r.ee_pos())),
            keys.EE_ROT6D: geo.matrix_to_rotation6d(torch.as_tensor(np.array(r.ee_mat()))),
            keys.FINGERS: torch.as_tensor(r.fingers()),
            keys.WRENCH: torch.as_tensor(r.wrench()),
            keys.OBJECT_STATE: torch.as_tensor(np.asarray(self.sim.object_state(), dtype=np.float64)),
            keys.SUCCESS: torch.tensor([self._succeeded]),
            **self._extra_obs(),
        }
        if traces is None:
            zeros = torch.zeros(self.executor.substeps, 3, dtype=torch.float64)
            obs.update({k: zeros.clone() for k in TRACE_KEYS})
        else:
            obs[keys.TRACE_FORCE] = torch.as_tensor(traces.force)
            obs[keys.TRACE_FORCE_DESIRED] = torch.as_tensor(traces.force_desired)
            obs[keys.TRACE_POS_DESIRED] = torch.as_tensor(traces.pos_desired)
            obs[keys.TRACE_POS_CMD] = torch.as_tensor(traces.pos_cmd)
            obs[keys.TRACE_POS] = torch.as_tensor(traces.pos)
        return obs

    # EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._reset_world()
        self.executor.reset()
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
        traces = self.executor.execute(action.detach().to(torch.float64).cpu().numpy())
        self._t += 1
        newly = False
        if not self._succeeded and self.sim.success():
            self._succeeded = newly = True
        failed = self.sim.failure() is not None
        terminated = self._succeeded or failed
        truncated = (self._t >= self.max_steps) and not terminated
        obs = self._observation(traces)
        if self.chunk_traces is not None:
            self.chunk_traces.append({k: obs[k] for k in TRACE_KEYS})
        td = TensorDict(obs, batch_size=())
        td.set("reward", torch.tensor([1.0 if newly else 0.0]))
        td.set("done", torch.tensor([terminated or truncated]))
        td.set("terminated", torch.tensor([terminated]))
        td.set("truncated", torch.tensor([truncated]))
        return td

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.sim.close()
        super().close(raise_if_closed=raise_if_closed)


class AdmitDiffEnv(ExecutionEnv):
    """One task of admitdiff as a TorchRL env (batch size [], CPU)."""

    def __init__(self, task: str, mode: str = "admittance", *, image_size: int | None = None,
                 cameras: tuple[str, ...] | None = None, low_dim: bool = False, seed: int | None = None,
                 device: str = "cpu", admittance_overrides: dict | None = None):
        super().__init__(device=device)
        from admitdiff.control.admittance import AdmittanceConfig
        from admitdiff.sim.tasks.base import TaskConfig, TaskSim

        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        cfg = TaskConfig.load(task)
        cams = () if low_dim else tuple(cameras if cameras is not None else cfg.cameras)
        self.task_name, self.mode, self.low_dim, self.cameras = task, mode, low_dim, cams
        self.sim = TaskSim(task, cfg, render=bool(cams), image_size=image_size, cameras=cams)
        adm = dict(cfg.admittance, **(admittance_overrides or {}))
        self.executor = Executor(self.sim, AdmittanceConfig.from_dict(adm), mode)
        self.max_steps = int(round(cfg.episode_seconds / keys.POLICY_DT))
        self._rng = np.random.default_rng(seed)
        self.episode_seed = -1
        self._make_specs()

    def _extra_specs(self) -> dict:
        s = self.sim.scene_cfg.image_size
        out = {EPISODE_SEED: Unbounded(shape=(1,), dtype=torch.int64)}
        for cam in self.cameras:
            out[keys.CAMERA_KEYS[cam]] = Bounded(low=0, high=255, shape=(3, s, s), dtype=torch.uint8)
        return out

    def _extra_obs(self) -> dict[str, torch.Tensor]:
        out = {EPISODE_SEED: torch.tensor([self.episode_seed], dtype=torch.int64)}
        for cam, img in self.sim.render().items():
            out[keys.CAMERA_KEYS[cam]] = torch.from_numpy(img)
        return out

    def _reset_world(self) -> None:
        self.episode_seed = int(self._rng.integers(EPISODE_SEED_MIN, 2**31 - 1))
        self.params = self.sim.reset(seed=self.episode_seed)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

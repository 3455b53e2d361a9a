"""One execution path: the evaluation's collector, the demonstrator and a direct Executor loop give the same
500 Hz traces for the same world and the same points; chunks of Ta points come back with every physics step."""

import functools

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv

from admitdiff import keys
from admitdiff.demos import TRACE_KEYS, run_episode
from admitdiff.demos.base import DEMO_POINT, make_sim
from admitdiff.envs.transforms import CHUNK_VALID, TRACE_VALID
from admitdiff.evaluation.policy_module import ChunkPolicy
from admitdiff.evaluation.rollout import _make_env as evaluation_env
from admitdiff.sim.executor import Executor

from policy_helpers import tiny_drawer_policy

pytestmark = pytest.mark.mujoco
SEED, SECONDS = 21, 2.0   # a demonstration world (seed < EPISODE_SEED_MIN), 20 policy steps


@pytest.fixture(scope="module")
def demo():
    return run_episode("drawer", SEED, max_seconds=SECONDS)


def _direct_executor_traces(points: np.ndarray) -> dict[str, np.ndarray]:
    """The plainest loop: reset the world, an Executor, one execute() per point."""
    sim = make_sim("drawer")
    sim.reset(seed=SEED)
    ex = Executor(sim, sim.task.cfg.admittance_config())
    ex.last_point[keys.ACTION_FORCE] = 0.0   # the first knot asks for no force (as the env's reset)
    out = {k: [] for k in TRACE_KEYS}
    fields = {keys.TRACE_FORCE: "force", keys.TRACE_FORCE_DESIRED: "force_desired", keys.TRACE_POS_CMD: "pos_cmd",
              keys.TRACE_POS_DESIRED: "pos_desired", keys.TRACE_POS: "pos"}
    for p in points:
        tr = ex.execute(p)
        for k in TRACE_KEYS:
            out[k].append(getattr(tr, fields[k]).copy())
    sim.close()
    return {k: np.stack(v) for k, v in out.items()}   # (T, 50, 3)


def _evaluation_env_traces(points: np.ndarray, ta: int) -> dict[str, np.ndarray]:
    """The evaluation's env (the same builder rollout.evaluate uses), the same points in chunks of ``ta``."""
    env = evaluation_env("drawer", "admittance", ta, (), 96)
    env.base_env.seed_next_episode(SEED)
    td = env.reset()
    out = {k: [] for k in TRACE_KEYS}
    for i in range(0, len(points), ta):
        nxt = env.step(td.set("action", torch.from_numpy(points[i:i + ta].copy())))["next"]
        assert bool(nxt[CHUNK_VALID].all())
        for k in TRACE_KEYS:
            out[k].append(nxt[k].reshape(ta, keys.SUBSTEPS, 3).numpy())
        td = nxt
    env.close()
    return {k: np.concatenate(v) for k, v in out.items()}


def test_same_world_same_points_same_traces_on_every_path(demo):
    points = demo.steps[DEMO_POINT]                      # (20, 28) what the demonstrator commanded
    assert len(points) == round(SECONDS / keys.POLICY_DT)
    direct = _direct_executor_traces(points)
    for name, traces in (("evaluation Ta=1", _evaluation_env_traces(points, 1)),
                         ("evaluation Ta=4", _evaluation_env_traces(points, 4)),
                         ("demonstrator", {k: demo.steps[k] for k in TRACE_KEYS})):
        for k in TRACE_KEYS:
            assert np.array_equal(traces[k], direct[k]), f"{name}: {k} differs from the direct Executor loop"
    # and the traces are physics, not zeros: the arm moved and reached each point's position
    assert np.ptp(direct[keys.TRACE_POS][..., 0]) > 0.01
    np.testing.assert_array_equal(direct[keys.TRACE_POS_DESIRED][:, -1], points[:, keys.ACTION_POS])


def test_collector_over_parallel_workers_runs_chunks_batched():
    ta = 4
    pol = tiny_drawer_policy(ta)
    calls = []
    predict = pol.predict_chunk
    pol.predict_chunk = lambda obs, *a, **k: calls.append(obs[keys.EE_POS].shape) or predict(obs, *a, **k)
    env = ParallelEnv(2, functools.partial(evaluation_env, "drawer", "admittance", ta, (), 96))
    env.set_seed(5)
    collector = Collector(env, ChunkPolicy(policy=pol, seed=0), frames_per_batch=4, total_frames=4,
                          trust_policy=True, auto_register_policy_transforms=False)
    (batch,) = list(collector)
    collector.shutdown()
    assert batch.batch_size == (2, 2)                                   # 2 envs x 2 chunks
    assert batch["action"].shape == (2, 2, ta, keys.ACTION_DIM)
    # every forward pass serves both envs at once (the collector may run one ahead of the batch it returns)
    assert len(calls) >= 2 and all(c == (2, pol.config.obs_horizon, 3) for c in calls)
    nxt = batch["next"]
    assert nxt[keys.TRACE_POS].shape == (2, 2, ta * keys.SUBSTEPS, 3) and bool(nxt[TRACE_VALID].all())
    # each executed step ends on its point's position: the interpolant reaches the chunk's knots
    reached = nxt[keys.TRACE_POS_DESIRED].reshape(2, 2, ta, keys.SUBSTEPS, 3)[..., -1, :]
    torch.testing.assert_close(reached, batch["action"][..., keys.ACTION_POS], rtol=0, atol=1e-12)
    # the second chunk's window is the first chunk's last To observations
    torch.testing.assert_close(batch[keys.EE_POS][:, 1], nxt[keys.EE_POS][:, 0])

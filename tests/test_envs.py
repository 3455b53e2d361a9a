"""TorchRL envs over the tasks: specs, batched envs, seeding, the chunk-execution transform, bad input."""

import functools

import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from admitdiff import keys
from admitdiff.envs import make_env
from admitdiff.envs.base import AdmitDiffEnv
from admitdiff.envs.transforms import CHUNK_VALID, TRACE_VALID, ChunkExecution
from admitdiff.evaluation.rollout import _make_env as evaluation_env
from admitdiff.sim.tasks.base import task_class

pytestmark = pytest.mark.mujoco


def _implemented():
    out = []
    for t in keys.TASKS:
        try:
            task_class(t)
            out.append(t)
        except NotImplementedError:
            pass
    return out


IMPLEMENTED = _implemented()


@pytest.mark.parametrize("task", IMPLEMENTED)
def test_evaluation_env_is_the_chunk_path(task):
    """The env the evaluation builds is TransformedEnv(AdmitDiffEnv, ChunkExecution), specs checked, low-dim
    and with both cameras."""
    for cams in ((), ("global", "palm")):
        env = evaluation_env(task, "admittance", 3, cams, 64)
        assert isinstance(env.transform, ChunkExecution) and isinstance(env.base_env, AdmitDiffEnv)
        check_env_specs(env)
        td = env.reset()
        assert td[keys.EE_POS].shape == (3, 3) and td[keys.TRACE_FORCE].shape == (3 * keys.SUBSTEPS, 3)
        if cams:
            assert td[keys.IMAGE_GLOBAL].dtype == torch.uint8 and td[keys.IMAGE_GLOBAL].shape == (3, 3, 64, 64)
        env.close()


def _hold(env, n):
    return torch.as_tensor(env.base_env.executor.current_point()).expand(n, keys.ACTION_DIM).clone()


@pytest.mark.parametrize("mode", ["admittance", "position"])
def test_chunk_execution_transform(mode):
    env = make_env("drawer", low_dim=True, seed=1, action_horizon=3, mode=mode)
    td = env.reset()
    base = env.base_env
    assert base.execution_mode == mode  # the transform is the one place the mode is set
    hold = _hold(env, 3)
    td["action"] = hold
    out = env.step(td)["next"]
    n = 3 * keys.SUBSTEPS
    assert out[keys.TRACE_FORCE].shape == (n, 3) and bool(out[TRACE_VALID].all()) and bool(out[CHUNK_VALID].all())
    assert base._t == 3
    assert torch.isfinite(out[keys.TRACE_POS]).all()
    # every step's observation is stacked; its last entry is the env's state now, the traces are 500 Hz
    assert torch.equal(out[keys.EE_POS][-1], torch.as_tensor(base.sim.robot.ee_pos()))
    assert torch.equal(out[keys.TRACE_POS][-1], out[keys.EE_POS][-1])
    # holding the current pose: the arm stays within a few mm
    assert (out[keys.TRACE_POS] - hold[0, :3]).norm(dim=-1).max() < 5e-3
    bad = hold.clone()
    bad[1, 0] = float("nan")
    t0 = base.sim.data.time
    with pytest.raises(ValueError, match="NaN"):
        env.step(td.set("action", bad))
    for wrong in (torch.zeros(3, 27, dtype=torch.float64), _hold(env, 4)):  # layout, and a chunk of another Ta
        with pytest.raises(ValueError, match=r"\(3, 28\)"):
            env.step(td.set("action", wrong))
    assert base.sim.data.time == t0  # refused before any physics step
    env.close()


def test_episode_ending_inside_a_chunk_pads_and_marks_the_steps():
    """Time limit after 5 steps with Ta = 3: the second chunk runs 2 points; the third entry repeats the
    last executed one and the masks say which steps ran."""
    env = make_env("drawer", low_dim=True, seed=2, action_horizon=3, mode="admittance", max_seconds=0.5)
    td = env.reset()
    hold = _hold(env, 3)
    first = env.step(td.set("action", hold))["next"]
    assert not bool(first["done"])
    out = env.step(first.clone().set("action", hold))["next"]
    assert bool(out["done"]) and bool(out["truncated"]) and env.base_env._t == 5
    assert out[CHUNK_VALID].tolist() == [True, True, False]
    assert int(out[TRACE_VALID].sum()) == 2 * keys.SUBSTEPS
    assert torch.equal(out[keys.EE_POS][2], out[keys.EE_POS][1])
    assert bool((out[keys.TRACE_POS][2 * keys.SUBSTEPS:] == 0).all())
    assert torch.equal(out[keys.TRACE_POS][2 * keys.SUBSTEPS - 1], out[keys.EE_POS][1])
    env.close()


def test_seeding_is_reproducible():
    def run(seed):
        env = make_env("drawer", low_dim=True, mode="admittance", action_horizon=1)
        env.set_seed(seed)
        td = env.reset()
        torch.manual_seed(0)
        r = env.rollout(3, auto_reset=False, tensordict=td)
        env.close()
        return td[keys.OBJECT_STATE], r["next", keys.EE_POS]

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])


def test_serial_and_parallel_envs():
    make = functools.partial(make_env, "drawer", low_dim=True, mode="admittance", action_horizon=2)
    for cls in (SerialEnv, ParallelEnv):
        env = cls(2, make)
        env.set_seed(0)
        check_env_specs(env)
        td = env.rollout(2)
        assert td.batch_size == (2, 2)
        obj = td[keys.OBJECT_STATE][:, 0, 0]
        assert not torch.equal(obj[0], obj[1])  # workers are seeded differently
        env.close()


def test_parallel_env_executes_the_same_motion_as_serial():
    """A ParallelEnv worker reuses its shared-memory action buffer; the executor must keep a copy of the last
    point (its next interpolation knot). A ramp of points gives identical tracking in both, to the bit."""
    make = functools.partial(make_env, "drawer", low_dim=True, mode="admittance", action_horizon=1)
    reached = {}
    for cls in (SerialEnv, ParallelEnv):
        env = cls(2, make)
        env.set_seed(0)
        td = env.reset()
        a = torch.zeros(2, 1, keys.ACTION_DIM, dtype=torch.float64)
        a[:, 0, keys.ACTION_ROT6D] = td[keys.EE_ROT6D][:, -1]
        path = []
        for t in range(4):
            a[:, 0, keys.ACTION_POS] = torch.tensor([0.45 + 0.01 * (t + 1), 0.0, 0.30])   # 10 cm/s along +x
            td = env.step(td.set("action", a.clone())).get("next").clone()
            path.append(td[keys.EE_POS][:, -1])
        reached[cls.__name__] = torch.stack(path)
        env.close()
    assert torch.equal(reached["SerialEnv"], reached["ParallelEnv"])
    # with the interpolation's velocity feed-forward the arm keeps up with the ramp (a lagging copy did not)
    assert float((reached["SerialEnv"][-1, :, 0] - 0.49).abs().max()) < 0.008   # the aliased copy lagged 16 mm


def test_unknown_task_and_mode():
    with pytest.raises(ValueError, match="choices"):
        make_env("pour", mode="admittance", action_horizon=8)
    with pytest.raises(ValueError, match="choices"):
        make_env("drawer", mode="impedance", action_horizon=8, low_dim=True)
    with pytest.raises(ValueError, match="action_horizon"):
        make_env("drawer", mode="admittance", action_horizon=0, low_dim=True)

"""TorchRL envs over the tasks: specs, batched envs, seeding, the chunk-execution transform, bad input."""

import functools

import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from admitdiff import keys
from admitdiff.envs import make_env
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
def test_check_env_specs_low_dim_and_images(task):
    env = make_env(task, low_dim=True, seed=0)
    check_env_specs(env)
    env.close()
    env = make_env(task, seed=0, image_size=64, cameras=("global", "palm"))
    check_env_specs(env)
    td = env.reset()
    assert td[keys.IMAGE_GLOBAL].dtype == torch.uint8 and td[keys.IMAGE_GLOBAL].shape == (3, 64, 64)
    env.close()


@pytest.mark.parametrize("mode", ["admittance", "position"])
def test_chunk_execution_transform(mode):
    env = make_env("drawer", low_dim=True, seed=1, chunk=True, action_horizon=3, mode=mode)
    check_env_specs(env)
    td = env.reset()
    base = env.base_env
    hold = torch.as_tensor(base.executor.current_point()).expand(16, keys.ACTION_DIM).clone()  # a 16-point prediction
    td["action"] = hold
    out = env.step(td)["next"]
    n = 3 * keys.SUBSTEPS
    assert out[keys.TRACE_FORCE].shape == (n, 3) and bool(out["trace_valid"].all())
    assert base._t == 3  # 3 of the 16 points executed
    assert torch.isfinite(out[keys.TRACE_POS]).all()
    # holding the current pose: the arm stays within a few mm
    assert (out[keys.TRACE_POS] - hold[0, :3]).norm(dim=-1).max() < 5e-3
    assert base.executor.mode == mode
    bad = hold.clone()
    bad[1, 0] = float("nan")
    t0 = base.sim.data.time
    with pytest.raises(ValueError, match="NaN"):
        env.step(td.set("action", bad))
    assert base.sim.data.time == t0  # refused before any physics step
    with pytest.raises(ValueError, match="28"):
        env.step(td.set("action", torch.zeros(8, 27, dtype=torch.float64)))
    env.close()


def test_seeding_is_reproducible():
    def run(seed):
        env = make_env("drawer", low_dim=True)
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
    make = functools.partial(make_env, "drawer", low_dim=True)
    for cls in (SerialEnv, ParallelEnv):
        env = cls(2, make)
        env.set_seed(0)
        check_env_specs(env)
        td = env.rollout(2)
        assert td.batch_size == (2, 2)
        obj = td[keys.OBJECT_STATE][:, 0]
        assert not torch.equal(obj[0], obj[1])  # workers are seeded differently
        env.close()


def test_parallel_env_executes_the_same_motion_as_serial():
    """A ParallelEnv worker reuses its shared-memory action buffer; the executor must keep a copy of the last
    point (its next interpolation knot). A ramp of points gives identical tracking in both, to the bit."""
    make = functools.partial(make_env, "drawer", low_dim=True)
    reached = {}
    for cls in (SerialEnv, ParallelEnv):
        env = cls(2, make)
        env.set_seed(0)
        td = env.reset()
        a = torch.zeros(2, keys.ACTION_DIM, dtype=torch.float64)
        a[:, keys.ACTION_ROT6D] = td[keys.EE_ROT6D]
        path = []
        for t in range(4):
            a[:, keys.ACTION_POS] = torch.tensor([0.45 + 0.01 * (t + 1), 0.0, 0.30])   # 10 cm/s along +x
            td = env.step(td.set("action", a.clone())).get("next").clone()
            path.append(td[keys.EE_POS])
        reached[cls.__name__] = torch.stack(path)
        env.close()
    assert torch.equal(reached["SerialEnv"], reached["ParallelEnv"])
    # with the interpolation's velocity feed-forward the arm keeps up with the ramp (a lagging copy did not)
    assert float((reached["SerialEnv"][-1, :, 0] - 0.49).abs().max()) < 0.008   # the aliased copy lagged 16 mm


def test_unknown_task_and_mode():
    with pytest.raises(ValueError, match="choices"):
        make_env("pour")
    with pytest.raises(ValueError, match="choices"):
        make_env("drawer", mode="impedance", low_dim=True)

"""admitdiff.control.interpolate against scipy interp1d and Slerp (float64, random chunks)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.interpolate import interp1d
from scipy.spatial.transform import Rotation, Slerp

from admitdiff import geometry as geo
from admitdiff.control.interpolate import Chunk, interpolate, query_times
from admitdiff.keys import ACTION_DIM, ACTION_FINGERS, ACTION_FORCE, ACTION_POS, ACTION_ROT6D, PHYSICS_DT, SUBSTEPS

TOL = 1e-6
F64 = torch.float64


def _random_chunk(B: int, N: int, seed: int, jitter_times: bool = True) -> Chunk:
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.05, 0.15, size=(B, N)) if jitter_times else np.full((B, N), 0.1)
    times = np.cumsum(gaps, axis=1) + rng.uniform(-1, 1, size=(B, 1))
    quat_xyzw = Rotation.random(B * N, random_state=seed).as_quat().reshape(B, N, 4)
    return Chunk(
        times=torch.tensor(times, dtype=F64),
        pos=torch.tensor(rng.normal(size=(B, N, 3)) * 0.2, dtype=F64),
        quat=torch.tensor(quat_xyzw[..., [3, 0, 1, 2]], dtype=F64),
        fingers=torch.tensor(rng.uniform(-1, 1, size=(B, N, 16)), dtype=F64),
        force=torch.tensor(rng.normal(size=(B, N, 3)) * 10, dtype=F64),
    )


def _queries(chunk: Chunk, M: int, seed: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    t = chunk.times.numpy()
    lo, hi = t[:, :1] - 0.05, t[:, -1:] + 0.05  # include clamped queries on both sides
    q = lo + (hi - lo) * rng.uniform(size=(t.shape[0], M))
    q[:, 0] = t[:, 0]   # exactly on the knots
    q[:, 1] = t[:, -1]
    q[:, 2] = t[:, 2]
    return torch.tensor(q, dtype=F64)


def test_linear_channels_match_interp1d():
    chunk = _random_chunk(4, 8, seed=0)
    tq = _queries(chunk, 200, seed=1)
    des = interpolate(chunk, tq)
    for name, out in (("pos", des.pos), ("fingers", des.fingers), ("force", des.force)):
        y = getattr(chunk, name).numpy()
        for b in range(4):
            f = interp1d(chunk.times[b].numpy(), y[b], axis=0, bounds_error=False, fill_value=(y[b, 0], y[b, -1]))
            np.testing.assert_allclose(out[b].numpy(), f(tq[b].numpy()), atol=TOL, err_msg=name)


def test_rotation_matches_scipy_slerp():
    chunk = _random_chunk(4, 8, seed=2)
    tq = _queries(chunk, 200, seed=3)
    des = interpolate(chunk, tq)
    for b in range(4):
        t = chunk.times[b].numpy()
        rots = Rotation.from_quat(chunk.quat[b].numpy()[:, [1, 2, 3, 0]])
        ref = Slerp(t, rots)(np.clip(tq[b].numpy(), t[0], t[-1]))
        ours = Rotation.from_quat(des.quat[b].numpy()[:, [1, 2, 3, 0]])
        np.testing.assert_allclose((ours * ref.inv()).magnitude(), 0.0, atol=TOL)
    assert torch.all(des.quat[..., 0] >= 0)
    torch.testing.assert_close(des.quat.norm(dim=-1), torch.ones(4, 200, dtype=F64))


def test_shortest_arc_ignores_quaternion_sign():
    chunk = _random_chunk(2, 6, seed=4)
    flipped = Chunk(chunk.times, chunk.pos, chunk.quat * torch.tensor([1, -1, 1, -1, 1, -1], dtype=F64)[None, :, None],
                    chunk.fingers, chunk.force)
    tq = _queries(chunk, 50, seed=5)
    a, b = interpolate(chunk, tq), interpolate(flipped, tq)
    torch.testing.assert_close(a.quat, b.quat, atol=1e-9, rtol=0)


def test_velocity_is_segment_slope_and_acc_zero():
    chunk = _random_chunk(3, 8, seed=6)
    h = 1e-7
    t = chunk.times
    mid = 0.5 * (t[:, 1:] + t[:, :-1])  # (B, 7) segment midpoints, away from knots
    des = interpolate(chunk, mid)
    plus, minus = interpolate(chunk, mid + h), interpolate(chunk, mid - h)
    np.testing.assert_allclose(des.vel.numpy(), ((plus.pos - minus.pos) / (2 * h)).numpy(), atol=1e-6)
    assert torch.all(des.acc == 0)
    # world-frame angular velocity: rotvec(R(t+h) R(t-h)^T) / 2h
    w_fd = geo.quat_error(plus.quat, minus.quat) / (2 * h)
    np.testing.assert_allclose(des.ang_vel.numpy(), w_fd.numpy(), atol=1e-5)
    # clamped queries hold the end values: zero velocity
    outside = torch.stack((t[:, 0] - 0.3, t[:, -1] + 0.3), dim=1)
    d_out = interpolate(chunk, outside)
    assert torch.all(d_out.vel == 0) and torch.all(d_out.ang_vel == 0)
    torch.testing.assert_close(d_out.pos[:, 0], chunk.pos[:, 0])
    torch.testing.assert_close(d_out.pos[:, 1], chunk.pos[:, -1])


def test_single_point_chunk_holds_constant():
    chunk = _random_chunk(2, 1, seed=7)
    des = interpolate(chunk, torch.linspace(-1, 2, 11, dtype=F64))
    torch.testing.assert_close(des.pos, chunk.pos.expand(2, 11, 3))
    torch.testing.assert_close(des.quat, chunk.quat.expand(2, 11, 4))
    torch.testing.assert_close(des.force, chunk.force.expand(2, 11, 3))
    assert torch.all(des.vel == 0) and torch.all(des.acc == 0)


def test_from_action_uses_keys_slices_and_substep_batch():
    B, N = 3, 8
    rng = np.random.default_rng(8)
    R = Rotation.random(B * N, random_state=8).as_matrix().reshape(B, N, 3, 3)
    action = torch.tensor(rng.normal(size=(B, N, ACTION_DIM)), dtype=F64)
    action[..., ACTION_ROT6D] = geo.matrix_to_rotation6d(torch.tensor(R, dtype=F64))
    t0 = torch.tensor([0.0, 1.0, 2.5], dtype=F64)
    chunk = Chunk.from_action(action, t0=t0, dt=0.1)
    torch.testing.assert_close(chunk.times[:, 1] - chunk.times[:, 0], torch.full((B,), 0.1, dtype=F64))
    torch.testing.assert_close(chunk.pos, action[..., ACTION_POS])
    torch.testing.assert_close(chunk.fingers, action[..., ACTION_FINGERS])
    torch.testing.assert_close(chunk.force, action[..., ACTION_FORCE])
    torch.testing.assert_close(geo.quat_to_matrix(chunk.quat), torch.tensor(R, dtype=F64))
    # one call for all 50 substeps of a policy step, per-env start times
    tq = query_times(t0, SUBSTEPS, PHYSICS_DT)
    assert tq.shape == (B, SUBSTEPS)
    des = interpolate(chunk, tq)
    assert des.pos.shape == (B, SUBSTEPS, 3) and des.quat.shape == (B, SUBSTEPS, 4)
    assert des.fingers.shape == (B, SUBSTEPS, 16) and des.rot6d().shape == (B, SUBSTEPS, 6)
    # 25 substeps = 0.05 s = halfway between points 0 and 1
    torch.testing.assert_close(des.pos[:, 25], 0.5 * (action[:, 0, ACTION_POS] + action[:, 1, ACTION_POS]))


def test_float32_runs():
    chunk = _random_chunk(2, 8, seed=9)
    c32 = Chunk(*(getattr(chunk, n).float() for n in ("times", "pos", "quat", "fingers", "force")))
    des = interpolate(c32, _queries(chunk, 20, seed=10).float())
    assert des.pos.dtype == torch.float32
    ref = interpolate(chunk, _queries(chunk, 20, seed=10))
    torch.testing.assert_close(des.pos.double(), ref.pos, atol=1e-5, rtol=0)


def test_bad_input_raises_valueerror():
    good = _random_chunk(2, 4, seed=11)
    parts = {n: getattr(good, n) for n in ("times", "pos", "quat", "fingers", "force")}

    def make(**kw):
        return Chunk(**{**parts, **kw})

    nan_pos = parts["pos"].clone()
    nan_pos[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="Chunk.pos contains NaN"):
        make(pos=nan_pos)
    with pytest.raises(ValueError, match=r"Chunk.fingers must have shape \(B, N, 16\)"):
        make(fingers=parts["fingers"][..., :15])
    bad_t = parts["times"].clone()
    bad_t[0, 2] = bad_t[0, 1]
    with pytest.raises(ValueError, match="strictly increasing"):
        make(times=bad_t)
    with pytest.raises(ValueError, match="zero quaternion"):
        make(quat=torch.zeros_like(parts["quat"]))
    with pytest.raises(ValueError, match=r"action must be a tensor of shape \(B, N, 28\)"):
        Chunk.from_action(torch.zeros(2, 8, 27, dtype=F64))
    act = torch.zeros(2, 8, ACTION_DIM, dtype=F64)
    act[..., ACTION_ROT6D] = torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=F64)
    act[0, 3, 26] = float("nan")
    with pytest.raises(ValueError, match="action contains NaN"):
        Chunk.from_action(act)
    with pytest.raises(ValueError, match=r"t_query must have shape"):
        interpolate(good, torch.zeros(3, 5, dtype=F64))
    with pytest.raises(ValueError, match="t_query contains NaN"):
        interpolate(good, torch.tensor([0.0, float("nan")], dtype=F64))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    chunk = _random_chunk(4, 8, seed=12)
    cuda = Chunk(*(getattr(chunk, n).cuda() for n in ("times", "pos", "quat", "fingers", "force")))
    tq = _queries(chunk, 50, seed=13)
    a, b = interpolate(chunk, tq), interpolate(cuda, tq.cuda())
    for name in ("pos", "quat", "fingers", "force", "vel", "ang_vel"):
        torch.testing.assert_close(getattr(b, name).cpu(), getattr(a, name), atol=1e-12, rtol=0)

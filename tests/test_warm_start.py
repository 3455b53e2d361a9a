"""Warm-started sampling (issue 23): each chunk's sampler starts from the previous chunk's prediction for the same
times, noised to sigma_w (SDEdit), instead of from pure noise at sigma_max.

Checked against the closed form of a Gaussian data distribution (the exact denoiser and the exact
probability-flow map are known), and the chunk alignment against hand-built chunks."""

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.envs.transforms import CHUNK_VALID
from admitdiff.evaluation.policy_module import ChunkPolicy
from admitdiff.models import rng
from policy_helpers import tiny_drawer_policy

MU, S = 0.3, 0.2    # per-dimension data distribution N(MU, S^2) in normalized action units


def _gaussian_denoiser(x, sigma, cond):
    """E[x0 | x_sigma] for x0 ~ N(MU, S^2): MU + S^2 / (S^2 + sigma^2) (x - MU)."""
    sig = sigma.reshape(-1, *([1] * (x.dim() - 1)))
    return MU + S ** 2 / (S ** 2 + sig ** 2) * (x - MU)


def test_teacher_warm_start_follows_the_probability_flow_from_sigma_w():
    """The probability-flow ODE of N(MU, S^2) maps x at sigma to MU + S / sqrt(S^2 + sigma^2) (x - MU) at 0, so
    a sampler started at init + sigma_w n lands on MU + S / sqrt(S^2 + sigma_w^2) (init + sigma_w n - MU)."""
    pol = tiny_drawer_policy(ta=4, sampler="teacher")
    pol.denoise = _gaussian_denoiser
    c = pol.config
    shape = (3, c.pred_horizon, c.action_dim)
    init = torch.linspace(-0.8, 0.8, 3 * c.pred_horizon * c.action_dim).reshape(shape)
    cond = torch.zeros(3, 1)
    for sigma_w in (0.1, 0.5, 2.0):
        out = pol.sample(cond, torch.Generator().manual_seed(3), num_steps=256, init=init, init_sigma=sigma_w)
        n = rng.randn(shape, torch.Generator().manual_seed(3))
        expect = MU + S / (S ** 2 + sigma_w ** 2) ** 0.5 * (init + sigma_w * n - MU)
        expect = expect.clamp(-1, 1) if c.clip_sample else expect
        torch.testing.assert_close(out, expect, atol=2e-3, rtol=0)
    # a small sigma_w keeps the sample near the data-shrunk init; pure noise forgets it
    near = pol.sample(cond, torch.Generator().manual_seed(3), num_steps=64, init=init, init_sigma=0.05)
    cold = pol.sample(cond, torch.Generator().manual_seed(3), num_steps=64)
    shrunk = MU + S / (S ** 2 + 0.05 ** 2) ** 0.5 * (init - MU)
    assert (near - shrunk).abs().mean() < 0.05 < 0.2 < (cold - shrunk).abs().mean()


def test_student_warm_start_jumps_from_sigma_w_through_the_chain_below_it():
    pol = tiny_drawer_policy(ta=4, sampler="student")        # ctm.sample_sigmas (2.0, 0.5)
    calls = []

    def jump(y, t, s, cond):
        calls.append((round(float(t[0]), 6), round(float(s[0]), 6)))
        return torch.zeros_like(y)

    pol.jump = jump
    c = pol.config
    init = torch.zeros(2, c.pred_horizon, c.action_dim)
    pol.sample(torch.zeros(2, 1), torch.Generator().manual_seed(0), init=init, init_sigma=1.0)
    gamma_s = round((1 - c.ctm.gamma ** 2) ** 0.5 * 0.5, 6)   # CTM's gamma-sampling lands below the next sigma
    assert calls == [(1.0, gamma_s), (0.5, c.edm.sigma_min)]   # 2.0 is above sigma_w: skipped
    calls.clear()
    pol.sample(torch.zeros(2, 1), torch.Generator().manual_seed(0))
    assert [t for t, _ in calls] == [c.edm.sigma_max, 2.0, 0.5]
    with pytest.raises(ValueError, match="warm start"):
        pol.sample(torch.zeros(2, 1), None, init=init, init_sigma=c.edm.sigma_max * 2)
    with pytest.raises(ValueError, match="shape"):
        pol.sample(torch.zeros(2, 1), None, init=init[:, :3], init_sigma=1.0)


TO, TA, TP = 2, 4, 8


class RecordingPolicy(torch.nn.Module):
    """Chunk c (the c-th call) holds 100 c + its point index in every component; records each call's rows and
    warm-start input."""

    def __init__(self):
        super().__init__()
        self.config = SimpleNamespace(obs_horizon=TO, action_horizon=TA, pred_horizon=TP, sampler="student",
                                      edm=SimpleNamespace(sigma_min=0.002, sigma_max=80.0),
                                      obs_spec=lambda: {keys.EE_POS: (3,)})
        self.device = torch.device("cpu")
        self.calls = []

    def predict_chunk(self, window, generator=None, num_steps=None, init_chunk=None, init_sigma=None):
        b = window[keys.EE_POS].shape[0]
        c = len(self.calls)
        self.calls.append((b, None if init_chunk is None else init_chunk.clone(), init_sigma))
        chunk = 100.0 * c + torch.arange(TP, dtype=torch.float64)[None, :, None]
        return chunk.expand(b, TP, keys.ACTION_DIM).clone()

    def executed_points(self, chunk):
        return chunk[:, TO - 1:TO - 1 + TA]


def _td(valid_rows):
    valid = torch.tensor(valid_rows)[:, None].expand(-1, TA)
    n = len(valid_rows)
    return TensorDict({keys.EE_POS: torch.zeros(n, TA, 3), CHUNK_VALID: valid}, batch_size=[n])


def test_chunk_policy_warm_starts_from_the_previous_chunk_shifted_by_ta():
    pol = RecordingPolicy()
    module = ChunkPolicy(policy=pol, warm_start=0.5)
    module(_td([False, False]))                    # fresh episodes: a full sample
    assert pol.calls[0][1] is None and pol.calls[0][2] is None
    module(_td([True, True]))                      # both continue: one pass, warm from chunk 0 shifted by Ta = 4
    b, init, sigma = pol.calls[1]
    expect = torch.tensor([4.0, 5, 6, 7, 7, 7, 7, 7])   # points 4..7 of chunk 0, then its last point held
    assert b == 2 and sigma == 0.5 and torch.equal(init[:, :, 0], expect.expand(2, -1))
    out = module(_td([True, False]))               # row 1 reset: it samples fresh, row 0 warm from chunk 1
    (b_fresh, init_fresh, _), (b_warm, init_warm, _) = pol.calls[2], pol.calls[3]
    assert (b_fresh, init_fresh, b_warm) == (1, None, 1)
    assert torch.equal(init_warm[0, :, 0], 100.0 + expect)
    # each row got its own pass's chunk: row 1 the fresh one (call 2), row 0 the warm one (call 3)
    assert float(out["action"][1, 0, 0]) == 200.0 + TO - 1 and float(out["action"][0, 0, 0]) == 300.0 + TO - 1
    with pytest.raises(ValueError, match="warm_start"):
        ChunkPolicy(policy=RecordingPolicy(), warm_start=0.0)

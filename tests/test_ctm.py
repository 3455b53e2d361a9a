"""CTM distillation (Kim et al. 2023; Consistency Policy): parametrization, time sampling, loss wiring,
gradient flow, samplers, and one-step sampling of a bimodal toy distribution."""

from __future__ import annotations

import math

import pytest
import torch

from admitdiff import keys
from admitdiff.models.normalizer import unit_stats
from admitdiff.models import AdmitDiffPolicy, CTMConfig, PolicyConfig, UNetConfig, ctm, edm
from admitdiff.models.config import EDMConfig, EncoderConfig
from diffusion_toy import (HEADS, SIGMA_MAX, SIGMA_MIN, ToyNet, distill, jump_fn, mode_stats, one_step, sample_data,
                           teacher_denoiser, trained_teacher)

MU, S = 0.3, 0.2   # analytic Gaussian data N(MU, S^2)
DSM_WEIGHTING = CTMConfig().dsm_weighting   # the student's L_DSM weighting by default: none


def exact_jump(x, t, s):
    """The Gaussian PF-ODE's exact trajectory map: G*(x, t, s) = MU + sqrt(S^2 + s^2)/sqrt(S^2 + t^2) (x - MU)."""
    r = torch.sqrt(S ** 2 + s ** 2) / torch.sqrt(S ** 2 + t ** 2)
    return MU + edm.append_dims(r, x.dim()) * (x - MU)


def exact_denoiser(x, sigma):
    return MU + (S ** 2 / (S ** 2 + edm.append_dims(sigma, x.dim()) ** 2)) * (x - MU)


def tiny_policy_config(**kw) -> PolicyConfig:
    base = dict(cameras=(), unet=UNetConfig(down_dims=(16, 32), time_embed_dim=16),
                encoder=EncoderConfig(lowdim_hidden_dim=16, lowdim_feature_dim=8))
    base.update(kw)
    return PolicyConfig(**base)


def random_batch(cfg: PolicyConfig, b: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    batch = {k: torch.rand(b, cfg.obs_horizon, *shape, generator=g) * 2 - 1 for k, shape in cfg.obs_spec().items()}
    batch[keys.ACTION] = torch.rand(b, cfg.pred_horizon, keys.ACTION_DIM, generator=g) * 2 - 1
    return batch


def test_G_is_identity_at_s_equals_t():
    x, g = torch.randn(4, 16, 3), torch.randn(4, 16, 3)
    t = torch.tensor([0.01, 0.5, 3.0, 80.0])
    torch.testing.assert_close(ctm.ctm_G(x, g, t, t), x)
    torch.testing.assert_close(ctm.ctm_G(x, g, t, torch.zeros(4)), g)


def test_student_initialized_from_teacher_is_the_teachers_euler_step():
    """Zero-initialized stop-time embedding: g(x, t, s) = D_teacher(x; t), so
    G(x, t, s) = x + (s - t) (x - D(x; t)) / t, the Euler step of the teacher's PF-ODE, for every s."""
    torch.manual_seed(0)
    cfg = tiny_policy_config(sampler="teacher")
    teacher = AdmitDiffPolicy(cfg)
    teacher.set_stats(unit_stats(cfg.normalized_dims(), cfg.image_channels()))
    student = AdmitDiffPolicy.student_from_teacher(teacher)
    assert student.config.sampler == "student" and student.net.unet.two_time
    cond = torch.randn(3, teacher.net.encoder.cond_dim)
    x = torch.randn(3, 16, keys.ACTION_DIM)
    t = torch.tensor([0.05, 1.0, 40.0])
    for s in (torch.full((3,), 0.002), t / 2):
        euler = x + edm.append_dims(s - t, 3) * (x - teacher.denoise(x, t, cond)) / edm.append_dims(t, 3)
        torch.testing.assert_close(student.jump(x, t, s, cond), euler, rtol=1e-5, atol=1e-5)


def test_time_indices_satisfy_s_le_u_lt_v_and_the_ode_budget():
    n, k = 12, 3
    i_v, i_u, i_s = ctm.sample_ctm_indices(20_000, n, k, torch.Generator().manual_seed(0))
    assert bool((i_v < i_u).all() and (i_u <= i_s).all() and (i_s <= n - 1).all() and (i_v >= 0).all())
    assert bool((i_u - i_v <= k).all())
    assert set(i_v.tolist()) == set(range(n - 1))          # every start bin is used
    grid = ctm.ctm_grid(n, SIGMA_MIN, SIGMA_MAX, 7.0)
    assert bool((grid[i_s] <= grid[i_u]).all() and (grid[i_u] < grid[i_v]).all())


def test_teacher_solve_follows_the_exact_ode():
    grid = ctm.ctm_grid(40, SIGMA_MIN, SIGMA_MAX, 7.0).double()
    x0 = MU + S * torch.randn(256, 16, 2, dtype=torch.float64)
    i_v, i_u, _ = ctm.sample_ctm_indices(256, 40, 4, torch.Generator().manual_seed(1))
    x_v = x0 + edm.append_dims(grid[i_v], 3) * torch.randn_like(x0)
    x_u = ctm.teacher_solve(exact_denoiser, x_v, grid, i_v, i_u, 4)
    expected = exact_jump(x_v, grid[i_v], grid[i_u])
    assert float((x_u - expected).abs().max()) < 5e-3 * float(expected.abs().max())


def test_ctm_loss_vanishes_for_the_exact_trajectory_map_and_not_otherwise():
    g = torch.Generator().manual_seed(2)
    x0 = MU + S * torch.randn(512, 16, 2, generator=g, dtype=torch.float64)
    grid = ctm.ctm_grid(40, SIGMA_MIN, SIGMA_MAX, 7.0).double()
    exact = ctm.ctm_losses(exact_jump, exact_jump, exact_denoiser, x0, grid, 2, {"h": slice(0, 2)}, 0.005,
                           generator=torch.Generator().manual_seed(3))["h"]

    def biased(x, t, s):  # jumps to the wrong time: s + 10 % of (t - s)
        return exact_jump(x, t, s + 0.1 * (t - s))

    wrong = ctm.ctm_losses(biased, exact_jump, exact_denoiser, x0, grid, 2, {"h": slice(0, 2)}, 0.005,
                           generator=torch.Generator().manual_seed(3))["h"]
    assert float(exact.mean()) < 1e-3
    assert float(wrong.mean()) > 20 * float(exact.mean())


def test_ctm_loss_gradient_reaches_the_student_and_only_the_student():
    """The regression a public implementation had: L_CTM computed under no_grad trains nothing."""
    torch.manual_seed(0)
    teacher = ToyNet()
    student = ToyNet(two_time=True)
    student.load_state_dict(teacher.state_dict(), strict=False)
    target = ToyNet(two_time=True)
    target.load_state_dict(student.state_dict())
    target.requires_grad_(False)
    teacher.requires_grad_(False)
    x0 = sample_data(64, torch.Generator().manual_seed(0))
    grid = ctm.ctm_grid(20, SIGMA_MIN, SIGMA_MAX, 7.0)
    loss = ctm.ctm_losses(jump_fn(student), jump_fn(target), lambda x, s: teacher_denoiser(teacher)(x, s, None),
                          x0, grid, 1, HEADS, 0.005, generator=torch.Generator().manual_seed(1))["xy"].mean()
    loss.backward()
    grads = {n: p.grad for n, p in student.named_parameters()}
    assert all(gr is not None for gr in grads.values())
    assert float(grads["mlp.5.weight"].norm()) > 0
    assert float(grads["s_embed.mlp.2.weight"].norm()) > 0     # the zero-initialized stop-time layer learns
    assert all(p.grad is None for p in target.parameters()) and all(p.grad is None for p in teacher.parameters())


def test_policy_distillation_loss_gradient_is_nonzero_for_the_unet_student():
    torch.manual_seed(0)
    cfg = tiny_policy_config(sampler="teacher", ctm=CTMConfig(k_dsm=0.0))
    teacher = AdmitDiffPolicy(cfg)
    teacher.set_stats(unit_stats(cfg.normalized_dims(), cfg.image_channels()))
    student = AdmitDiffPolicy.student_from_teacher(teacher)
    target = AdmitDiffPolicy.student_from_teacher(teacher).requires_grad_(False)
    teacher.requires_grad_(False)
    out = student.distillation_loss(random_batch(cfg, 4, torch.Generator().manual_seed(0)), teacher, target,
                                    torch.Generator().manual_seed(1))
    assert set(out) >= {"loss", "ctm", "dsm", "ctm_pose", "ctm_fingers", "ctm_force"}
    grads = torch.autograd.grad(out["ctm"], [p for p in student.parameters() if p.requires_grad], allow_unused=True)
    norm = math.sqrt(sum(float(gr.pow(2).sum()) for gr in grads if gr is not None))
    assert norm > 0


def test_sample_ctm_single_step_and_chains_with_the_exact_map():
    g = torch.Generator().manual_seed(4)
    x_T = SIGMA_MAX * torch.randn(20_000, 1, 1, generator=g, dtype=torch.float64)
    one = ctm.sample_ctm(exact_jump, x_T, torch.tensor([SIGMA_MAX, SIGMA_MIN], dtype=torch.float64))
    torch.testing.assert_close(one, exact_jump(x_T, torch.full((20_000,), SIGMA_MAX, dtype=torch.float64),
                                               torch.full((20_000,), SIGMA_MIN, dtype=torch.float64)))
    sig = torch.tensor([SIGMA_MAX, 1.0, 0.1, SIGMA_MIN], dtype=torch.float64)
    for gamma in (0.0, 0.5, 1.0):   # every gamma keeps the exact marginal N(MU, S^2 + sigma_min^2)
        x = ctm.sample_ctm(exact_jump, x_T, sig, gamma, generator=g)
        assert abs(float(x.mean()) - MU) < 0.01 and abs(float(x.std()) - S) < 0.01
    with pytest.raises(ValueError, match="descending"):
        ctm.sample_ctm(exact_jump, x_T, torch.tensor([0.1, 1.0]))


def test_ema_update():
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    w_a, w_b = a.weight.detach().clone(), b.weight.detach().clone()
    ctm.ema_update_(a, b, 0.75)
    torch.testing.assert_close(a.weight.detach(), 0.75 * w_a + 0.25 * w_b)
    ctm.ema_update_(a, b, 0.0)
    torch.testing.assert_close(a.weight.detach(), w_b)


def test_one_step_student_recovers_both_modes_and_improves_with_training():
    teacher = trained_teacher()
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(5)
    student = ToyNet(two_time=True)
    missing, unexpected = student.load_state_dict(teacher.state_dict(), strict=False)
    assert all(k.startswith("s_embed.") for k in missing) and not unexpected
    target = ToyNet(two_time=True)
    target.load_state_dict(student.state_dict())
    target.requires_grad_(False)
    x_T = SIGMA_MAX * torch.randn(2000, 1, 2, generator=torch.Generator().manual_seed(11))
    before = mode_stats(one_step(student, x_T))   # = one Euler step of the teacher: the blurred mean
    # L_DSM as the policy trains it: EDM's L2, unweighted (ctm.dsm_weighting: none). lambda(sigma)-weighted, the
    # L2 (~1/sigma^2 at small sigma) swamps L_CTM and the long jump stays the blurred mean (mean_err 0.31).
    # 1500 steps: with the L2 L_DSM (near inert on this toy, as on the drawer) 1000 left far at 0.12 (0.09 at 1500)
    distill(student, target, teacher, sample_data, 1500, DSM_WEIGHTING, g)
    after = mode_stats(one_step(student, x_T))
    assert before["far"] > 0.2 and before["mean_err"] > 0.15, before
    assert 0.4 <= after["frac1"] <= 0.6, after
    assert after["mean_err"] < 0.1, after
    assert after["far"] < 0.1, after
    assert after["far"] < before["far"] / 4 and after["mean_err"] < before["mean_err"] / 2


@pytest.mark.parametrize("metric", ["l2", "pseudo_huber"])
def test_score_metric_reaches_the_teacher_and_the_students_score_matching(metric, monkeypatch):
    """``edm.score_metric`` is the distance of the teacher's L_DSM and of the student's L_DSM term (the
    behaviour of each metric: tests/test_edm.py, tests/test_loss_modes.py); an unknown one is refused by name."""
    from admitdiff.models import policy as policy_mod

    seen = []
    real = edm.edm_training_loss

    def spy(*a, **kw):
        seen.append(kw.get("metric"))
        return real(*a, **kw)

    monkeypatch.setattr(policy_mod.edm_lib, "edm_training_loss", spy)
    g = torch.Generator().manual_seed(0)
    cfg = tiny_policy_config(sampler="teacher", edm=EDMConfig(score_metric=metric))
    teacher = AdmitDiffPolicy(cfg)
    teacher.set_stats(unit_stats(cfg.normalized_dims(), cfg.image_channels()))
    batch = random_batch(cfg, 4, g)
    assert torch.isfinite(teacher.compute_loss(batch, g)["loss"])
    student = AdmitDiffPolicy.student_from_teacher(teacher)
    assert torch.isfinite(student.distillation_loss(batch, teacher, student, g)["loss"])
    assert seen == [metric, metric]
    with pytest.raises(ValueError, match="edm.score_metric"):
        EDMConfig(score_metric="l1")

"""EDM (Karras et al. 2022): schedule, preconditioning, loss, Heun sampler; against closed forms and a toy."""

from __future__ import annotations

import math

import pytest
import torch

from admitdiff.models import edm
from diffusion_toy import SIGMA_DATA, mode_stats, teacher_denoiser, trained_teacher


def gaussian_denoiser(mu: float, s: float):
    """Ideal denoiser of N(mu, s^2) data: D*(x; sigma) = mu + s^2 / (s^2 + sigma^2) (x - mu)."""
    def d(x, sigma, cond):
        return mu + (s ** 2 / (s ** 2 + edm.append_dims(sigma, x.dim()) ** 2)) * (x - mu)
    return d


def test_karras_sigmas_closed_form():
    n, lo, hi, rho = 18, 0.002, 80.0, 7.0
    s = edm.karras_sigmas(n, lo, hi, rho).double()
    assert s.shape == (n + 1,) and s[-1] == 0
    assert math.isclose(s[0], hi, rel_tol=1e-6) and math.isclose(s[n - 1], lo, rel_tol=1e-5)
    assert bool((s[1:] < s[:-1]).all())
    i = 5   # EDM Eq. 5
    expected = (hi ** (1 / rho) + i / (n - 1) * (lo ** (1 / rho) - hi ** (1 / rho))) ** rho
    assert math.isclose(s[i], expected, rel_tol=1e-5)
    assert edm.karras_sigmas(4, append_zero=False).shape == (4,)
    with pytest.raises(ValueError, match="sigma_min < sigma_max"):
        edm.karras_sigmas(4, 1.0, 0.5)


def test_preconditioning_gives_unit_variance_input_and_target():
    """EDM's design rule (Appendix B.6): with data std sigma_data, c_in x and the target of F,
    (y - c_skip x) / c_out, both have unit variance at every sigma; and lambda = 1 / c_out^2."""
    g = torch.Generator().manual_seed(0)
    y = SIGMA_DATA * torch.randn(400_000, generator=g, dtype=torch.float64)
    n = torch.randn(400_000, generator=g, dtype=torch.float64)
    for sigma in (0.01, 0.3, 2.0, 80.0):
        sig = torch.full((1,), sigma, dtype=torch.float64)
        c_skip, c_out, c_in, c_noise = edm.edm_scalings(sig, SIGMA_DATA)
        x = y + sigma * n
        assert abs(float((c_in * x).var()) - 1) < 0.01
        assert abs(float(((y - c_skip * x) / c_out).var()) - 1) < 0.01
        assert math.isclose(float(c_noise), math.log(sigma) / 4, rel_tol=1e-12)
        assert math.isclose(float(edm.edm_loss_weight(sig, SIGMA_DATA) * c_out ** 2), 1.0, rel_tol=1e-12)


def test_heun_integrates_the_gaussian_pf_ode_to_second_order():
    """For N(mu, s^2) data the PF-ODE is solved in closed form: x(0) = mu + s / sqrt(s^2 + sigma_T^2) (x_T - mu)."""
    mu, s = 0.3, 0.2
    g = torch.Generator().manual_seed(1)
    x_T = 80.0 * torch.randn(64, 16, 3, generator=g, dtype=torch.float64)
    exact = mu + s / math.sqrt(s ** 2 + 80.0 ** 2) * (x_T - mu)
    errs = {}
    for n in (20, 40, 80):
        sigmas = edm.karras_sigmas(n).double()
        out = edm.sample_heun(gaussian_denoiser(mu, s), x_T, sigmas, None)
        errs[n] = float((out - exact).abs().max())   # samples span ~ +-4 s = +-0.8
    assert errs[80] < 5e-3
    assert errs[20] / errs[40] > 3.0 and errs[40] / errs[80] > 3.0   # second order: ~4x per halving


def test_heun_counts_2n_minus_1_evaluations():
    calls = []
    d = gaussian_denoiser(0.0, 0.5)

    def counted(x, sigma, cond):
        calls.append(1)
        return d(x, sigma, cond)

    edm.sample_heun(counted, torch.randn(2, 16, 3) * 80, edm.karras_sigmas(7), None)
    assert len(calls) == edm.heun_evaluations(7) == 13


def test_pseudo_huber_closed_form_and_limits():
    x = torch.zeros(3, 4, 2)
    y = torch.zeros(3, 4, 2)
    y[0, 1, 0] = 3.0
    y[0, 2, 1] = 4.0              # sample 0: ||x - y|| = 5
    y[1, 0, 0] = 1e-4             # sample 1: tiny error, quadratic regime
    y[2, 3, :] = 1000.0           # sample 2: only in a padded step
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[2, 3] = False
    c = 0.05
    rho = edm.pseudo_huber(x, y, c, mask)
    assert math.isclose(float(rho[0]), math.sqrt(25 + c * c) - c, rel_tol=1e-6)
    assert math.isclose(float(rho[1]), 1e-8 / (2 * c), rel_tol=1e-3)     # ~ ||d||^2 / (2c)
    assert float(rho[2]) == 0.0                                          # masked step ignored
    per = edm.head_losses(x, y, {"a": slice(0, 1), "b": slice(1, 2)}, huber_c=0.005)
    c_head = 0.005 * math.sqrt(1)                                        # c = 0.005 sqrt(D_head)
    assert math.isclose(float(per["a"][0]), math.sqrt(9 + c_head ** 2) - c_head, rel_tol=1e-6)
    assert math.isclose(float(per["b"][0]), math.sqrt(16 + c_head ** 2) - c_head, rel_tol=1e-6)


def test_edm_loss_is_lambda_weighted_l2_per_head():
    """With D = A_0 + delta the loss is EDM's lambda(sigma) ||delta||^2 over each head's block for the sigma it
    drew (padded steps excluded); ``metric="pseudo_huber"`` is sqrt(lambda ||delta||^2 + c^2) - c."""
    g = torch.Generator().manual_seed(3)
    x0 = torch.randn(256, 16, 3, generator=g)
    delta = 1e-3 * torch.randn(256, 16, 3, generator=g)
    mask = torch.ones(256, 16, dtype=torch.bool)
    mask[:, 12:] = False
    heads = {"h": slice(0, 2), "k": slice(2, 3)}
    per = edm.edm_training_loss(lambda x, s, c: x0 + delta, x0, None, heads, SIGMA_DATA, -1.2, 1.2, 0.005, "edm",
                                mask, generator=torch.Generator().manual_seed(7), metric="l2")
    sigma = edm.sample_training_sigmas(256, -1.2, 1.2, torch.Generator().manual_seed(7))
    lam = edm.edm_loss_weight(sigma, SIGMA_DATA)
    sq = lambda sl: delta[:, :12, sl].pow(2).flatten(1).sum(1)     # noqa: E731  (valid steps only)
    torch.testing.assert_close(per["h"], lam * sq(slice(0, 2)), rtol=1e-4, atol=1e-9)
    torch.testing.assert_close(per["k"], lam * sq(slice(2, 3)), rtol=1e-4, atol=1e-9)
    plain = edm.edm_training_loss(lambda x, s, c: x0 + delta, x0, None, heads, SIGMA_DATA, -1.2, 1.2, 0.005, "none",
                                  mask, metric="l2")
    torch.testing.assert_close(plain["h"], sq(slice(0, 2)))
    huber = edm.edm_training_loss(lambda x, s, c: x0 + delta, x0, None, heads, SIGMA_DATA, -1.2, 1.2, 0.005, "edm",
                                  mask, torch.Generator().manual_seed(7), metric="pseudo_huber")
    c = 0.005 * math.sqrt(2)
    torch.testing.assert_close(huber["h"], torch.sqrt(lam * sq(slice(0, 2)) + c * c) - c, rtol=1e-4, atol=1e-7)
    with pytest.raises(ValueError, match="metric"):
        edm.edm_training_loss(lambda x, s, c: x0, x0, None, heads, SIGMA_DATA, -1.2, 1.2, 0.005, metric="l1")


def test_training_sigmas_are_log_normal():
    s = edm.sample_training_sigmas(200_000, -1.2, 1.2, torch.Generator().manual_seed(0))
    assert abs(float(s.log().mean()) + 1.2) < 0.01 and abs(float(s.log().std()) - 1.2) < 0.01


def test_teacher_recovers_both_modes_of_a_bimodal_mixture():
    net = trained_teacher()
    x_T = 80.0 * torch.randn(2000, 1, 2, generator=torch.Generator().manual_seed(11))
    x = edm.sample_heun(teacher_denoiser(net), x_T, edm.karras_sigmas(100), None)   # paper: 100 steps
    st = mode_stats(x)
    assert 0.4 <= st["frac1"] <= 0.6, st
    assert st["mean_err"] < 0.1, st
    assert st["far"] < 0.05, st

"""DDPM baseline (Diffusion Policy): squared-cosine schedule, forward process, ancestral sampler, toy."""

from __future__ import annotations

import math

import torch

from admitdiff.models import ddpm
from diffusion_toy import HEADS, ToyNet, cosine, mode_stats, sample_data


def test_squared_cosine_schedule_matches_nichol_dhariwal():
    t_steps = 100
    sched = ddpm.DDPMSchedule.squared_cosine(t_steps)
    betas = sched.betas
    assert betas.shape == (t_steps,) and bool((betas > 0).all()) and bool((betas <= 0.999).all())
    assert bool((betas[1:] >= betas[:-1]).all())           # noise added faster towards the end

    def f(t):  # Nichol & Dhariwal Eq. 17
        return math.cos((t / t_steps + 0.008) / 1.008 * math.pi / 2) ** 2

    for k in (0, 10, 50, 90):                            # unclipped betas: alpha_bar_k = f(k+1) / f(0)
        assert math.isclose(float(sched.alphas_cumprod[k]), f(k + 1) / f(0), rel_tol=1e-9)
    assert float(betas[-1]) == 0.999                     # the last one is capped
    assert ddpm.inference_timesteps(100, 100) == list(range(99, -1, -1))
    assert ddpm.inference_timesteps(100, 10) == list(range(90, -1, -10))


def test_forward_process_moments():
    sched = ddpm.DDPMSchedule.squared_cosine(100)
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((200_000, 1, 1), 0.7)
    k = torch.full((200_000,), 40)
    x = ddpm.q_sample(x0, k, torch.randn(x0.shape, generator=g), sched)
    ab = float(sched.alphas_cumprod[40])
    assert abs(float(x.mean()) - math.sqrt(ab) * 0.7) < 0.01
    assert abs(float(x.std()) - math.sqrt(1 - ab)) < 0.01


def test_ancestral_sampler_with_the_ideal_noise_predictor_recovers_a_gaussian():
    """For N(mu, s^2) data, E[eps | x_k] = sqrt(1 - ab) (x_k - sqrt(ab) mu) / (ab s^2 + 1 - ab). The sampled
    marginal converges to N(mu, s^2) as T grows; the "fixed small" posterior variance beta~ makes it a little
    narrower at T = 100 (a property of DDPM, not of this code)."""
    mu, s = 0.2, 0.15
    g = torch.Generator().manual_seed(1)
    x_T = torch.randn(40_000, 1, 1, generator=g, dtype=torch.float64)
    for t_steps, n, std_tol in ((100, 100, 0.12), (1000, 1000, 0.025)):
        sched = ddpm.DDPMSchedule.squared_cosine(t_steps)
        ab_all = sched.alphas_cumprod

        def eps(x, k, cond):
            ab = ab_all[k].to(x.dtype)[:, None, None]
            return (1 - ab).sqrt() * (x - ab.sqrt() * mu) / (ab * s ** 2 + 1 - ab)

        x = ddpm.sample_ddpm(eps, x_T, None, sched, n, clip=True, generator=g)
        assert abs(float(x.mean()) - mu) < 0.01, (t_steps, n)
        assert abs(float(x.std()) - s) / s < std_tol, (t_steps, n, float(x.std()))


def test_ddpm_loss_is_masked_per_head_mse():
    sched = ddpm.DDPMSchedule.squared_cosine(100)
    x0 = torch.zeros(2, 4, 3)
    mask = torch.tensor([[True, True, False, False], [True, True, True, True]])
    heads = {"a": slice(0, 1), "b": slice(1, 3)}
    per = ddpm.ddpm_losses(lambda x, k, c: torch.zeros_like(x), x0, None, sched, heads, mask,
                           torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(0)
    torch.randint(0, 100, (2,), generator=g)             # the loss draws k first, then the noise
    noise = torch.randn(x0.shape, generator=g)
    m = mask.float()[..., None]
    torch.testing.assert_close(per["a"], (noise[..., :1] ** 2 * m).sum((1, 2)) / (m.sum((1, 2)) * 1))
    torch.testing.assert_close(per["b"], (noise[..., 1:] ** 2 * m).sum((1, 2)) / (m.sum((1, 2)) * 2))


def test_ddpm_recovers_both_modes_of_a_bimodal_mixture():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    sched = ddpm.DDPMSchedule.squared_cosine(100)
    net = ToyNet()

    def eps(x, k, cond):
        return net(x, k.to(x.dtype) / 100.0, cond)

    steps = 1500
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    lr = cosine(opt, steps)
    for _ in range(steps):
        loss = ddpm.ddpm_losses(eps, sample_data(256, g), None, sched, HEADS, generator=g)["xy"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        lr.step()
    x = ddpm.sample_ddpm(eps, torch.randn(2000, 1, 2, generator=g), None, sched, 100, True, g)
    st = mode_stats(x)
    assert 0.4 <= st["frac1"] <= 0.6, st
    assert st["mean_err"] < 0.1, st
    assert st["far"] < 0.05, st


def _ideal_gaussian_eps(sched, mu, s):
    ab_all = sched.alphas_cumprod

    def eps(x, k, cond):   # E[eps | x_k] for N(mu, s^2) data (see the ancestral test above)
        ab = ab_all[k].to(x.dtype)[:, None, None]
        return (1 - ab).sqrt() * (x - ab.sqrt() * mu) / (ab * s ** 2 + 1 - ab)
    return eps


def test_ddim_with_the_ideal_noise_predictor_maps_noise_onto_the_data_gaussian():
    """Deterministic DDIM (eta 0) is a first-order discretization of the probability-flow ODE: with the ideal
    predictor of N(mu, s^2) data, x_T ~ N(0, 1) lands on N(mu, s^2) as the steps grow (measured std: 0.122 at 16 of
    100 steps, 0.144 at 100 of 100, 0.1498 at 1000 of 1000: few steps under-disperse this narrow Gaussian), the
    mean right at every step count, and every sample a deterministic, order-preserving function of its x_T."""
    mu, s = 0.2, 0.15
    g = torch.Generator().manual_seed(3)
    x_T = torch.randn(40_000, 1, 1, generator=g, dtype=torch.float64)
    errs = []
    for t_steps, n in ((100, 16), (100, 100), (1000, 1000)):
        sched = ddpm.DDPMSchedule.squared_cosine(t_steps)
        eps = _ideal_gaussian_eps(sched, mu, s)
        x = ddpm.sample_ddpm(eps, x_T, None, sched, n, clip=True, inference="ddim")
        assert abs(float(x.mean()) - mu) < 0.005, (t_steps, n)
        errs.append(abs(float(x.std()) - s) / s)
        again = ddpm.sample_ddpm(eps, x_T, None, sched, n, clip=True, inference="ddim", generator=g)
        assert torch.equal(x, again)                                   # eta 0 draws no noise
        order = torch.argsort(x_T.flatten())
        assert bool((x.flatten()[order].diff() >= 0).all())            # the ODE's map keeps the order
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.005 and errs[0] < 0.25, errs


def test_ddim_at_eta_one_is_the_ancestral_ddpm_step():
    """DDIM's Eq. 16 variance at eta = 1 is DDPM's posterior variance beta~, and then its step is DDPM's
    posterior mean plus the same noise (worked out in ddim_step's docstring): both steps, the same z, wherever
    nothing is clipped."""
    sched = ddpm.DDPMSchedule.squared_cosine(100)
    x_k = torch.randn(64, 4, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.8
    eps_hat = torch.randn(64, 4, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for k, k_prev in ((90, 84), (50, 44), (6, 0)):
        a = ddpm.ddpm_step(eps_hat, k, k_prev, x_k, sched, False, torch.Generator().manual_seed(7))
        b = ddpm.ddim_step(eps_hat, k, k_prev, x_k, sched, False, 1.0, torch.Generator().manual_seed(7))
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    # the last step (to x_0) is the predicted x_0 for both
    torch.testing.assert_close(ddpm.ddim_step(eps_hat, 6, -1, x_k, sched, False),
                               ddpm.ddpm_step(eps_hat, 6, -1, x_k, sched, False))


def test_ddim_clips_x0_and_keeps_the_networks_eps_as_diffusers_does():
    """With clipping, x_prev = sqrt(ab_prev) clamp(x0_hat) + sqrt(1 - ab_prev) eps_hat with the NETWORK's eps_hat
    (diffusers' DDIMScheduler.step default, use_clipped_model_output=False, which Diffusion Policy runs), by hand:
    k = 50 of 100 (squared cosine: ab_50 = cos^2((51/100 + 0.008) / 1.008 * pi / 2), ab_44 likewise)."""
    sched = ddpm.DDPMSchedule.squared_cosine(100)
    f = lambda t: math.cos((t / 100 + 0.008) / 1.008 * math.pi / 2) ** 2    # noqa: E731  alpha_bar(t), t = k + 1
    ab_t, ab_prev = f(51) / f(0), f(45) / f(0)
    x_k = torch.tensor([[[1.2, -0.3, 0.1]]], dtype=torch.float64)
    eps_hat = torch.tensor([[[-0.9, 0.4, 0.2]]], dtype=torch.float64)
    x0 = (x_k - math.sqrt(1 - ab_t) * eps_hat) / math.sqrt(ab_t)
    assert float(x0[0, 0, 0]) > 1.0 and abs(float(x0[0, 0, 1])) < 1.0           # one clipped, one not
    want = math.sqrt(ab_prev) * x0.clamp(-1, 1) + math.sqrt(1 - ab_prev) * eps_hat
    got = ddpm.ddim_step(eps_hat, 50, 44, x_k, sched, clip=True, eta=0.0)
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12)

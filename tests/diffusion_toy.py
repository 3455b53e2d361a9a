"""Shared toy problem for the EDM / CTM / DDPM tests: a 2-D bimodal mixture of Gaussians.

"Actions" are (B, T=1, D=2) samples of 0.5 N(mu_0, s^2 I) + 0.5 N(mu_1, s^2 I) with a trivial condition.
The networks are tiny MLPs with the noise network's interface ``F(x_in, c_noise, cond[, c_noise_s])``
(the U-Net is too slow for thousands of steps on 2 CPU cores); everything else (preconditioning, losses,
samplers, CTM distillation) goes through the real code in ``admitdiff.models``.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor, nn

from admitdiff.models import ctm, edm

MU = torch.tensor([[-0.5, -0.5], [0.5, 0.5]])
STD = 0.08
SIGMA_DATA = 0.5
HEADS = {"xy": slice(0, 2)}
SIGMA_MIN, SIGMA_MAX = 0.002, 80.0
WEIGHTING = "edm"    # the default EDMConfig.loss_weighting (EDM lambda(sigma) on the L2)


def sample_data(n: int, generator: torch.Generator) -> Tensor:
    k = torch.randint(0, 2, (n,), generator=generator)
    return (MU[k] + STD * torch.randn(n, 2, generator=generator))[:, None, :]   # (n, 1, 2)


class _Embed(nn.Module):
    def __init__(self, dim: int, zero_last: bool = False) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.exp(torch.linspace(0.0, math.log(100.0), dim // 2)))
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        if zero_last:  # same trick as the U-Net's stop-time embedding: student == teacher at init
            nn.init.zeros_(self.mlp[-1].weight)
            nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, t: Tensor) -> Tensor:
        a = t[:, None] * self.freqs
        return self.mlp(torch.cat([a.sin(), a.cos()], dim=-1))


class ToyNet(nn.Module):
    """F(x_in (B, 1, 2), label (B,), cond, [label_s (B,)]) -> (B, 1, 2)."""

    def __init__(self, two_time: bool = False, hidden: int = 128, emb: int = 32) -> None:
        super().__init__()
        self.t_embed = _Embed(emb)
        self.s_embed = _Embed(emb, zero_last=True) if two_time else None
        self.inp = nn.Linear(2, hidden)
        self.emb = nn.Linear(emb, hidden)
        self.mlp = nn.Sequential(nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                 nn.SiLU(), nn.Linear(hidden, 2))

    def forward(self, x: Tensor, t: Tensor, cond: object = None, s: Tensor | None = None) -> Tensor:
        e = self.t_embed(t)
        if self.s_embed is not None:
            e = e + self.s_embed(s)
        return self.mlp(self.inp(x[:, 0]) + self.emb(e))[:, None]


def mode_stats(x: Tensor) -> dict[str, float]:
    """Fraction of mass at mode 1, the worst distance of a mode's sample mean from its true mean, and
    the fraction of samples farther than 0.3 from both modes (posterior-mean-like blur)."""
    x = x[:, 0]
    d = torch.cdist(x, MU)
    k = d.argmin(dim=1)
    err = max(float((x[k == i].mean(0) - MU[i]).norm()) if (k == i).any() else float("inf") for i in range(2))
    return {"frac1": float((k == 1).float().mean()), "mean_err": err,
            "far": float((d.min(dim=1).values > 0.3).float().mean())}


def cosine(opt: torch.optim.Optimizer, steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / steps)))


def teacher_denoiser(net: nn.Module):
    return lambda x, sigma, cond: edm.edm_denoise(net, x, sigma, cond, SIGMA_DATA)


def train_teacher(sample=None, steps: int = 1500, batch: int = 256, metric: str = "l2") -> ToyNet:
    """EDM teacher trained with the real EDM loss (``metric``: weighted L2, or the paper's pseudo-Huber) on draws
    of ``sample(n, generator)`` (default: this module's 50/50 mixture)."""
    sample = sample or sample_data
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = ToyNet()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    sched = cosine(opt, steps)
    for _ in range(steps):
        per = edm.edm_training_loss(teacher_denoiser(net), sample(batch, g), None, HEADS, SIGMA_DATA,
                                    -1.2, 1.2, 0.005, WEIGHTING, generator=g, metric=metric)
        loss = per["xy"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    net.requires_grad_(False)
    return net.eval()


@functools.lru_cache(maxsize=1)
def trained_teacher(steps: int = 1500, batch: int = 256) -> ToyNet:
    """:func:`train_teacher` on the 50/50 mixture. Cached per session."""
    return train_teacher(sample_data, steps, batch)


def distill(student: nn.Module, target: nn.Module, teacher: nn.Module, sample, steps: int, dsm_weighting: str,
            g: torch.Generator) -> None:
    """CTM distillation as the policy trains it: L_CTM (pseudo-Huber) + L_DSM (EDM's L2, ``dsm_weighting``),
    the target network an EMA (0.95) of the student; ``steps`` Adam steps on ``sample(256, g)``."""
    grid = ctm.ctm_grid(40, SIGMA_MIN, SIGMA_MAX, 7.0)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    sched = cosine(opt, steps)
    for _ in range(steps):
        x0 = sample(256, g)
        l_ctm = ctm.ctm_losses(jump_fn(student), jump_fn(target), lambda x, s: teacher_denoiser(teacher)(x, s, None),
                               x0, grid, 1, HEADS, 0.005, generator=g)["xy"].mean()
        l_dsm = edm.edm_training_loss(lambda x, s, c: ctm.ctm_g(student, x, s, s, c, SIGMA_DATA), x0, None, HEADS,
                                      SIGMA_DATA, -1.2, 1.2, 0.005, dsm_weighting, generator=g,
                                      metric="l2")["xy"].mean()
        opt.zero_grad()
        (l_ctm + l_dsm).backward()
        opt.step()
        sched.step()
        ctm.ema_update_(target, student, 0.95)


def jump_fn(net: nn.Module):
    return lambda x, t, s: ctm.ctm_jump(net, x, t, s, None, SIGMA_DATA)


def one_step(net: nn.Module, x_T: Tensor) -> Tensor:
    return ctm.sample_ctm(jump_fn(net), x_T, torch.tensor([SIGMA_MAX, SIGMA_MIN]))

"""The score-matching loss keeps the data's mode weights: an ASYMMETRIC two-mode toy action distribution
(weights 0.75 / 0.25, widths 0.05 / 0.12) that the EDM teacher's Heun sampler and the one-step CTM student
must reproduce (tests/diffusion_toy.py has the 50/50 mixture, where a median and a mean coincide).

Tolerances, from the sample size (N = 4000 sampled actions, modes told apart by the sign of x + y: the modes
sit 1.41 apart, > 5 widths of the wider one, so assignment errors are negligible):
* mass: the fraction at the minority mode is binomial, standard error SE_w = sqrt(w (1 - w) / N) = 0.0068;
  both samplers must be within 4 SE_w (0.027) of w = 0.25;
* mean: a mode's sample-mean distance from its centre has RMS SE_k = s_k sqrt(2 / (N w_k)) (2-D):
  0.0013 (majority), 0.0054 (minority). The teacher must be within 4 SE_k (sampling noise only); the student,
  a learned approximation of the teacher's ODE map, gets a model allowance of a quarter of the mode's width
  on top (4 SE_k + s_k / 4).
The same teacher training with the paper's pseudo-Huber (c = 0.005 sqrt(D)) as the score-matching distance is
run beside it: it estimates the conditional median and puts ~0.9 on the majority mode (the issue's finding), so
the mass check above fails it by > 15 SE_w.
"""

from __future__ import annotations

import functools
import math

import pytest
import torch
from torch import Tensor

from admitdiff.models import CTMConfig, edm
from diffusion_toy import SIGMA_MAX, ToyNet, distill, one_step, teacher_denoiser, train_teacher

pytestmark = pytest.mark.slow   # ~20 s (teacher) and ~40 s (student) on one core

WEIGHTS = torch.tensor([0.75, 0.25])
MU = torch.tensor([[-0.5, -0.5], [0.5, 0.5]])
STD = torch.tensor([0.05, 0.12])
N = 4000
SE_MASS = math.sqrt(WEIGHTS[1].item() * WEIGHTS[0].item() / N)
SE_MEAN = STD * torch.sqrt(2.0 / (N * WEIGHTS))


def sample_data(n: int, generator: torch.Generator) -> Tensor:
    """(n, 1, 2) draws of 0.75 N(MU_0, 0.05^2 I) + 0.25 N(MU_1, 0.12^2 I)."""
    k = (torch.rand(n, generator=generator) < WEIGHTS[1]).long()
    return (MU[k] + STD[k, None] * torch.randn(n, 2, generator=generator))[:, None, :]


def per_mode(x: Tensor) -> dict[str, float]:
    """Minority-mode mass, each mode's mean error (distance from its centre) and width (mean per-axis std)."""
    x = x[:, 0]
    at1 = x.sum(dim=1) > 0
    out = {"frac1": float(at1.float().mean())}
    for i, sel in enumerate((~at1, at1)):
        out[f"mean_err{i}"] = float((x[sel].mean(0) - MU[i]).norm()) if sel.sum() > 1 else float("inf")
        out[f"std{i}"] = float(x[sel].std(0).mean()) if sel.sum() > 1 else float("nan")
    return out


@functools.lru_cache(maxsize=2)
def teacher(metric: str = "l2") -> ToyNet:
    """EDM teacher trained by the real loss with ``metric`` as the score-matching distance (EDM weighting)."""
    return train_teacher(sample_data, metric=metric)


def _noise() -> Tensor:
    return SIGMA_MAX * torch.randn(N, 1, 2, generator=torch.Generator().manual_seed(11))


def _heun(net: ToyNet) -> Tensor:
    return edm.sample_heun(teacher_denoiser(net), _noise(), edm.karras_sigmas(40), None)


def test_teacher_reproduces_unequal_mode_weights_and_widths():
    st = per_mode(_heun(teacher("l2")))
    assert abs(st["frac1"] - 0.25) < 4 * SE_MASS, st
    for i in range(2):
        assert st[f"mean_err{i}"] < 4 * float(SE_MEAN[i]), (i, st)
        assert abs(st[f"std{i}"] / float(STD[i]) - 1) < 0.15, (i, st)     # widths: measured within 5 %
    huber = per_mode(_heun(teacher("pseudo_huber")))
    assert huber["frac1"] < 0.25 - 15 * SE_MASS, huber   # the median estimator: measured 0.10


def test_one_step_student_reproduces_unequal_mode_weights():
    """CTM distillation as the policy trains it (L_CTM pseudo-Huber, L_DSM L2 with ctm.dsm_weighting) from the
    L2 teacher; the one-step jump sigma_max -> sigma_min must carry the teacher's 0.75 / 0.25."""
    tch = teacher("l2")
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(5)
    student = ToyNet(two_time=True)
    student.load_state_dict(tch.state_dict(), strict=False)
    target = ToyNet(two_time=True)
    target.load_state_dict(student.state_dict())
    target.requires_grad_(False)
    distill(student, target, tch, sample_data, 2000, CTMConfig().dsm_weighting, g)
    st = per_mode(one_step(student, _noise()))
    assert abs(st["frac1"] - 0.25) < 4 * SE_MASS, st         # measured 0.245
    for i in range(2):                                        # measured 0.012, 0.024
        assert st[f"mean_err{i}"] < 4 * float(SE_MEAN[i]) + float(STD[i]) / 4, (i, st)
        assert st[f"std{i}"] < 2 * float(STD[i]), (i, st)     # blurred at most 2x (measured 1.6x, 1.2x)

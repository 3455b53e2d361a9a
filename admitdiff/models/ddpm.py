"""DDPM (Ho et al. 2020) for the Diffusion Policy baseline, in a few pure functions (no diffusers).

Diffusion Policy's setting: 100 training steps, squared-cosine beta schedule (Nichol & Dhariwal 2021,
Eq. 17: alpha_bar(t) = cos^2(((t/T + s) / (1 + s)) pi/2), s = 0.008, betas capped at 0.999), epsilon
prediction, MSE loss, ancestral sampling with the posterior variance beta~_t (DDPM Eq. 7, "fixed small")
and the predicted x_0 clipped to [-1, 1] (the normalized action range); or DDIM (Song et al. 2021) over
fewer strided steps, which Diffusion Policy uses on its real robots (``DDPMConfig.inference``).

Shapes: samples (B, T, D); integer timesteps k (B,) in [0, num_train_steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping

import torch
from torch import Tensor

from admitdiff.models import rng
from admitdiff.models.config import DDPM_INFERENCE
from admitdiff.models.edm import append_dims

# eps(x_k, k, cond) -> predicted noise
EpsFn = Callable[[Tensor, Tensor, object], Tensor]


def squared_cosine_betas(num_steps: int, max_beta: float = 0.999, s: float = 0.008) -> Tensor:
    """beta_i = min(1 - alpha_bar((i+1)/T) / alpha_bar(i/T), max_beta), i = 0..T-1 (float64)."""
    def alpha_bar(t: float) -> float:
        return math.cos((t + s) / (1 + s) * math.pi / 2) ** 2

    return torch.tensor([min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
                         for i in range(num_steps)], dtype=torch.float64)


@dataclass(frozen=True)
class DDPMSchedule:
    betas: Tensor            # (T,) float64
    alphas_cumprod: Tensor   # (T,) float64, alpha_bar_k = prod_{i<=k} (1 - beta_i)

    @classmethod
    def squared_cosine(cls, num_steps: int, max_beta: float = 0.999) -> "DDPMSchedule":
        betas = squared_cosine_betas(num_steps, max_beta)
        return cls(betas, torch.cumprod(1 - betas, dim=0))

    @property
    def num_steps(self) -> int:
        return self.betas.shape[0]


def q_sample(x0: Tensor, k: Tensor, noise: Tensor, schedule: DDPMSchedule) -> Tensor:
    """Forward process (DDPM Eq. 4): x_k = sqrt(alpha_bar_k) x_0 + sqrt(1 - alpha_bar_k) eps."""
    ab = schedule.alphas_cumprod.to(x0.device)[k].to(x0.dtype)
    return append_dims(ab.sqrt(), x0.dim()) * x0 + append_dims((1 - ab).sqrt(), x0.dim()) * noise


def ddpm_losses(eps_fn: EpsFn, x0: Tensor, cond: object, schedule: DDPMSchedule, head_slices: Mapping[str, slice],
                mask: Tensor | None = None, generator: rng.Generator = None) -> dict[str, Tensor]:
    """DDPM simple loss (Eq. 14): ||eps - eps_hat(x_k, k)||^2, k ~ U{0..T-1}; per head the mean over the
    head's (T, D_h) entries (padded steps excluded). Returns name -> (B,)."""
    b = x0.shape[0]
    k = rng.randint(0, schedule.num_steps, (b,), generator, device=x0.device)
    noise = rng.randn(x0.shape, generator, device=x0.device, dtype=x0.dtype)
    eps_hat = eps_fn(q_sample(x0, k, noise, schedule), k, cond)
    m = torch.ones(x0.shape[:2], dtype=x0.dtype, device=x0.device) if mask is None else mask.to(x0.dtype)
    out = {}
    for name, sl in head_slices.items():
        se = (eps_hat[..., sl] - noise[..., sl]).pow(2) * append_dims(m, x0.dim())
        count = (m.sum(dim=1) * (sl.stop - sl.start)).clamp_min(1.0)
        out[name] = se.flatten(1).sum(dim=1) / count
    return out


def inference_timesteps(num_train_steps: int, num_inference_steps: int) -> list[int]:
    """Descending timesteps, evenly strided ("leading" spacing): 99, 98, ..., 0 for 100 of 100."""
    stride = num_train_steps // num_inference_steps
    return [i * stride for i in range(num_inference_steps)][::-1]


def ddpm_step(eps_hat: Tensor, k: int, k_prev: int, x_k: Tensor, schedule: DDPMSchedule, clip: bool = True,
              generator: rng.Generator = None) -> Tensor:
    """Ancestral step x_k -> x_{k_prev} (k_prev = -1: the final step to x_0) through the posterior
    q(x_prev | x_k, x0_hat) (DDPM Eqs. 6-7), with x0_hat = (x_k - sqrt(1 - ab_k) eps_hat) / sqrt(ab_k)."""
    ab = schedule.alphas_cumprod
    ab_t = float(ab[k])
    ab_prev = float(ab[k_prev]) if k_prev >= 0 else 1.0
    beta_t = 1 - ab_t / ab_prev                      # effective beta over a (possibly strided) step
    x0_hat = (x_k - math.sqrt(1 - ab_t) * eps_hat) / math.sqrt(ab_t)
    if clip:
        x0_hat = x0_hat.clamp(-1.0, 1.0)
    mean = (math.sqrt(ab_prev) * beta_t / (1 - ab_t)) * x0_hat \
        + (math.sqrt(1 - beta_t) * (1 - ab_prev) / (1 - ab_t)) * x_k
    if k_prev < 0:
        return mean
    var = (1 - ab_prev) / (1 - ab_t) * beta_t
    z = rng.randn(x_k.shape, generator, device=x_k.device, dtype=x_k.dtype)
    return mean + math.sqrt(max(var, 1e-20)) * z


def ddim_step(eps_hat: Tensor, k: int, k_prev: int, x_k: Tensor, schedule: DDPMSchedule, clip: bool = True,
              eta: float = 0.0, generator: rng.Generator = None) -> Tensor:
    """DDIM step x_k -> x_{k_prev} (Song et al. 2021, Eq. 12; k_prev = -1: the final step, ab_prev = 1):
    x_prev = sqrt(ab_prev) x0_hat + sqrt(1 - ab_prev - sigma^2) eps_hat + sigma z, with sigma = eta
    sqrt((1 - ab_prev) / (1 - ab_k)) sqrt(1 - ab_k / ab_prev) (Eq. 16). eta = 0: the deterministic sampler
    Diffusion Policy runs on its robots; eta = 1: DDPM's ancestral step (the same x_prev as :func:`ddpm_step` for
    the same z, where nothing is clipped). With ``clip`` x0_hat is clamped to [-1, 1] and the network's eps_hat is
    kept as it is, as diffusers' DDIMScheduler does by default (``use_clipped_model_output=False``, what Diffusion
    Policy calls). Re-deriving eps_hat from the clamped x0_hat instead (GLIDE's variant) was this function before
    ``a9a9504``; docs/results.md ("DP's sampler") has the closed-loop cells of both."""
    ab = schedule.alphas_cumprod
    ab_t = float(ab[k])
    ab_prev = float(ab[k_prev]) if k_prev >= 0 else 1.0
    x0_hat = (x_k - math.sqrt(1 - ab_t) * eps_hat) / math.sqrt(ab_t)
    if clip:
        x0_hat = x0_hat.clamp(-1.0, 1.0)
    var = eta ** 2 * (1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev)
    x = math.sqrt(ab_prev) * x0_hat + math.sqrt(max(1 - ab_prev - var, 0.0)) * eps_hat
    if var > 0 and k_prev >= 0:
        x = x + math.sqrt(var) * rng.randn(x_k.shape, generator, device=x_k.device, dtype=x_k.dtype)
    return x


@torch.no_grad()
def sample_ddpm(eps_fn: EpsFn, x_T: Tensor, cond: object, schedule: DDPMSchedule, num_inference_steps: int,
                clip: bool = True, generator: rng.Generator = None, inference: str = "ancestral",
                eta: float = 0.0) -> Tensor:
    """Sampling from x_T ~ N(0, I) over ``num_inference_steps`` evenly strided timesteps (each one network
    evaluation): ``inference="ancestral"`` (DDPM, :func:`ddpm_step`) or ``"ddim"`` (:func:`ddim_step`, ``eta``)."""
    if inference not in DDPM_INFERENCE:
        raise ValueError(f"unknown DDPM inference {inference!r}; choices are {list(DDPM_INFERENCE)}")
    steps = inference_timesteps(schedule.num_steps, num_inference_steps)
    x = x_T
    b = x.shape[0]
    for i, k in enumerate(steps):
        k_prev = steps[i + 1] if i + 1 < len(steps) else -1
        eps_hat = eps_fn(x, torch.full((b,), k, device=x.device, dtype=torch.long), cond)
        x = ddpm_step(eps_hat, k, k_prev, x, schedule, clip, generator) if inference == "ancestral" else \
            ddim_step(eps_hat, k, k_prev, x, schedule, clip, eta, generator)
    return x

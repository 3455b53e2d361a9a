"""EDM: "Elucidating the Design Space of Diffusion-Based Generative Models" (Karras et al. 2022), written once.

Small pure functions in the k-diffusion style. Shapes: samples are (B, T, D) (any (B, ...) works),
noise levels ``sigma`` are (B,) and broadcast over the trailing axes.

The teacher's probability-flow ODE (paper Eq. dA_t/dt, EDM Eq. 3 with sigma(t) = t):
    dA/dsigma = (A - D(A; sigma)) / sigma
with the preconditioned denoiser (EDM Eq. 7, Table 1 "Ours"):
    D(x; sigma) = c_skip(sigma) x + c_out(sigma) F(c_in(sigma) x; c_noise(sigma))

Loss (score matching, ``edm_training_loss``), computed PER SAMPLE and PER HEAD over the head's (T, D_h) block
(padded steps masked out); heads are summed with weights. Two metrics (``EDMConfig.score_metric``):
- ``"l2"``: EDM's weighted L2, lambda(sigma) ||D(A_0 + sigma n; sigma) - A_0||^2 (EDM Eq. 2 and Table 1; unit head
  weights: exactly EDM's loss over the chunk). Its minimiser is the posterior MEAN E[A_0 | A_t], which the PF-ODE
  needs to carry the data's mode weights (tests/test_loss_modes.py).
- ``"pseudo_huber"`` (the study's default): the paper's rho(x, y) = sqrt(||x - y||^2 + c^2) - c, c = 0.005 sqrt(D)
  (Eq. L_DSM), with lambda(sigma) inside. ~||x - y|| for all but tiny errors, it estimates the conditional MEDIAN
  (on an asymmetric two-mode toy the teacher put far more mass on the majority mode than the data), which biases
  mode weights but, measured on the five tasks' development seeds, succeeds as often or more at no higher peak forces
  (insertion 7/20 against L2's 0/20; docs/results.md, "The score-matching loss").
The consistency term L_CTM always uses pseudo-Huber (``ctm.ctm_losses``, ``head_losses``), as CTM and Consistency
Policy do: its target is a deterministic function of the student's input, so median and mean coincide there.

Weighting (``EDMConfig.loss_weighting``). Default ``"edm"``: EDM's lambda(sigma) = 1 / c_out^2 (Table 1), i.e.
unweighted L2 on the network output F. Option ``"none"``: unweighted in data space (the paper's L_DSM read
literally); the gradient on F then scales with c_out ~ sigma below sigma_data, so the denoiser learns to remove
small noise slowly and the sampled chunks keep it (measured with the pseudo-Huber metric on the drawer
demonstrations after 2500 steps: chunk-to-chunk-step jitter 22 mm unweighted vs 5 mm weighted, closed-loop success
3/8 vs 8/8; docs/architecture.md, "Policy choices"). Any positive weight of sigma alone keeps the minimiser at the
posterior mean.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping

import torch
from torch import Tensor

from admitdiff.models import rng

# F(x_in, c_noise, cond) -> network output; D(x, sigma, cond) -> denoised sample
NetFn = Callable[[Tensor, Tensor, object], Tensor]
DenoiserFn = Callable[[Tensor, Tensor, object], Tensor]


def append_dims(x: Tensor, ndim: int) -> Tensor:
    """(B,) -> (B, 1, ..., 1) with ``ndim`` dims in total."""
    return x.reshape(x.shape + (1,) * (ndim - x.dim()))


def karras_sigmas(n: int, sigma_min: float = 0.002, sigma_max: float = 80.0, rho: float = 7.0,
                  append_zero: bool = True, device: torch.device | str | None = None) -> Tensor:
    """EDM Eq. 5: sigma_i = (sigma_max^(1/rho) + i/(n-1) (sigma_min^(1/rho) - sigma_max^(1/rho)))^rho,
    i = 0..n-1, descending from sigma_max to sigma_min; ``append_zero`` adds sigma_N = 0 (n + 1 values)."""
    if n < 1:
        raise ValueError(f"karras_sigmas: n must be >= 1, got {n}")
    if not 0 < sigma_min < sigma_max:
        raise ValueError(f"karras_sigmas: need 0 < sigma_min < sigma_max, got {sigma_min}, {sigma_max}")
    ramp = torch.linspace(0, 1, n, dtype=torch.float64) if n > 1 else torch.zeros(1, dtype=torch.float64)
    lo, hi = sigma_min ** (1 / rho), sigma_max ** (1 / rho)
    sigmas = (hi + ramp * (lo - hi)) ** rho
    if append_zero:
        sigmas = torch.cat([sigmas, sigmas.new_zeros(1)])
    return sigmas.float().to(device)


def edm_scalings(sigma: Tensor, sigma_data: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """EDM Table 1 preconditioning, the ONE place it is written:
    c_skip = sd^2 / (sigma^2 + sd^2), c_out = sigma sd / sqrt(sigma^2 + sd^2), c_in = 1 / sqrt(sigma^2 + sd^2),
    c_noise = ln(sigma) / 4. With data std sd, c_in x has unit variance and the target of F has unit variance."""
    var = sigma ** 2 + sigma_data ** 2
    c_skip = sigma_data ** 2 / var
    c_out = sigma * sigma_data / var.sqrt()
    c_in = 1.0 / var.sqrt()
    c_noise = sigma.log() / 4.0
    return c_skip, c_out, c_in, c_noise


def edm_loss_weight(sigma: Tensor, sigma_data: float) -> Tensor:
    """EDM Table 1: lambda(sigma) = (sigma^2 + sd^2) / (sigma sd)^2 = 1 / c_out^2."""
    return (sigma ** 2 + sigma_data ** 2) / (sigma * sigma_data) ** 2


def edm_denoise(net: NetFn, x: Tensor, sigma: Tensor, cond: object, sigma_data: float) -> Tensor:
    """EDM Eq. 7: D(x; sigma) = c_skip x + c_out F(c_in x; c_noise). ``sigma`` (B,)."""
    c_skip, c_out, c_in, c_noise = (append_dims(c, x.dim()) if i < 3 else c
                                    for i, c in enumerate(edm_scalings(sigma, sigma_data)))
    return c_skip * x + c_out * net(c_in * x, c_noise, cond)


def sample_training_sigmas(batch: int, p_mean: float = -1.2, p_std: float = 1.2, generator: rng.Generator = None,
                           device: torch.device | str | None = None) -> Tensor:
    """EDM Table 1 training noise distribution: ln(sigma) ~ N(P_mean, P_std^2). -> (B,)"""
    return (rng.randn((batch,), generator, device=device) * p_std + p_mean).exp()


def pseudo_huber(x: Tensor, y: Tensor, c: float, mask: Tensor | None = None, scale: Tensor | None = None) -> Tensor:
    """rho(x, y) = sqrt(||s (x - y)||^2 + c^2) - c per sample, the norm over all non-batch axes.

    x, y (B, T, D); mask (B, T) bool, False steps excluded; scale (B,) multiplies the difference
    (sqrt of a loss weight). Returns (B,)."""
    diff = x - y
    if mask is not None:
        diff = diff * append_dims(mask.to(diff.dtype), diff.dim())
    if scale is not None:
        diff = diff * append_dims(scale, diff.dim())
    sq = diff.pow(2).flatten(1).sum(dim=1)
    # sqrt(sq + c^2) - c written without the cancellation that loses all digits when sq << c^2
    return sq / (torch.sqrt(sq + c * c) + c)


def head_losses(pred: Tensor, target: Tensor, head_slices: Mapping[str, slice], huber_c: float,
                mask: Tensor | None = None, scale: Tensor | None = None) -> dict[str, Tensor]:
    """Per-head pseudo-Huber losses, each (B,), with c = huber_c * sqrt(D_head) (paper: c = 0.005 sqrt(D))."""
    out = {}
    for name, sl in head_slices.items():
        d = sl.stop - sl.start
        out[name] = pseudo_huber(pred[..., sl], target[..., sl], huber_c * math.sqrt(d), mask, scale)
    return out


def weighted_total(losses: Mapping[str, Tensor], weights: Mapping[str, float]) -> Tensor:
    """Batch-mean of sum_h w_h * loss_h. ``losses`` name -> (B,)."""
    return sum(weights.get(n, 1.0) * v.mean() for n, v in losses.items())


def weighted_l2(pred: Tensor, target: Tensor, mask: Tensor | None = None, scale: Tensor | None = None) -> Tensor:
    """||s (pred - target)||^2 per sample, summed over all non-batch axes. mask (B, T) bool (False steps
    excluded), scale (B,) multiplies the difference (sqrt of the loss weight). Returns (B,)."""
    diff = pred - target
    if mask is not None:
        diff = diff * append_dims(mask.to(diff.dtype), diff.dim())
    if scale is not None:
        diff = diff * append_dims(scale, diff.dim())
    return diff.pow(2).flatten(1).sum(dim=1)


def edm_training_loss(denoiser: DenoiserFn, x0: Tensor, cond: object, head_slices: Mapping[str, slice],
                      sigma_data: float, p_mean: float, p_std: float, huber_c: float, weighting: str = "edm",
                      mask: Tensor | None = None, generator: rng.Generator = None, *,
                      metric: str) -> dict[str, Tensor]:
    """Score-matching loss E[lambda(sigma) ||D(A_0 + sigma n; sigma) - A_0||^2], sigma log-normal (EDM Eq. 2).
    Returns per-head (B,) losses (normalized action units squared).

    ``denoiser(x, sigma, cond)`` is any D(x; sigma) (the teacher, or the CTM student's g at s = t).
    ``metric`` (no default here: the one default is ``EDMConfig.score_metric``'s): "l2" (unbiased for the
    posterior mean) or "pseudo_huber" (the paper's rho with c = huber_c sqrt(D_head), weight inside the metric; a
    median estimator). ``huber_c`` is used by "pseudo_huber" only."""
    if weighting not in ("edm", "none"):
        raise ValueError(f"weighting must be 'edm' or 'none', got {weighting!r}")
    if metric not in ("l2", "pseudo_huber"):
        raise ValueError(f"metric must be 'l2' or 'pseudo_huber', got {metric!r}")
    sigma = sample_training_sigmas(x0.shape[0], p_mean, p_std, generator, x0.device).to(x0.dtype)
    noise = rng.randn(x0.shape, generator, device=x0.device, dtype=x0.dtype)
    x = x0 + append_dims(sigma, x0.dim()) * noise
    denoised = denoiser(x, sigma, cond)
    scale = edm_loss_weight(sigma, sigma_data).sqrt() if weighting == "edm" else None
    if metric == "pseudo_huber":
        return head_losses(denoised, x0, head_slices, huber_c, mask, scale)
    return {name: weighted_l2(denoised[..., sl], x0[..., sl], mask, scale) for name, sl in head_slices.items()}


@torch.no_grad()
def heun_step(denoiser: DenoiserFn, x: Tensor, sigma: Tensor, sigma_next: Tensor, cond: object) -> Tensor:
    """One step of EDM Algorithm 1 (no churn) from sigma to sigma_next, both (B,) (may differ per sample).

    Euler x' = x + (s' - s) d(x, s), then the trapezoidal correction unless sigma_next == 0.
    Samples with sigma_next == sigma are returned unchanged (CTM's ragged teacher solves)."""
    nd = x.dim()
    same = sigma_next == sigma
    safe_sigma = torch.where(same, torch.ones_like(sigma), sigma)
    d = (x - denoiser(x, safe_sigma, cond)) / append_dims(safe_sigma, nd)
    h = append_dims(sigma_next - sigma, nd)
    x_euler = x + h * d
    final = sigma_next == 0
    if bool(final.all()):          # last step to sigma = 0: Euler only (Algorithm 1, line 8 not taken)
        out = x_euler
    else:
        safe_next = torch.where(final | same, torch.ones_like(sigma_next), sigma_next)
        d_next = (x_euler - denoiser(x_euler, safe_next, cond)) / append_dims(safe_next, nd)
        x_heun = x + h * (d + d_next) / 2
        out = torch.where(append_dims(final, nd), x_euler, x_heun)
    return torch.where(append_dims(same, nd), x, out)


@torch.no_grad()
def sample_heun(denoiser: DenoiserFn, x_T: Tensor, sigmas: Tensor, cond: object) -> Tensor:
    """EDM Algorithm 1, deterministic (S_churn = 0): integrate the PF-ODE through ``sigmas`` (descending,
    usually ending in 0; see :func:`karras_sigmas`). ``x_T`` must already be scaled by sigmas[0].
    Network evaluations: 2 (len(sigmas) - 1) - 1 when the last sigma is 0."""
    x = x_T
    b = x.shape[0]
    for i in range(len(sigmas) - 1):
        s, s_next = sigmas[i].expand(b), sigmas[i + 1].expand(b)
        x = heun_step(denoiser, x, s.to(x.dtype), s_next.to(x.dtype), cond)
    return x


def heun_evaluations(num_steps: int) -> int:
    """Network evaluations of :func:`sample_heun` over ``num_steps`` steps ending at sigma = 0."""
    return 2 * num_steps - 1

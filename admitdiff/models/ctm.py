"""Consistency Trajectory Models (Kim et al. 2023, "CTM: Learning Probability Flow ODE Trajectory of
Diffusion"), as used for action chunks by Consistency Policy (Prasad et al. 2024) and by the paper's student.

The student pi_phi(A_t, t, s; obs) jumps along the teacher's PF-ODE from time t to an earlier time s <= t.
Parametrization (CTM Eq. 6), with EDM preconditioning for g (see ``edm.edm_scalings``):
    g(x, t, s) = c_skip(t) x + c_out(t) F(c_in(t) x; c_noise(t), c_noise(s))
    G(x, t, s) = (s / t) x + (1 - s / t) g(x, t, s)
so G(x, t, t) = x exactly, and a student initialized from the teacher (zero s-embedding, so g = D_teacher)
starts as the teacher's Euler step from t to s.

Distillation loss L_cons = k0 L_CTM + k1 L_DSM (paper Eq. L_cons):
* times s <= u < v are drawn on the discretized Karras schedule (``num_bins`` points, index 0 = sigma_max,
  last = sigma_min), u at most ``ode_steps_max`` grid steps below v;
* A_v = A_0 + v n; A_u = Heun solve of the FROZEN teacher's PF-ODE from v to u (no grad);
* L_CTM ("soft consistency", CTM Eq. 8, compared in data space):
      x_est    = G_tgt( G_phi(A_v, v, s), s, sigma_min )      gradient flows through the INNER student jump
      x_target = G_tgt( G_tgt(A_u, u, s), s, sigma_min )      no gradient at all
  rho(x_est, x_target), where G_tgt is the target network (EMA of the student, ``target_decay``; stop-grad:
  its parameters have requires_grad=False, but the student's output still carries the gradient through
  it). NOTE: a public implementation computed the outer mapping of x_est under ``torch.no_grad()``, which
  cuts the student out of L_CTM entirely; the tests check this gradient is nonzero.
* L_DSM (CTM Eq. 9): EDM denoising loss of the student's g at s = t, g_phi(A_t, t, t) ~ A_0; this trains
  the infinitesimal jump (the local ODE direction) without pulling the long jumps towards the posterior
  mean (Consistency Policy's code uses G(A_t, t, sigma_min) instead). Unweighted by default
  (``ctm.dsm_weighting``): with EDM's lambda(sigma) it is ~10x L_CTM and the long jumps stop learning.
Distances: L_CTM uses the paper's pseudo-Huber metric per head (``edm.head_losses``, c = huber_c sqrt(D_h)),
unweighted, as CTM and Consistency Policy do: its target is a deterministic function of A_v, so a robust distance
costs nothing there. L_DSM is EDM's L2 (``edm.edm_training_loss``): a score-matching term must estimate the
posterior mean, and an L1-like distance would estimate the median and shift mass towards the majority mode.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping

import torch
from torch import Tensor, nn

from admitdiff.models import rng
from admitdiff.models.edm import append_dims, edm_scalings, head_losses, heun_step, karras_sigmas

# F(x_in, c_noise_t, cond, c_noise_s) -> network output
TwoTimeNetFn = Callable[[Tensor, Tensor, object, Tensor], Tensor]
# (x, t, s) -> G(x, t, s) with the conditioning already bound
JumpFn = Callable[[Tensor, Tensor, Tensor], Tensor]
# (x, sigma) -> D(x; sigma) with the conditioning already bound
BoundDenoiserFn = Callable[[Tensor, Tensor], Tensor]


def ctm_g(net: TwoTimeNetFn, x: Tensor, t: Tensor, s: Tensor, cond: object, sigma_data: float) -> Tensor:
    """g(x, t, s) = c_skip(t) x + c_out(t) F(c_in(t) x; c_noise(t), c_noise(s)). t, s (B,)."""
    c_skip, c_out, c_in, c_noise_t = edm_scalings(t, sigma_data)
    c_noise_s = s.log() / 4.0
    nd = x.dim()
    return append_dims(c_skip, nd) * x + append_dims(c_out, nd) * net(append_dims(c_in, nd) * x, c_noise_t, cond,
                                                                       c_noise_s)


def ctm_G(x: Tensor, g: Tensor, t: Tensor, s: Tensor) -> Tensor:
    """CTM Eq. 6: G(x, t, s) = (s/t) x + (1 - s/t) g."""
    r = append_dims(s / t, x.dim())
    return r * x + (1 - r) * g


def ctm_jump(net: TwoTimeNetFn, x: Tensor, t: Tensor, s: Tensor, cond: object, sigma_data: float) -> Tensor:
    return ctm_G(x, ctm_g(net, x, t, s, cond, sigma_data), t, s)


def ctm_grid(num_bins: int, sigma_min: float, sigma_max: float, rho: float,
             device: torch.device | str | None = None) -> Tensor:
    """The discretized Karras schedule (EDM Eq. 5) without the final 0: (num_bins,), descending."""
    return karras_sigmas(num_bins, sigma_min, sigma_max, rho, append_zero=False, device=device)


def sample_ctm_indices(batch: int, num_bins: int, ode_steps_max: int, generator: rng.Generator = None,
                       device: torch.device | str | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Grid indices (i_v, i_u, i_s), each (B,) long, with i_v < i_u <= i_s <= num_bins - 1 and
    i_u - i_v <= ode_steps_max; i.e. sigma_s <= sigma_u < sigma_v (index 0 = sigma_max).
    i_v ~ U{0..N-2}, i_s ~ U{i_v+1..N-1}, i_u ~ U{i_v+1..i_s}, then capped at i_v + ode_steps_max."""
    n = num_bins
    u01 = rng.rand((3, batch), generator, dim=1, device=device)      # (3, B): the batch is axis 1
    i_v = (u01[0] * (n - 1)).long().clamp_max(n - 2)
    span_s = (n - 1 - i_v).float()                                  # choices for i_s: i_v+1 .. n-1
    i_s = i_v + 1 + (u01[1] * span_s).long().clamp_max(span_s.long() - 1)
    span_u = (i_s - i_v).float()                                    # choices for i_u: i_v+1 .. i_s
    i_u = i_v + 1 + (u01[2] * span_u).long().clamp_max(span_u.long() - 1)
    i_u = torch.minimum(i_u, i_v + ode_steps_max)
    return i_v, i_u, i_s


@torch.no_grad()
def teacher_solve(teacher: BoundDenoiserFn, x_v: Tensor, grid: Tensor, i_v: Tensor, i_u: Tensor,
                  max_steps: int) -> Tensor:
    """Heun-integrate the teacher's PF-ODE from grid[i_v] to grid[i_u] (per sample, ragged: samples that
    arrive early stay put). At most ``max_steps`` grid steps, each 2 teacher evaluations."""
    x = x_v
    n = grid.shape[0]
    for k in range(max_steps):
        cur = torch.minimum(i_v + k, i_u)
        nxt = torch.minimum(i_v + k + 1, i_u)
        if bool((cur == nxt).all()):
            break
        x = heun_step(lambda y, sig, _c: teacher(y, sig), x, grid[cur.clamp_max(n - 1)].to(x.dtype),
                      grid[nxt.clamp_max(n - 1)].to(x.dtype), None)
    return x


def ctm_losses(student: JumpFn, target: JumpFn, teacher: BoundDenoiserFn, x0: Tensor, grid: Tensor,
               ode_steps_max: int, head_slices: Mapping[str, slice], huber_c: float,
               mask: Tensor | None = None, generator: rng.Generator = None) -> dict[str, Tensor]:
    """Per-head L_CTM, each (B,). ``student`` carries the gradient; ``target`` must have frozen parameters
    (it is NOT wrapped in no_grad for x_est: the student's jump flows through it)."""
    b = x0.shape[0]
    i_v, i_u, i_s = sample_ctm_indices(b, grid.shape[0], ode_steps_max, generator, x0.device)
    v, u, s = (grid[i].to(x0.dtype) for i in (i_v, i_u, i_s))
    sigma_min = grid[-1].to(x0.dtype).expand(b)
    noise = rng.randn(x0.shape, generator, device=x0.device, dtype=x0.dtype)
    x_v = x0 + append_dims(v, x0.dim()) * noise                       # (B, T, D)
    x_u = teacher_solve(teacher, x_v, grid, i_v, i_u, ode_steps_max)  # (B, T, D), no grad
    est = target(student(x_v, v, s), s, sigma_min)                    # grad through student(...)
    with torch.no_grad():
        tgt = target(target(x_u, u, s), s, sigma_min)
    return head_losses(est, tgt, head_slices, huber_c, mask)


@torch.no_grad()
def sample_ctm(jump: JumpFn, x_T: Tensor, sigmas: Tensor, gamma: float = 0.0,
               generator: rng.Generator = None) -> Tensor:
    """CTM gamma-sampling (CTM Algorithm 1) through ``sigmas`` (descending, sigmas[0] = sigma_max,
    sigmas[-1] = sigma_min). ``[sigma_max, sigma_min]`` is the single-step sampler (1 evaluation).

    Each step jumps from t_n to s = max(sqrt(1 - gamma^2) t_{n+1}, sigma_min) and re-noises to t_{n+1}
    with std sqrt(t_{n+1}^2 - s^2): gamma = 0 is the deterministic chain along one trajectory, gamma = 1
    jumps to the data and re-noises (multi-step consistency sampling). The last step lands on sigmas[-1]."""
    if sigmas.dim() != 1 or sigmas.shape[0] < 2:
        raise ValueError(f"sample_ctm: sigmas must be 1-d with >= 2 values, got shape {tuple(sigmas.shape)}")
    if not bool((sigmas[1:] < sigmas[:-1]).all()):
        raise ValueError(f"sample_ctm: sigmas must be strictly descending, got {sigmas.tolist()}")
    b = x_T.shape[0]
    end = float(sigmas[-1])
    x = x_T
    n = sigmas.shape[0] - 1
    for i in range(n):
        t, t_next = float(sigmas[i]), float(sigmas[i + 1])
        last = i == n - 1
        s = t_next if last else max(math.sqrt(max(1.0 - gamma * gamma, 0.0)) * t_next, end)
        x = jump(x, x.new_full((b,), t), x.new_full((b,), s))
        if not last and t_next > s:
            z = rng.randn(x.shape, generator, device=x.device, dtype=x.dtype)
            x = x + math.sqrt(t_next ** 2 - s ** 2) * z
    return x


@torch.no_grad()
def ema_update_(target: nn.Module, online: nn.Module, decay: float) -> None:
    """target <- decay * target + (1 - decay) * online, parameters; buffers copied. decay 0 = copy."""
    t_params = [p for p in target.parameters()]
    o_params = [p.detach() for p in online.parameters()]
    if len(t_params) != len(o_params):
        raise ValueError(f"ema_update_: {len(t_params)} target vs {len(o_params)} online parameters")
    if decay == 0.0:
        torch._foreach_copy_(t_params, o_params)
    else:
        torch._foreach_lerp_(t_params, o_params, 1.0 - decay)
    for tb, ob in zip(target.buffers(), online.buffers()):
        tb.copy_(ob)

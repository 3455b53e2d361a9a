"""Admittance gain tuning by gradient descent through the differentiable controller (beyond the paper).

The paper hand-tunes M_d, B_d, K_d per task (Sec. IV-B). ``admitdiff tune-gains`` automates it in two steps:

1. :func:`identify_contact` fits, per world axis, a unilateral linear spring-damper contact from recorded
   (position, force) pairs by least squares (FORCE SIGN of ``admitdiff.keys``: force BY the environment ON the
   hand, world frame):
       d = s (x_s - p)          penetration along the contact normal s in {+1, -1} (m)
       F = s relu(k_e d + b_e d_dot) for d > 0, else 0
   e.g. a table under the palm: s = +1 on z, x_s = table height, F_z = k_e (x_s - p_z) > 0 when pressing.
2. :func:`tune_gains` closes the loop controller + contact model in :func:`admitdiff.control.admittance.rollout`
   (assuming the arm tracks the commanded point) and minimises the force-tracking RMSE ``sqrt(mean |F - F_d|^2)``
   over recorded desired trajectories (p_d, F_d) with Adam.

Stability by construction (a parametrisation, so every iterate satisfies the bounds, not a penalty):
    K      = exp(log K_min + (log K_max - log K_min) sigmoid(theta_K))  (N/m, log-uniform box: scale-free steps)
    w_n    = w_max sigmoid(theta_w),  M = (K + k_e) / w_n^2           (closed-loop natural frequency, rad/s)
    zeta   = zeta_min + (zeta_max - zeta_min) sigmoid(theta_z),  B = 2 zeta sqrt(M (K + k_e))
so the contact damping ratio zeta = B / (2 sqrt(M (K + k_e))) >= zeta_min (0.7) always (and the free-space
ratio, with k_e = 0, is larger still). ``w_max`` and ``zeta_max`` keep the semi-implicit Euler step stable:
2 zeta w_n dt <= 2 * 3 * 100 * 0.002 = 1.2 < 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
import torch
from torch import Tensor

from admitdiff.control.admittance import AdmittanceConfig, rollout
from admitdiff.keys import PHYSICS_DT, TRACE_FORCE_DESIRED, TRACE_POS_DESIRED

__all__ = ["ContactModel", "ControlTraces", "TuneBounds", "identify_contact", "tune_gains", "force_rmse"]


@dataclass(frozen=True)
class ContactModel:
    """Per-axis unilateral spring-damper contact (world frame). Axes with ``stiffness == 0`` are free.

    stiffness k_e (3,) N/m >= 0; surface x_s (3,) m; damping b_e (3,) N s/m >= 0; normal_sign s (3,) +-1
    (direction of the force the surface exerts on the hand); r2 (3,) coefficient of determination of the fit
    on the contact samples (nan for free axes); n_contact (3,) samples used per axis.
    """

    stiffness: tuple[float, float, float]
    surface: tuple[float, float, float]
    damping: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal_sign: tuple[float, float, float] = (1.0, 1.0, 1.0)
    r2: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    n_contact: tuple[int, int, int] = (0, 0, 0)

    def __post_init__(self) -> None:
        for name in ("stiffness", "surface", "damping", "normal_sign"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"ContactModel.{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if min(self.stiffness) < 0 or min(self.damping) < 0:
            raise ValueError(f"ContactModel.stiffness/damping must be >= 0, got {self.stiffness}, {self.damping}")
        if any(s not in (1.0, -1.0) for s in self.normal_sign):
            raise ValueError(f"ContactModel.normal_sign must be +1 or -1 per axis, got {self.normal_sign}")

    def force(self, p: Tensor, v: Tensor) -> Tensor:
        """Contact force BY the environment ON the hand (B, 3) N at commanded point p (B, 3) m, velocity v m/s."""
        kw = {"dtype": p.dtype, "device": p.device}
        s = torch.tensor(self.normal_sign, **kw)
        d = s * (torch.tensor(self.surface, **kw) - p)  # penetration, > 0 in contact
        mag = torch.relu(torch.tensor(self.stiffness, **kw) * d - torch.tensor(self.damping, **kw) * s * v)
        return s * torch.where(d > 0, mag, torch.zeros_like(mag))

    def __call__(self, p: Tensor, v: Tensor, k: int = 0) -> Tensor:  # the rollout(force=callable) signature
        return self.force(p, v)


def identify_contact(pos: Tensor | np.ndarray, force: Tensor | np.ndarray, dt: float = PHYSICS_DT, *,
                     force_threshold_n: float = 1.0, fit_damping: bool = True,
                     min_samples: int = 10) -> ContactModel:
    """Least-squares fit of :class:`ContactModel` from recorded positions (T, 3) or (B, T, 3) (m, world; use
    the measured EE position) and forces (same shape, N, FORCE SIGN). Samples with ``|F_a| > force_threshold_n``
    are contact samples of axis a; the normal sign is the sign of their mean force; then
    ``s F = k_e s x_s - k_e s p - b_e s p_dot`` is linear in (k_e x_s, k_e, b_e). Velocities come from
    central differences along T with spacing ``dt``. An axis with fewer than ``min_samples`` contact samples
    is free (k_e = 0)."""
    P = np.asarray(pos.detach().cpu() if isinstance(pos, Tensor) else pos, dtype=np.float64)
    F = np.asarray(force.detach().cpu() if isinstance(force, Tensor) else force, dtype=np.float64)
    if P.shape != F.shape or P.ndim not in (2, 3) or P.shape[-1] != 3:
        raise ValueError(f"pos and force must both be (T, 3) or (B, T, 3), got {P.shape} and {F.shape}")
    if not (np.isfinite(P).all() and np.isfinite(F).all()):
        raise ValueError("pos/force contain NaN/inf")
    if not dt > 0 or not force_threshold_n > 0:
        raise ValueError(f"dt and force_threshold_n must be > 0, got {dt}, {force_threshold_n}")
    if P.ndim == 2:
        P, F = P[None], F[None]
    if P.shape[1] < 3:
        raise ValueError(f"need at least 3 samples along T, got {P.shape[1]}")
    V = np.gradient(P, dt, axis=1)
    P, V, F = (x.reshape(-1, 3) for x in (P, V, F))
    k_e, x_s, b_e, sign, r2, n_c = [0.0] * 3, [0.0] * 3, [0.0] * 3, [1.0] * 3, [math.nan] * 3, [0] * 3
    for a in range(3):
        contact = np.abs(F[:, a]) > force_threshold_n
        n = int(contact.sum())
        if n < min_samples:
            x_s[a] = float(P[:, a].mean())
            continue
        s = 1.0 if F[contact, a].mean() > 0 else -1.0
        contact &= s * F[:, a] > force_threshold_n  # only the dominant side pushes: a surface cannot pull
        y = s * F[contact, a]
        cols = [np.ones_like(y), -s * P[contact, a]] + ([-s * V[contact, a]] if fit_damping else [])
        A = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        if coef[1] <= 0:
            raise ValueError(f"identify_contact: axis {'xyz'[a]} force does not grow with penetration "
                             f"(fitted k_e = {coef[1]:.3g} N/m); no spring contact in these samples")
        k_e[a], sign[a], n_c[a] = float(coef[1]), s, int(contact.sum())
        x_s[a] = float(coef[0] / (coef[1] * s))
        b_e[a] = float(max(coef[2], 0.0)) if fit_damping else 0.0
        resid = y - A @ coef
        r2[a] = float(1.0 - resid.var() / max(y.var(), 1e-300))
    return ContactModel(tuple(k_e), tuple(x_s), tuple(b_e), tuple(sign),  # type: ignore[arg-type]
                        tuple(r2), tuple(n_c))  # type: ignore[arg-type]


@dataclass(frozen=True)
class ControlTraces:
    """Desired trajectories to tune on: p_d (B, T, 3) m and F_d (B, T, 3) N (world, 500 Hz), optional v_d,
    a_d (B, T, 3) and start points p0 (B, 3) (default p_d[:, 0])."""

    p_d: Tensor
    force_d: Tensor
    v_d: Tensor | None = None
    a_d: Tensor | None = None
    p0: Tensor | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.p_d, Tensor) or self.p_d.dim() != 3 or self.p_d.shape[-1] != 3:
            raise ValueError(f"ControlTraces.p_d must be a (B, T, 3) tensor, got "
                             f"{tuple(self.p_d.shape) if isinstance(self.p_d, Tensor) else type(self.p_d).__name__}")
        for name in ("force_d", "v_d", "a_d"):
            x = getattr(self, name)
            if x is not None and (not isinstance(x, Tensor) or x.shape != self.p_d.shape):
                raise ValueError(f"ControlTraces.{name} must have the shape of p_d {tuple(self.p_d.shape)}")
        if self.p0 is not None and tuple(self.p0.shape) != (self.p_d.shape[0], 3):
            raise ValueError(f"ControlTraces.p0 must be ({self.p_d.shape[0]}, 3), got {tuple(self.p0.shape)}")
        for name in ("p_d", "force_d", "v_d", "a_d", "p0"):
            x = getattr(self, name)
            if x is not None and not bool(torch.isfinite(x).all()):
                raise ValueError(f"ControlTraces.{name} contains NaN/inf")

    @classmethod
    def from_mapping(cls, d: Mapping[str, Tensor]) -> "ControlTraces":
        """From recorded per-step traces keyed by keys.TRACE_POS_DESIRED / TRACE_FORCE_DESIRED, each
        (B, T, 3) (concatenate the (n_sub, 3) traces of consecutive env steps along T first)."""
        missing = [k for k in (TRACE_POS_DESIRED, TRACE_FORCE_DESIRED) if k not in d]
        if missing:
            raise ValueError(f"ControlTraces.from_mapping: missing keys {missing}")
        return cls(torch.as_tensor(d[TRACE_POS_DESIRED], dtype=torch.float64),
                   torch.as_tensor(d[TRACE_FORCE_DESIRED], dtype=torch.float64))


@dataclass(frozen=True)
class TuneBounds:
    """Search box of the parametrisation (module docstring). Units N/m, rad/s, -."""

    stiffness_min: float = 50.0
    stiffness_max: float = 2.0e4
    zeta_min: float = 0.7
    zeta_max: float = 3.0
    omega_max: float = 100.0  # 0.2 / dt at 500 Hz

    def __post_init__(self) -> None:
        if not 0 < self.stiffness_min < self.stiffness_max:
            raise ValueError(f"TuneBounds needs 0 < stiffness_min < stiffness_max, got {self.stiffness_min}, "
                             f"{self.stiffness_max}")
        if not 0 < self.zeta_min < self.zeta_max:
            raise ValueError(f"TuneBounds needs 0 < zeta_min < zeta_max, got {self.zeta_min}, {self.zeta_max}")
        if not self.omega_max > 0:
            raise ValueError(f"TuneBounds.omega_max must be > 0 rad/s, got {self.omega_max}")


def force_rmse(force: Tensor, force_d: Tensor) -> Tensor:
    """sqrt(mean over envs, time of |F - F_d|^2), N."""
    return torch.sqrt(((force - force_d) ** 2).sum(-1).mean())


def _logit(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 1e-6, 1 - 1e-6)
    return np.log(x / (1 - x))


class _Params(torch.nn.Module):
    """theta -> (M, B, K) per axis, with zeta >= zeta_min w.r.t. K + k_e for every theta."""

    def __init__(self, init: AdmittanceConfig, k_env: np.ndarray, bounds: TuneBounds) -> None:
        super().__init__()
        self.bounds = bounds
        self.register_buffer("k_env", torch.tensor(k_env, dtype=torch.float64))
        m0, b0, k0 = (np.asarray(x, dtype=np.float64) for x in (init.mass, init.damping, init.stiffness))
        k0c = np.clip(k0, bounds.stiffness_min * 1.001, bounds.stiffness_max * 0.999)
        k_tot = k0c + k_env
        w0 = np.sqrt(k_tot / m0)
        z0 = b0 / (2 * np.sqrt(m0 * k_tot))
        self.projected = bool((k0c != k0).any() or (w0 >= bounds.omega_max).any()
                              or (z0 <= bounds.zeta_min).any() or (z0 >= bounds.zeta_max).any())
        f64 = lambda x: torch.nn.Parameter(torch.tensor(x, dtype=torch.float64))  # noqa: E731
        self._log_k = (math.log(bounds.stiffness_min), math.log(bounds.stiffness_max))
        self.theta_k = f64(_logit((np.log(k0c) - self._log_k[0]) / (self._log_k[1] - self._log_k[0])))
        self.theta_w = f64(_logit(w0 / bounds.omega_max))
        self.theta_z = f64(_logit((z0 - bounds.zeta_min) / (bounds.zeta_max - bounds.zeta_min)))

    def forward(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        bd = self.bounds
        lo, hi = self._log_k
        k = torch.exp(lo + (hi - lo) * torch.sigmoid(self.theta_k))
        w = bd.omega_max * torch.sigmoid(self.theta_w)
        zeta = bd.zeta_min + (bd.zeta_max - bd.zeta_min) * torch.sigmoid(self.theta_z)
        k_tot = k + self.k_env
        m = k_tot / (w * w)
        b = 2.0 * zeta * torch.sqrt(m * k_tot)
        return m, b, k, zeta


def _check_tune_args(contact_model, traces, init, steps: int, lr: float) -> None:
    """:func:`tune_gains`'s arguments checked (ValueError naming the bad one)."""
    if not isinstance(contact_model, ContactModel):
        raise ValueError(f"contact_model must be a ContactModel, got {type(contact_model).__name__}")
    if not isinstance(traces, ControlTraces):
        raise ValueError(f"traces must be ControlTraces, got {type(traces).__name__}")
    if not isinstance(init, AdmittanceConfig):
        raise ValueError(f"init must be an AdmittanceConfig, got {type(init).__name__}")
    if steps < 0 or not lr > 0:
        raise ValueError(f"steps must be >= 0 and lr > 0, got steps={steps}, lr={lr}")


def _descend(params: "_Params", simulate, steps: int, lr: float) -> list[float]:
    """``steps`` Adam steps on ``simulate(m, b, k)`` (the RMSE, N); ``params`` left at the best iterate seen
    (the last update is evaluated once more and kept only if it is better). Returns the loss history."""
    opt = torch.optim.Adam(params.parameters(), lr=lr)
    history: list[float] = []
    best = (math.inf, None)
    for _ in range(steps):
        opt.zero_grad()
        m, b, k, _ = params()
        loss = simulate(m, b, k)
        if not torch.isfinite(loss):
            raise FloatingPointError("tune_gains: the simulated loop diverged (non-finite RMSE)")
        loss.backward()
        history.append(float(loss.detach()))
        if history[-1] < best[0]:
            best = (history[-1], {n: p.detach().clone() for n, p in params.named_parameters()})
        opt.step()
    with torch.no_grad():
        if best[1] is not None:
            m, b, k, _ = params()
            if float(simulate(m, b, k)) > best[0]:
                for n, p in params.named_parameters():
                    p.copy_(best[1][n])
    return history


def tune_gains(contact_model: ContactModel, traces: ControlTraces, init: AdmittanceConfig, steps: int = 100,
               lr: float = 0.05, *, bounds: TuneBounds | None = None,
               limits: bool = True) -> tuple[AdmittanceConfig, dict[str, object]]:
    """Fit per-axis (M, B, K) minimising the closed-loop force-tracking RMSE (N) on ``traces``.

    Returns the tuned config (``init`` with mass/damping/stiffness replaced) and a report: ``rmse_before``
    (with ``init`` exactly as given), ``rmse_after``, ``loss_history``, per-axis ``zeta_contact``
    (w.r.t. K + k_e, >= zeta_min by construction), ``zeta_free`` (w.r.t. K), ``omega_n``, and
    ``init_projected`` (True when ``init`` lay outside the bounds and started from the nearest feasible point).
    ``limits`` keeps the config's safety limits in the simulated loop. Without ``traces.v_d`` the desired
    velocity is the forward difference of ``p_d`` (what the executor feeds: the slope of the interpolant).
    Cost: one forward + backward pass through T controller steps per Adam step.
    """
    _check_tune_args(contact_model, traces, init, steps, lr)
    bounds = bounds or TuneBounds()
    f64 = lambda x: None if x is None else x.to(torch.float64)  # noqa: E731
    p_d, force_d, v_d, a_d = f64(traces.p_d), f64(traces.force_d), f64(traces.v_d), f64(traces.a_d)
    if v_d is None:  # the executor feeds the interpolant's slope as v_d; recover it from the 500 Hz samples
        v_d = torch.cat((p_d[:, 1:] - p_d[:, :-1], p_d.new_zeros(p_d.shape[0], 1, 3)), dim=1) / init.dt
    p0 = f64(traces.p0) if traces.p0 is not None else p_d[:, 0]

    def simulate(m: Tensor | None = None, b: Tensor | None = None, k: Tensor | None = None) -> Tensor:
        _, _, force, _ = rollout(init, p0, p_d, force_d, contact_model, v_d, a_d, mass=m, damping=b,
                                 stiffness=k, limits=limits)
        return force_rmse(force, force_d)

    with torch.no_grad():
        rmse_before = float(simulate())
    params = _Params(init, np.asarray(contact_model.stiffness), bounds)
    history = _descend(params, simulate, steps, lr)
    with torch.no_grad():
        m, b, k, zeta = params()
        rmse_after = float(simulate(m, b, k)) if steps else rmse_before
    if not steps:  # nothing tuned: hand back init unchanged
        m, b, k = (torch.tensor(x, dtype=torch.float64) for x in (init.mass, init.damping, init.stiffness))
        zeta = b / (2 * torch.sqrt(m * (k + params.k_env)))
    tuned = replace(init, mass=tuple(m.tolist()), damping=tuple(b.tolist()), stiffness=tuple(k.tolist()))
    report: dict[str, object] = {
        "rmse_before": rmse_before,
        "rmse_after": rmse_after,
        "loss_history": history,
        "zeta_contact": zeta.tolist(),
        "zeta_free": (b / (2 * torch.sqrt(m * k))).tolist(),
        "omega_n": torch.sqrt((k + params.k_env) / m).tolist(),
        "init_projected": params.projected,
        "contact_stiffness": list(contact_model.stiffness),
        "steps": steps,
    }
    return tuned, report

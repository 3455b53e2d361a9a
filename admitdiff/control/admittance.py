"""Cartesian admittance controller, paper eq. 7-9, batched over environments, differentiable, pure torch.

    M_d (p_ddot - p_ddot_d) + B_d (p_dot - p_dot_d) + K_d (p - p_d) = F - F_d              (eq. 7)

FORCE SIGN (one convention, that of ``admitdiff.keys``): ``F`` is the force exerted BY the environment ON the
hand, measured at the F/T site, hand weight removed, expressed in the WORLD frame; ``F_d`` uses the same sign.
``p`` is the compliant (commanded) point, ``p_d`` the interpolated policy position, world frame, m.
At steady state ``p - p_d = (F - F_d) / K``: pressing the palm down on a table reads ``F_z > 0``, so asking for
``F_d_z = +10 N`` makes the commanded point go BELOW ``p_d`` (into the table) until the surface pushes back;
against a surface of stiffness ``k_e`` at the height of ``p_d`` the force settles at
``F_z = F_d_z k_e / (k_e + K)`` (-> 10 N for a rigid surface). A larger measured force than desired moves the
point back up.

Gains M, B, K are diagonal: (3,) per axis, or (B, 3) per environment. Units kg, N s/m, N/m.

Discrete update (semi-implicit Euler, dt = 0.002 s, eq. 8-9), in this order, per substep k:
    1. e = p - p_d,  e_dot = p_dot - p_dot_d
    2. e_ddot = M^-1 (F - F_d - B e_dot - K e)                                          (eq. 8)
    3. p_dot <- p_dot + (p_ddot_d + e_ddot) dt                                          (eq. 9, first line)
    4. safety limits on the new velocity p_dot (below), in this order
    5. p <- p + p_dot dt  (with the NEW p_dot: semi-implicit)                          (eq. 9, second line)
``p`` after step 5 is the command sent to IK for the next physics step.

Safety limits (each ``None`` disables it; each one that acts sets a per-env bool in the returned ``info``):
    deviation_clamped  NORM clamp ``|p - p_d| <= max_deviation_m`` (p_d of this step): the velocity is
                       corrected so that step 5 lands on the sphere's surface.
    speed_clamped      NORM clamp ``|p_dot| <= max_speed_m_s`` (applied after the deviation correction, so a
                       jump of p_d is followed at most at max speed: speed wins over deviation).
    force_limited      ``|F| > force_limit_n``: the command must BACK OFF along ``F_hat = F/|F|``. Its velocity
                       along ``F_hat`` is raised to at least ``r = (|F| - force_limit_n) / b_F`` m/s, with
                       ``b_F = F_hat^T B F_hat`` (N s/m, at least 1): the excess force is admitted through the
                       damper alone (capped at ``max_speed_m_s``), so the force settles at the limit instead
                       of above it. Tangential motion is kept. Merely removing the motion along ``-F_hat``
                       is not enough: where F is not normal to the surface (friction, a hinged handle) the
                       remaining "tangential" motion still presses in and the force creeps past the limit
                       (the door task reached 4x its 50 N limit that way). Applied last, so it is never
                       overridden: the back-off wins over the deviation and speed clamps.
The same limits, in the same order, act on position mode's command in the executor (its velocity
(p_d - p)/dt; ``control.admittance_numba.position_step``): one protective limit for every controller.
The limit arithmetic is branch-free clamp/multiply: differentiable, and an exact identity (zero correction,
zero gradient) where a limit does not act. On CPU the controller also reads the batch maxima of |p - p_d|,
|p_dot| and |F| once per step (one host sync) and skips the arithmetic of every limit that no env reaches,
which changes neither the result nor the gradient (tests check both paths agree bit for bit).

Speed (tools/bench_control.py, ``torch_reference``): eager torch with pre-multiplied coefficients (dt/M, dt B/M, dt K/M), 0-dim
tensor constants and row sums as matmuls is the fastest formulation measured here; torch.jit.script was
~10 % faster on the bare arithmetic but cannot beat the skip of inactive limits and is deprecated, and
torch.compile was slower per call (guard overhead on (64, 3) tensors) after a ~50 s compile.

The per-task gains and limits are in ``conf/task/<task>.yaml`` (``TaskConfig.admittance_config()``). The
single-env sim loop runs the compiled twin of this law (``control.admittance_numba``, checked against it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Callable, Mapping, NamedTuple, Optional, Sequence

import torch
from torch import Tensor

from admitdiff.geometry_np import lowpass_alpha
from admitdiff.keys import PHYSICS_DT

__all__ = [
    "AdmittanceConfig", "admittance_step", "rollout", "damping_ratio", "critical_damping", "INFO_KEYS",
    "StepCoefficients", "step_coefficients", "NonFiniteError", "feedforward_weight",
]

INFO_KEYS = ("deviation_clamped", "speed_clamped", "force_limited")

GainLike = float | Sequence[float]


def _axis3(value: GainLike, name: str) -> tuple[float, float, float]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out = (float(value),) * 3
    else:
        try:
            out = tuple(float(x) for x in value)  # type: ignore[union-attr]
        except TypeError:
            raise ValueError(f"AdmittanceConfig.{name} must be a number or 3 numbers (x, y, z), got {value!r}")
        if len(out) != 3:
            raise ValueError(f"AdmittanceConfig.{name} must be a number or 3 numbers (x, y, z), got {value!r}")
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f"AdmittanceConfig.{name} must be finite, got {list(out)}")
    return out  # type: ignore[return-value]


@dataclass
class AdmittanceConfig:
    """Gains and limits of eq. 7. Per-axis (x, y, z) world-frame gains; a scalar means the same on all axes.

    mass kg (> 0), damping N s/m (>= 0), stiffness N/m (>= 0), dt s (> 0);
    max_deviation_m m, max_speed_m_s m/s, force_limit_n N (> 0 or None = off);
    feedforward_cutoff_hz Hz (> 0, or None: the paper's exact p_dot_d): the executor passes the desired
    velocity of eq. 7 through a first-order low-pass of this cut-off, once per policy step
    (:func:`feedforward_weight`). Why: against a stiff contact the commanded point cannot move, so the force
    follows ``B_d p_dot_d + K_d p_d`` of the command; at the chunk rate (2-6 Hz) the damper's term is 10-20x the
    spring's at K_d = 100 N/m, and a policy's millimetre wobble of p_d becomes newtons (docs/results.md,
    issue 23). A constant velocity passes unchanged (no steady lag); a change of velocity is followed with the
    filter's time constant ``1 / (2 pi f_c)``, the spring correcting the position meanwhile. The law itself
    (this module and its compiled twin) is unchanged: the filter shapes the input ``v_d``.
    """

    mass: GainLike
    damping: GainLike
    stiffness: GainLike
    dt: float = PHYSICS_DT
    max_deviation_m: float | None = 0.05
    max_speed_m_s: float | None = 0.5
    force_limit_n: float | None = 60.0
    feedforward_cutoff_hz: float | None = None

    def __post_init__(self) -> None:
        self.mass = _axis3(self.mass, "mass")
        self.damping = _axis3(self.damping, "damping")
        self.stiffness = _axis3(self.stiffness, "stiffness")
        if min(self.mass) <= 0:
            raise ValueError(f"AdmittanceConfig.mass must be > 0 kg on every axis, got {list(self.mass)}")
        for name in ("damping", "stiffness"):
            if min(getattr(self, name)) < 0:
                raise ValueError(f"AdmittanceConfig.{name} must be >= 0 on every axis, got {list(getattr(self, name))}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"AdmittanceConfig.dt must be > 0 s, got {self.dt!r}")
        self.dt = float(self.dt)
        for name in ("max_deviation_m", "max_speed_m_s", "force_limit_n", "feedforward_cutoff_hz"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"AdmittanceConfig.{name} must be > 0 or None (off), got {v!r}")
            if v is not None:
                setattr(self, name, float(v))

    @classmethod
    def from_dict(cls, d: Mapping[str, object], overrides: Mapping[str, object] | None = None) -> "AdmittanceConfig":
        """Build from a plain mapping (YAML); unknown keys are an error (typos must not pass silently).
        ``overrides``: fields that replace ``d``'s (see :meth:`merged`)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"AdmittanceConfig.from_dict expects a mapping, got {type(d).__name__}")
        d = cls.merged(d, overrides)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"AdmittanceConfig: unknown keys {unknown}; known keys are {sorted(known)}")
        missing = [k for k in ("mass", "damping", "stiffness") if k not in d]
        if missing:
            raise ValueError(f"AdmittanceConfig: missing required keys {missing}")
        return cls(**dict(d))  # type: ignore[arg-type]

    @staticmethod
    def merged(d: Mapping[str, object], overrides: Mapping[str, object] | None) -> dict[str, object]:
        """``d`` (a task's YAML block) with ``overrides`` (an evaluation's ``--admittance`` fields) replacing its
        fields, as the plain mapping meta.json records; the one place the two are merged."""
        return {**d, **(overrides or {})}

    def to_dict(self) -> dict[str, object]:
        """Plain, YAML-serialisable mapping (tuples -> lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def feedforward_weight(cutoff_hz: float | None, step_s: float) -> float:
    """Weight ``alpha`` of a new segment slope in the low-passed desired velocity, updated once per segment of
    ``step_s`` seconds: ``v_ff <- v_ff + alpha (slope - v_ff)``. The step-invariant (zero-order-hold)
    discretisation of ``tau v_ff' = slope - v_ff``, ``tau = 1 / (2 pi f_c)``: ``alpha = 1 - exp(-2 pi f_c step_s)``.
    None: 1.0 (the slope itself, eq. 7's exact p_dot_d)."""
    return 1.0 if cutoff_hz is None else lowpass_alpha(float(cutoff_hz), float(step_s), zoh=True)


def critical_damping(mass: Tensor | float, stiffness: Tensor | float) -> Tensor:
    """B = 2 sqrt(M K) (N s/m): the damping at which a step response stops overshooting."""
    f64 = torch.float64
    return 2.0 * torch.sqrt(torch.as_tensor(mass, dtype=f64) * torch.as_tensor(stiffness, dtype=f64))


def damping_ratio(mass: Tensor | float, damping: Tensor | float, stiffness: Tensor | float) -> Tensor:
    """zeta = B / (2 sqrt(M K)) per axis."""
    return torch.as_tensor(damping, dtype=torch.float64) / critical_damping(mass, stiffness)


# ---- functional core -----------------------------------------------------------------------------------

def _clamp_scale(n: Tensor, limit: Tensor) -> Tensor:
    """min(1, limit / n), exactly 1.0 where n <= limit (x / x == 1 in IEEE), no division by zero; its
    gradient w.r.t. n is 0 there, so an inactive limit is transparent to autograd too."""
    return limit / torch.maximum(n, limit)


class StepCoefficients(NamedTuple):
    """Constants of the discrete eq. 7-9, pre-multiplied by dt / M so that one step is few torch ops.

    Gains (3,) or (B, 3); dt, inv_dt and the limits are 0-dim tensors (a Python float multiplied into a
    tensor costs ~1.3 us of wrapping per op, most of the 500 Hz x 64 env budget); ``limits_f`` are the same
    limits as Python floats for the cheap CPU-side "is any env near a limit" test. Built by
    :func:`step_coefficients`, differentiable w.r.t. the gains.
    """

    c_force: Tensor   # dt / M          (s/kg)
    c_damp: Tensor    # dt B / M        (-)
    c_stiff: Tensor   # dt K / M        (1/s)
    dt: Tensor        # s
    inv_dt: Tensor    # 1/s
    ones: Tensor      # (3, 1): a row sum as a matmul (cheaper than .sum(-1) for tiny tensors)
    max_deviation: Optional[Tensor]   # m
    max_speed: Optional[Tensor]       # m/s
    force_limit: Optional[Tensor]     # N
    limits_f: tuple[Optional[float], Optional[float], Optional[float]]
    damping: Tensor   # B (N s/m), (3,) or (B, 3): the force limit's back-off rate


def step_coefficients(mass: Tensor, damping: Tensor, stiffness: Tensor, dt: float,
                      max_deviation: float | None = None, max_speed: float | None = None,
                      force_limit: float | None = None) -> StepCoefficients:
    """Coefficients for :func:`admittance_step` from gain tensors (kg, N s/m, N/m; (3,) or (B, 3))."""
    kw = {"dtype": mass.dtype, "device": mass.device}
    opt = lambda x: None if x is None else torch.tensor(float(x), **kw)  # noqa: E731
    dt_t = torch.tensor(float(dt), **kw)
    c_force = dt_t / mass
    lim_f = tuple(None if x is None else float(x) for x in (max_deviation, max_speed, force_limit))
    return StepCoefficients(c_force, c_force * damping, c_force * stiffness, dt_t, 1.0 / dt_t,
                            torch.ones(3, 1, **kw), opt(max_deviation), opt(max_speed), opt(force_limit),
                            lim_f, damping)  # type: ignore[arg-type]


class NonFiniteError(ValueError):
    """A NaN/inf reached the admittance state (raised before any state is changed)."""


def _batch_max_sq(e_new: Tensor, v_new: Tensor, force: Tensor, ones: Tensor) -> list[float]:
    """max over envs of |e|^2, |v|^2, |F|^2 with ONE host read (NaN propagates through amax)."""
    x = torch.stack((e_new, v_new, force), dim=-2)  # (B, 3, 3)
    return ((x * x) @ ones).detach().amax(dim=0).view(-1).tolist()


def admittance_step(
    p: Tensor, v: Tensor, force: Tensor, force_d: Tensor, p_d: Tensor, v_d: Tensor, a_d: Optional[Tensor],
    coef: StepCoefficients, skip_inactive: bool = False, check_finite: bool = False,
) -> tuple[Tensor, Tensor, Optional[Tensor], Optional[Tensor], Optional[Tensor]]:
    """One substep of eq. 7-9 (update order and limits: module docstring). Pure function, differentiable.

    p, v (B, 3) state (m, m/s); force, force_d (B, 3) N world (FORCE SIGN); p_d (B, 3) m, v_d m/s,
    a_d m/s^2 or None (= 0, one op cheaper). Returns (p_new, v_new, deviation_clamped, speed_clamped,
    force_limited), each flag (B,) bool, or None when that limit is off or (``skip_inactive``) no env reached
    it.

    ``skip_inactive`` (CPU): read the batch maxima of |p - p_d|, |p_dot| and |F| after the unlimited update
    (one host sync: cheap on CPU, costly on GPU) and skip the arithmetic of every limit no env reaches
    (all of it in the usual, unlimited case). The result and its gradient are identical either way, since an inactive
    clamp is an exact identity with zero gradient.
    ``check_finite`` raises :class:`NonFiniteError` if the new state is not finite; every input reaches the
    new velocity through the arithmetic of eq. 8, so one reduction covers them all.
    """
    # v + dt (a_d + M^-1 (F - F_d - B (v - v_d) - K (p - p_d)))   (eq. 8 and the first line of eq. 9)
    v_new = torch.addcmul(v, coef.c_force, force - force_d)
    v_new = torch.addcmul(v_new, coef.c_damp, v_d - v)
    v_new = torch.addcmul(v_new, coef.c_stiff, p_d - p)
    if a_d is not None:
        v_new = torch.addcmul(v_new, coef.dt, a_d)
    run = (True, True, True)
    e_new: Optional[Tensor] = None
    if skip_inactive or check_finite:
        p_new = torch.addcmul(p, v_new, coef.dt)
        e_new = p_new - p_d  # the deviation the unlimited position update would produce
        mx = _batch_max_sq(e_new, v_new, force, coef.ones)
        if check_finite and not all(math.isfinite(x) for x in mx):
            raise NonFiniteError("admittance step produced a non-finite value (NaN/inf in an input)")
        if skip_inactive:
            # which limits some env reaches (a deviation correction can raise the speed: then check speed)
            reached = [lim is not None and m > lim * lim for m, lim in zip(mx, coef.limits_f)]
            if not any(reached):
                return p_new, v_new, None, None, None
            run = (reached[0], reached[0] or reached[1], reached[2])
    return _apply_limits(p, v_new, force, p_d, coef, e_new, run)


def _apply_limits(p: Tensor, v_new: Tensor, force: Tensor, p_d: Tensor, coef: StepCoefficients,
                  e_new: Optional[Tensor] = None, run: tuple[bool, bool, bool] = (True, True, True),
                  ) -> tuple[Tensor, Tensor, Optional[Tensor], Optional[Tensor], Optional[Tensor]]:
    """Step 4 of the module docstring on the unlimited new velocity, then step 5. No host syncs; ``run``
    skips limits that no env reaches (their flags are then None)."""
    dev_flag: Optional[Tensor] = None
    speed_flag: Optional[Tensor] = None
    force_flag: Optional[Tensor] = None
    lim = coef.max_deviation
    if lim is not None and run[0]:
        if e_new is None:
            e_new = torch.addcmul(p, v_new, coef.dt) - p_d  # the deviation the position update would produce
        n = torch.linalg.vector_norm(e_new, dim=-1)  # (B,)
        dev_flag = n > lim
        e_scaled = e_new * _clamp_scale(n.unsqueeze(-1), lim)
        # land on the sphere |e| = lim: v += (e_scaled - e_new) / dt, exactly 0 inside the sphere
        v_new = torch.addcmul(v_new, e_scaled - e_new, coef.inv_dt)
    lim = coef.max_speed
    if lim is not None and run[1]:
        n = torch.linalg.vector_norm(v_new, dim=-1)
        speed_flag = n > lim
        v_new = v_new * _clamp_scale(n.unsqueeze(-1), lim)
    lim = coef.force_limit
    if lim is not None and run[2]:
        fn = torch.linalg.vector_norm(force, dim=-1)  # (B,)
        force_flag = fn > lim
        f_hat = force * (force_flag / fn.clamp_min(1e-30)).unsqueeze(-1)  # unit F where limited, else 0
        along = (v_new * f_hat) @ coef.ones  # (B, 1) m/s, > 0: backing off the contact
        b_f = ((f_hat * f_hat * coef.damping) @ coef.ones).clamp_min(1.0)  # (B, 1) N s/m along F_hat
        rate = ((fn.unsqueeze(-1) - lim) / b_f).clamp_min(0.0)  # (B, 1) m/s: excess force through the damper
        if coef.max_speed is not None:
            rate = rate.clamp_max(coef.max_speed)
        # exactly 0 where not limited (f_hat = 0 there)
        v_new = torch.addcmul(v_new, torch.maximum(along, rate) - along, f_hat)
    p_new = torch.addcmul(p, v_new, coef.dt)  # eq. 9, second line, with the new velocity (semi-implicit)
    return p_new, v_new, dev_flag, speed_flag, force_flag


def rollout(
    config: AdmittanceConfig, p0: Tensor, p_d: Tensor, force_d: Tensor,
    force: Tensor | Callable[[Tensor, Tensor, int], Tensor],
    v_d: Tensor | None = None, a_d: Tensor | None = None, v0: Tensor | None = None, *,
    mass: Tensor | None = None, damping: Tensor | None = None, stiffness: Tensor | None = None,
    limits: bool = True,
) -> tuple[Tensor, Tensor, Tensor, dict[str, Tensor]]:
    """Run eq. 7-9 over a time axis T (offline: analysis, gain tuning). Differentiable end to end.

    p0 (B, 3) initial commanded point (m); p_d, force_d (B, T, 3); v_d, a_d (B, T, 3) or None (zeros).
    ``force`` is either the measured F (B, T, 3) (open loop, e.g. recorded), or a callable
    ``force(p, v, k) -> F (B, 3)`` evaluated on the current commanded point before step k (closed loop with an
    environment model, assuming the arm tracks the command). ``mass/damping/stiffness`` tensors ((3,) or
    (B, 3), may require grad) override the config's gains; dt and limits come from ``config``;
    ``limits=False`` switches the safety limits off.
    Returns p (B, T, 3) = commanded point AFTER each step, v (B, T, 3), F (B, T, 3) used, info flags (B, T).
    """
    if not isinstance(config, AdmittanceConfig):
        raise ValueError(f"config must be an AdmittanceConfig, got {type(config).__name__}")
    if p_d.dim() != 3 or p_d.shape[-1] != 3:
        raise ValueError(f"p_d must have shape (B, T, 3), got {tuple(p_d.shape)}")
    B, T, _ = p_d.shape
    kw = {"dtype": p_d.dtype, "device": p_d.device}
    checks = [("force_d", force_d), ("v_d", v_d), ("a_d", a_d)] + ([] if callable(force) else [("force", force)])
    for name, x in checks:
        if x is not None and tuple(x.shape) != (B, T, 3):
            raise ValueError(f"{name} must have shape {(B, T, 3)} like p_d, got {tuple(x.shape)}")
    if tuple(p0.shape) != (B, 3):
        raise ValueError(f"p0 must have shape {(B, 3)}, got {tuple(p0.shape)}")
    for name, x in checks + [("p_d", p_d), ("p0", p0), ("v0", v0)]:
        if x is not None and not math.isfinite(float(x.detach().sum())) and not bool(torch.isfinite(x).all()):
            raise ValueError(f"rollout input {name} contains NaN/inf")
    g = lambda t, cfg: (torch.tensor(cfg, **kw) if t is None else t.to(**kw))  # noqa: E731
    m, b, k = g(mass, config.mass), g(damping, config.damping), g(stiffness, config.stiffness)
    coef = step_coefficients(m, b, k, config.dt, *((config.max_deviation_m, config.max_speed_m_s,
                                                    config.force_limit_n) if limits else ()))
    zeros = p_d.new_zeros(B, T, 3)
    v_d = zeros if v_d is None else v_d
    p, v = p0, (p0.new_zeros(B, 3) if v0 is None else v0)
    ps, vs, fs = [], [], []
    flags: dict[str, list[Tensor]] = {key: [] for key in INFO_KEYS}
    no = torch.zeros(B, dtype=torch.bool, device=p_d.device)
    skip = p_d.device.type == "cpu"
    for i in range(T):
        f = force(p, v, i) if callable(force) else force[:, i]
        p, v, *fl = admittance_step(p, v, f, force_d[:, i], p_d[:, i], v_d[:, i],
                                    None if a_d is None else a_d[:, i], coef, skip_inactive=skip)
        ps.append(p)
        vs.append(v)
        fs.append(f)
        for key, flag in zip(INFO_KEYS, fl):
            flags[key].append(no if flag is None else flag)
    info = {key: torch.stack(val, dim=1) for key, val in flags.items()}
    return torch.stack(ps, 1), torch.stack(vs, 1), torch.stack(fs, 1), info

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
The limit arithmetic is branch-free clamp/multiply: differentiable, and an exact identity (zero correction,
zero gradient) where a limit does not act. On CPU the controller also reads the batch maxima of |p - p_d|,
|p_dot| and |F| once per step (one host sync) and skips the arithmetic of every limit that no env reaches,
which changes neither the result nor the gradient (tests check both paths agree bit for bit).

Speed (tools/bench_controller.py): eager torch with pre-multiplied coefficients (dt/M, dt B/M, dt K/M), 0-dim
tensor constants and row sums as matmuls is the fastest formulation measured here; torch.jit.script was
~10 % faster on the bare arithmetic but cannot beat the skip of inactive limits and is deprecated, and
torch.compile was slower per call (guard overhead on (64, 3) tensors) after a ~50 s compile.

Optional rotational channel (``AdmittanceConfig.rot_*``, off by default), same structure on SO(3):
    I_r (w_dot - w_dot_d) + B_r (w - w_d) + K_r e_R = tau - tau_d,   e_R = rotvec(R R_d^T) (world frame)
with the torque BY the environment ON the hand at the F/T site, world frame; R <- exp(w dt) R.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Callable, Mapping, NamedTuple, Optional, Sequence

import torch
from torch import Tensor

from admitdiff import geometry as geo
from admitdiff.keys import PHYSICS_DT, TASKS

__all__ = [
    "AdmittanceConfig", "AdmittanceController", "PAPER_GAINS", "admittance_step", "rollout",
    "damping_ratio", "critical_damping", "INFO_KEYS", "rotation_step", "StepCoefficients", "step_coefficients",
    "NonFiniteError",
]

# Paper Sec. IV-B, per task: (M_d kg, B_d N s/m, K_d N/m), same value on every axis.
PAPER_GAINS: dict[str, tuple[float, float, float]] = {
    "insertion": (3.0, 270.0, 1540.0),
    "door": (10.0, 900.0, 5000.0),
    "drawer": (6.0, 550.0, 3000.0),
    "wipe": (5.0, 300.0, 2000.0),
    "draw": (3.0, 270.0, 1540.0),
}
assert set(PAPER_GAINS) == set(TASKS), "PAPER_GAINS must cover keys.TASKS"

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
    rot_inertia kg m^2 (> 0), rot_damping N m s/rad, rot_stiffness N m/rad (>= 0): all three set -> the
    rotational channel is on; max_rot_speed_rad_s rad/s (> 0 or None).
    """

    mass: GainLike
    damping: GainLike
    stiffness: GainLike
    dt: float = PHYSICS_DT
    max_deviation_m: float | None = 0.05
    max_speed_m_s: float | None = 0.5
    force_limit_n: float | None = 60.0
    rot_inertia: GainLike | None = None
    rot_damping: GainLike | None = None
    rot_stiffness: GainLike | None = None
    max_rot_speed_rad_s: float | None = 2.0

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
        for name in ("max_deviation_m", "max_speed_m_s", "force_limit_n", "max_rot_speed_rad_s"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"AdmittanceConfig.{name} must be > 0 or None (off), got {v!r}")
            if v is not None:
                setattr(self, name, float(v))
        rot = [self.rot_inertia, self.rot_damping, self.rot_stiffness]
        if any(r is not None for r in rot) and not all(r is not None for r in rot):
            raise ValueError("AdmittanceConfig.rot_inertia, rot_damping and rot_stiffness must be all set "
                             f"(rotational channel on) or all None (off), got {rot}")
        if self.rot_enabled:
            self.rot_inertia = _axis3(self.rot_inertia, "rot_inertia")  # type: ignore[arg-type]
            self.rot_damping = _axis3(self.rot_damping, "rot_damping")  # type: ignore[arg-type]
            self.rot_stiffness = _axis3(self.rot_stiffness, "rot_stiffness")  # type: ignore[arg-type]
            if min(self.rot_inertia) <= 0:
                raise ValueError(f"AdmittanceConfig.rot_inertia must be > 0, got {list(self.rot_inertia)}")
            for name in ("rot_damping", "rot_stiffness"):
                if min(getattr(self, name)) < 0:
                    raise ValueError(f"AdmittanceConfig.{name} must be >= 0, got {list(getattr(self, name))}")

    @property
    def rot_enabled(self) -> bool:
        return self.rot_inertia is not None

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> "AdmittanceConfig":
        """Build from a plain mapping (YAML); unknown keys are an error (typos must not pass silently)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"AdmittanceConfig.from_dict expects a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"AdmittanceConfig: unknown keys {unknown}; known keys are {sorted(known)}")
        missing = [k for k in ("mass", "damping", "stiffness") if k not in d]
        if missing:
            raise ValueError(f"AdmittanceConfig: missing required keys {missing}")
        return cls(**dict(d))  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        """Plain, YAML-serialisable mapping (tuples -> lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def for_task(cls, task: str, **overrides: object) -> "AdmittanceConfig":
        """The paper's gains for ``task`` (keys.TASKS), with optional overrides of any field."""
        if task not in PAPER_GAINS:
            raise ValueError(f"unknown task {task!r}; expected one of {sorted(PAPER_GAINS)}")
        m, b, k = PAPER_GAINS[task]
        return cls(**{"mass": m, "damping": b, "stiffness": k, **overrides})  # type: ignore[arg-type]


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


# ---- stateful controller (the 500 Hz inner loop) -------------------------------------------------------

class AdmittanceController:
    """Per-env admittance state ``p`` (commanded point, m, world) and ``p_dot`` (m/s), stepped at 1/dt.

    Float64 by default: at 500 Hz a slow motion moves ``p`` by ~1e-6 m per step, which float32 (resolution
    ~6e-8 m at 1 m) would round noticeably. Gains start from ``config`` ((3,), shared by all envs) and can be
    set per env with :meth:`set_gains`. The hot path (:meth:`step`) is ~15 torch ops when no limit acts:
    constants are pre-built 0-dim tensors (a Python float costs ~1.3 us per torch op) and one host read
    serves both the limit skip and the NaN/inf check (``check_inputs``; off only if the caller validates).
    Returned tensors are fresh each step (never written later); the info flags may be a shared all-False
    tensor: treat them as read-only.
    """

    def __init__(self, config: AdmittanceConfig, batch_size: int, *, dtype: torch.dtype = torch.float64,
                 device: torch.device | str = "cpu", check_inputs: bool = True) -> None:
        if not isinstance(config, AdmittanceConfig):
            raise ValueError(f"config must be an AdmittanceConfig, got {type(config).__name__}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.config = config
        self.batch_size = batch_size
        self.check_inputs = check_inputs
        self._kw = {"dtype": dtype, "device": torch.device(device)}
        t = lambda x: None if x is None else torch.tensor(x, **self._kw)  # noqa: E731
        self._dt = t(config.dt)
        # CPU: skip the arithmetic of limits no env reaches (host syncs are cheap there, not on a GPU)
        self._skip = self._kw["device"].type == "cpu"
        self._shape = (batch_size, 3)
        self._zeros = torch.zeros(self._shape, **self._kw)
        self._false = torch.zeros(batch_size, dtype=torch.bool, device=self._kw["device"])
        self.set_gains(config.mass, config.damping, config.stiffness)
        self.p = torch.zeros(self._shape, **self._kw)
        self.v = torch.zeros(self._shape, **self._kw)
        if config.rot_enabled:
            self._rot_inv_inertia = 1.0 / t(config.rot_inertia)
            self._rot_damping = t(config.rot_damping)
            self._rot_stiffness = t(config.rot_stiffness)
            self._max_rot_speed = t(config.max_rot_speed_rad_s)
            self.q = torch.zeros(batch_size, 4, **self._kw)
            self.q[:, 0] = 1.0
            self.w = torch.zeros(self._shape, **self._kw)

    # -- configuration / state ---------------------------------------------------------------------------
    def set_gains(self, mass: Tensor | GainLike | None = None, damping: Tensor | GainLike | None = None,
                  stiffness: Tensor | GainLike | None = None) -> None:
        """Replace gains: each (3,) for all envs or (B, 3) per env; None keeps the current value."""
        for name, value in (("mass", mass), ("damping", damping), ("stiffness", stiffness)):
            if value is None:
                continue
            g = torch.as_tensor(value, **self._kw)
            if g.dim() == 0:
                g = g.expand(3)
            if tuple(g.shape) not in ((3,), self._shape):
                raise ValueError(f"{name} must have shape (3,) or {self._shape}, got {tuple(g.shape)}")
            if not bool(torch.isfinite(g).all()):
                raise ValueError(f"{name} must be finite, got {g.tolist()}")
            if name == "mass" and bool((g <= 0).any()):
                raise ValueError(f"mass must be > 0 kg, got {g.tolist()}")
            if name != "mass" and bool((g < 0).any()):
                raise ValueError(f"{name} must be >= 0, got {g.tolist()}")
            setattr(self, "_" + name, g.clone())
        cfg = self.config
        self._coef = step_coefficients(self._mass, self._damping, self._stiffness, cfg.dt, cfg.max_deviation_m,
                                       cfg.max_speed_m_s, cfg.force_limit_n)

    @property
    def gains(self) -> tuple[Tensor, Tensor, Tensor]:
        """(mass kg, damping N s/m, stiffness N/m), each (3,) or (B, 3)."""
        return self._mass, self._damping, self._stiffness

    def _check(self, x: Tensor, name: str, shape: tuple[int, ...]) -> None:
        if not isinstance(x, Tensor) or tuple(x.shape) != shape:
            got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"{name} must be a tensor of shape {shape}, got {got}")

    def reset(self, mask: Tensor | None, p0: Tensor, v0: Tensor | None = None, q0: Tensor | None = None) -> None:
        """Restart the envs in ``mask`` ((B,) bool; None = all) at ``p0`` (B, 3) m (the current EE position)
        with velocity ``v0`` (default 0) and, with the rotational channel, at orientation ``q0`` (B, 4) with
        zero angular velocity. Rows of p0 / v0 / q0 outside the mask are ignored."""
        self._check(p0, "p0", self._shape)
        if not bool(torch.isfinite(p0).all()):
            raise ValueError("p0 contains NaN/inf")
        v0 = self._zeros if v0 is None else v0
        self._check(v0, "v0", self._shape)
        if mask is None:
            mask = torch.ones(self.batch_size, dtype=torch.bool, device=self._kw["device"])
        if not isinstance(mask, Tensor) or mask.dtype != torch.bool or tuple(mask.shape) != (self.batch_size,):
            raise ValueError(f"mask must be a bool tensor of shape ({self.batch_size},)")
        m = mask.unsqueeze(-1)
        self.p = torch.where(m, p0.to(**self._kw), self.p)
        self.v = torch.where(m, v0.to(**self._kw), self.v)
        if self.config.rot_enabled:
            if q0 is None:
                raise ValueError("q0 (B, 4) is required to reset the rotational channel")
            self._check(q0, "q0", (self.batch_size, 4))
            self.q = torch.where(m, geo.quat_normalize(q0.to(**self._kw)), self.q)
            self.w = torch.where(m, self._zeros, self.w)

    # -- the 500 Hz step -----------------------------------------------------------------------------------
    def step(self, force: Tensor, p_d: Tensor, v_d: Tensor | None, a_d: Tensor | None,
             force_d: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Advance one substep. All (B, 3), world frame: measured F (N, FORCE SIGN), p_d (m), v_d (m/s) and
        a_d (m/s^2) (None = 0), F_d (N). Returns the commanded point p (B, 3) and info {INFO_KEYS: (B,) bool}.
        Raises ValueError (state unchanged) on a wrong shape or a NaN/inf anywhere in the inputs."""
        shape = self._shape
        v_d = self._zeros if v_d is None else v_d
        if self.check_inputs:
            for x, name in ((force, "force"), (p_d, "p_d"), (v_d, "v_d"), (a_d, "a_d"), (force_d, "force_d")):
                if (x is not None or name != "a_d") and (not isinstance(x, Tensor) or x.shape != shape):
                    self._check(x, name, shape)
        try:
            p, v, dev, spd, frc = admittance_step(self.p, self.v, force, force_d, p_d, v_d, a_d, self._coef,
                                                  self._skip, self.check_inputs)
        except NonFiniteError:
            self._raise_nonfinite(force=force, p_d=p_d, v_d=v_d, a_d=self._zeros if a_d is None else a_d,
                                  force_d=force_d)
        self.p, self.v = p, v
        f = self._false
        info = {
            "deviation_clamped": f if dev is None else dev,
            "speed_clamped": f if spd is None else spd,
            "force_limited": f if frc is None else frc,
        }
        return p, info

    @staticmethod
    def _raise_nonfinite(**inputs: Tensor) -> None:
        bad = [name for name, x in inputs.items() if not bool(torch.isfinite(x).all())]
        raise ValueError(f"admittance step inputs contain NaN/inf: {bad or 'none (state or gains overflowed)'}")

    def step_rotation(self, torque: Tensor, q_d: Tensor, w_d: Tensor | None = None,
                      torque_d: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Rotational admittance substep (only if the config enables it): torque (B, 3) N m BY the environment
        ON the hand, world frame; q_d (B, 4) desired orientation (w, x, y, z); w_d (B, 3) rad/s world; tau_d.
        Returns the commanded orientation q (B, 4) and info {"rot_speed_clamped": (B,) bool}.
        Semi-implicit Euler like the translation: w += (I^-1 (tau - tau_d - B_r (w - w_d) - K_r e_R)) dt,
        then q <- exp(w dt) q (world-frame angular velocity, left multiplication)."""
        if not self.config.rot_enabled:
            raise ValueError("the rotational channel is off: set AdmittanceConfig.rot_inertia/rot_damping/"
                             "rot_stiffness")
        w_d = self._zeros if w_d is None else w_d
        torque_d = self._zeros if torque_d is None else torque_d
        for x, name, shp in ((torque, "torque", self._shape), (q_d, "q_d", (self.batch_size, 4)),
                             (w_d, "w_d", self._shape), (torque_d, "torque_d", self._shape)):
            self._check(x, name, shp)
        q, w, flag = rotation_step(self.q, self.w, torque, torque_d, q_d, w_d, self._rot_inv_inertia,
                                   self._rot_damping, self._rot_stiffness, self._dt, self._max_rot_speed)
        if self.check_inputs and not math.isfinite(float(w.sum())):
            self._raise_nonfinite(torque=torque, q_d=q_d, w_d=w_d, torque_d=torque_d)
        self.q, self.w = q, w
        return q, {"rot_speed_clamped": self._false if flag is None else flag.view(-1)}


def rotation_step(q: Tensor, w: Tensor, torque: Tensor, torque_d: Tensor, q_d: Tensor, w_d: Tensor,
                  inv_inertia: Tensor, damping: Tensor, stiffness: Tensor, dt: Tensor,
                  max_speed: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
    """One substep of the rotational channel (see :meth:`AdmittanceController.step_rotation`). Differentiable.

    q, q_d (B, 4); w, w_d (B, 3) rad/s world; torque, torque_d (B, 3) N m world; gains (3,) or (B, 3).
    Returns (q_new (B, 4), w_new (B, 3), speed flag (B, 1) or None).
    """
    e_rot = geo.quat_error(q, q_d)  # (B, 3) rotvec of R R_d^T, world
    w_new = w + (torque - torque_d - damping * (w - w_d) - stiffness * e_rot) * inv_inertia * dt
    flag = None
    if max_speed is not None:
        n = torch.linalg.vector_norm(w_new, dim=-1, keepdim=True)
        flag = n > max_speed
        w_new = w_new * _clamp_scale(n, max_speed)
    q_new = geo.quat_normalize(geo.quat_mul(geo.rotvec_to_quat(w_new * dt), q))
    return q_new, w_new, flag

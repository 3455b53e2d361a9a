"""Densify a predicted action chunk (10 Hz points) to control-rate desired values (500 Hz).

Paper Sec. III-D (the text after eq. 9): position and contact force by one-dimensional linear interpolation
(``scipy.interpolate.interp1d``), rotation by spherical linear interpolation (``scipy.spatial.transform.Slerp``,
shortest arc). Fingers are interpolated linearly like the position. Everything is batched over environments
``B`` and vectorised over the query times ``M``: the env calls :func:`interpolate` ONCE per policy step with
all 50 substep times as a (B, 50) batch.

Frames / units: positions m and forces N in the world frame (force sign: ``admitdiff.keys`` FORCE SIGN),
quaternions scalar-first (w, x, y, z), fingers rad, times s.

Query times outside ``[times[0], times[-1]]`` clamp to the end points (the values are held).

Desired velocity and acceleration (``p_dot_d``, ``p_ddot_d`` of the admittance law, eq. 7)
    ``vel`` is the exact time derivative of the piecewise-linear position, i.e. the slope of the segment that
    contains the query time (constant within a segment; at a knot the slope of the segment that starts there;
    0 where the query is clamped outside the chunk). ``acc`` is the interpolant's second derivative almost
    everywhere, i.e. ZERO: the Dirac impulses at the knots are dropped.

    Why: with ``v_d`` exact inside a segment, free-space error dynamics are ``M e'' + B e' + K e = 0`` for
    ``e = p - p_d``, so the commanded point converges onto ``p_d`` with no steady lag during constant-velocity
    motion. Dropping ``v_d`` as eq. 8 literally writes would leave a lag ``B v / K`` (1.8 cm at 0.1 m/s with
    the drawer gains). Keeping the knot impulses would reproduce the corners of ``p_d`` exactly but as a
    ``dv / dt`` acceleration spike in one 2 ms substep; dropping them turns each corner into an initial
    velocity error that the (critically/over-damped) admittance rounds off, so the commanded point has a
    continuous velocity, which is gentler on IK and the arm. A spline through the points would change
    ``p_d`` itself away from the paper's interp1d and can overshoot between points.
    Measured (tests/test_admittance.py, drawer gains, 0.1 m/s): mid-segment error 1e-16 m with v_d vs 18 mm
    lag without; a 0.2 m/s reversal at a knot is rounded by 1.6 mm with at most 0.037 m/s velocity change per
    2 ms step. Since ``acc`` is zero, the compiled twin (``control.admittance_numba``) drops the acceleration term.
    ``ang_vel`` is the analogous world-frame angular velocity of the Slerp (constant within a segment).

Implementation (cost): per segment, the Slerp is precomputed as ``q(alpha) = cos(alpha theta) q_lo +
sin(alpha theta) q_perp``; per query, the linear channels are one batched matmul with hat-function weights
and the rotation one row gather, so a (64, 50) query batch is a few dozen torch ops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from admitdiff import geometry as geo
from admitdiff.keys import (
    ACTION_DIM, ACTION_FINGERS, ACTION_FORCE, ACTION_POS, ACTION_ROT6D, FINGER_DIM, FORCE_DIM, POLICY_DT,
    POS_DIM,
)

__all__ = ["Chunk", "Desired", "interpolate", "query_times"]

_QUAT_DIM = 4


def _require_finite(x: Tensor, name: str) -> None:
    """Raise if ``x`` has a NaN/inf. One full reduction + host read (cheap) first; the exact per-element test
    only runs when the sum is not finite (a finite-but-overflowing sum is then not an error)."""
    if math.isfinite(float(x.sum())):
        return
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        raise ValueError(f"{name} contains NaN/inf (first at index {torch.nonzero(bad)[0].tolist()})")


def _require_tensor(x: object, name: str) -> Tensor:
    if not isinstance(x, Tensor):
        raise ValueError(f"Chunk.{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise ValueError(f"Chunk.{name} must be floating point, got dtype {x.dtype}")
    return x


@dataclass(frozen=True)
class Chunk:
    """One predicted chunk per environment. Validated on construction (shapes, finiteness, increasing times).

    times    (B, N)      s, strictly increasing along N
    pos      (B, N, 3)   m, world, desired EE position p_d
    quat     (B, N, 4)   (w, x, y, z), world, desired EE rotation (normalised here)
    fingers  (B, N, 16)  rad, finger joint targets, keys.FINGER_JOINTS order
    force    (B, N, 3)   N, world, desired contact force F_d (keys.py FORCE SIGN)
    """

    times: Tensor
    pos: Tensor
    quat: Tensor
    fingers: Tensor
    force: Tensor

    def __post_init__(self) -> None:
        times = _require_tensor(self.times, "times")
        if times.dim() != 2 or times.shape[1] < 1:
            raise ValueError(f"Chunk.times must have shape (B, N) with N >= 1, got {tuple(times.shape)}")
        B, N = times.shape
        for name, d in (("pos", POS_DIM), ("quat", _QUAT_DIM), ("fingers", FINGER_DIM), ("force", FORCE_DIM)):
            x = _require_tensor(getattr(self, name), name)
            if tuple(x.shape) != (B, N, d):
                raise ValueError(f"Chunk.{name} must have shape (B, N, {d}) = ({B}, {N}, {d}) to match "
                                 f"Chunk.times {tuple(times.shape)}, got {tuple(x.shape)}")
            if x.dtype != times.dtype or x.device != times.device:
                raise ValueError(f"Chunk.{name} has dtype/device {x.dtype}/{x.device}, expected "
                                 f"{times.dtype}/{times.device} like Chunk.times")
        for name in ("times", "pos", "quat", "fingers", "force"):
            _require_finite(getattr(self, name), f"Chunk.{name}")
        if N > 1:
            dt = times[:, 1:] - times[:, :-1]
            if not float(dt.min()) > 0:  # also catches NaN
                b = int(torch.nonzero(~(dt > 0))[0, 0])
                raise ValueError(f"Chunk.times must be strictly increasing along N, env {b} has "
                                 f"{times[b].tolist()}")
        qn = torch.sqrt((self.quat * self.quat) @ self.quat.new_ones(4, 1))  # (B, N, 1)
        if float(qn.min()) < 1e-6:
            raise ValueError("Chunk.quat contains a (near-)zero quaternion, which is no rotation")
        object.__setattr__(self, "quat", self.quat / qn)

    @property
    def batch_size(self) -> int:
        return self.times.shape[0]

    @property
    def n_points(self) -> int:
        return self.times.shape[1]

    @classmethod
    def from_rot6d(cls, times: Tensor, pos: Tensor, rot6d: Tensor, fingers: Tensor, force: Tensor) -> "Chunk":
        """Like the constructor, with rotations given as rotation6d (B, N, 6) instead of quaternions."""
        r6 = _require_tensor(rot6d, "rot6d")
        if r6.dim() != 3 or r6.shape[-1] != 6:
            raise ValueError(f"Chunk rot6d must have shape (B, N, 6), got {tuple(r6.shape)}")
        _require_finite(r6, "Chunk rot6d")
        return cls(times, pos, geo.rotation6d_to_quat(r6), fingers, force)

    @classmethod
    def from_action(cls, action: Tensor, t0: Tensor | float = 0.0, dt: float = POLICY_DT) -> "Chunk":
        """Split a policy action chunk (B, N, 28) by the keys.py slices; point ``i`` is at ``t0 + i * dt``.

        ``t0`` is a float or a (B,) tensor of start times in s; ``dt`` the chunk spacing (0.1 s).
        """
        if not isinstance(action, Tensor) or action.dim() != 3 or action.shape[-1] != ACTION_DIM:
            shape = tuple(action.shape) if isinstance(action, Tensor) else type(action).__name__
            raise ValueError(f"action must be a tensor of shape (B, N, {ACTION_DIM}), got {shape}")
        if not action.is_floating_point():
            raise ValueError(f"action must be floating point, got dtype {action.dtype}")
        _require_finite(action, "action")
        if not (dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt}")
        B, N, _ = action.shape
        t0 = torch.as_tensor(t0, dtype=action.dtype, device=action.device)
        if t0.dim() == 0:
            t0 = t0.expand(B)
        if tuple(t0.shape) != (B,):
            raise ValueError(f"t0 must be a float or a ({B},) tensor, got shape {tuple(t0.shape)}")
        times = t0[:, None] + dt * torch.arange(N, dtype=action.dtype, device=action.device)  # (B, N)
        return cls.from_rot6d(times, action[..., ACTION_POS], action[..., ACTION_ROT6D],
                              action[..., ACTION_FINGERS], action[..., ACTION_FORCE])


@dataclass(frozen=True)
class Desired:
    """Interpolated desired values at M query times per env (world frame, SI).

    pos (B, M, 3) m; quat (B, M, 4) (w, x, y, z); fingers (B, M, 16) rad; force (B, M, 3) N (F_d);
    vel (B, M, 3) m/s and acc (B, M, 3) m/s^2 (p_dot_d, p_ddot_d; see module docstring);
    ang_vel (B, M, 3) rad/s, world frame.
    """

    pos: Tensor
    quat: Tensor
    fingers: Tensor
    force: Tensor
    vel: Tensor
    acc: Tensor
    ang_vel: Tensor

    def rot6d(self) -> Tensor:
        """(B, M, 6) rotation6d of ``quat``."""
        return geo.quat_to_rotation6d(self.quat)


def query_times(t0: Tensor | float, n: int, dt: float, batch_size: int | None = None, *,
                dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
    """Control-step times ``t0 + k * dt`` for k = 0..n-1: (B, n) if ``t0`` is (B,) or batch_size given, else (n,)."""
    if n < 1 or not (dt > 0):
        raise ValueError(f"query_times needs n >= 1 and dt > 0, got n={n}, dt={dt}")
    t0 = torch.as_tensor(t0, dtype=dtype, device=device)
    k = torch.arange(n, dtype=dtype, device=t0.device) * dt
    if t0.dim() == 0:
        return (t0 + k) if batch_size is None else (t0 + k).expand(batch_size, n).contiguous()
    return t0[:, None] + k


def _segment_table(chunk: Chunk, times: Tensor, seg: Tensor) -> Tensor:
    """(B, S, 16) per segment [t_lo | half-angle rate | q_lo | q_side | omega | position slope]: everything of
    the S = N - 1 segments that does not depend on the query time (``times``: (B, N) s; ``seg``: (B, S) s)."""
    inv_seg = (1.0 / seg).unsqueeze(-1)  # (B, S, 1)
    slope_pos = (chunk.pos[:, 1:] - chunk.pos[:, :-1]) * inv_seg  # (B, S, 3) m/s
    q = chunk.quat  # unit (normalised at construction)
    q_lo, q_hi = q[:, :-1], q[:, 1:]
    ones4 = q.new_ones(4, 1)
    # Slerp, shortest arc (as scipy Slerp on SO(3)): flip q_hi into the hemisphere of q_lo, then
    # q(alpha) = cos(alpha theta) q_lo + sin(alpha theta) q_perp with q_perp the unit quaternion orthogonal to
    # q_lo in their plane and theta = atan2(|q_hi - c q_lo|, c) in [0, pi/2] half the rotation angle.
    # Robust at theta -> 0 (q_perp's direction is then noise, but multiplied by sin(alpha theta) ~ 0).
    c = (q_lo * q_hi) @ ones4  # (B, S, 1)
    sgn = torch.sign(torch.sign(c) + 0.5)  # +1 for c >= 0
    q_hi = q_hi * sgn
    c = c * sgn
    perp = q_hi - c * q_lo
    pn = torch.sqrt(((perp * perp) @ ones4).clamp_min(torch.finfo(q.dtype).tiny))
    theta = torch.atan2(pn, c)  # (B, S, 1)
    q_side = perp / pn
    half_rate = theta * inv_seg  # rad/s of the half angle
    # world-frame angular velocity: 2 theta / seg about the world axis = vec(q_side * conj(q_lo))
    lw, lv, pw, pv = q_lo[..., :1], q_lo[..., 1:], q_side[..., :1], q_side[..., 1:]
    axis_w = lw * pv - pw * lv - geo._cross(pv, lv)
    omega = axis_w * (2.0 * half_rate)  # (B, S, 3)
    t_lo = times[:, :-1].unsqueeze(-1)
    table = torch.cat((t_lo, half_rate, q_lo, q_side, omega, slope_pos), dim=-1)  # (B, S, 16)
    return table


def _query_times(chunk: Chunk, t_query: Tensor) -> Tensor:
    """``t_query`` checked and broadcast to (B, M) on the chunk's dtype and device (s)."""
    if not isinstance(chunk, Chunk):
        raise ValueError(f"chunk must be a Chunk, got {type(chunk).__name__}")
    if not isinstance(t_query, Tensor):
        raise ValueError(f"t_query must be a torch.Tensor, got {type(t_query).__name__}")
    B = chunk.times.shape[0]
    t = t_query.to(dtype=chunk.times.dtype, device=chunk.times.device)
    if t.dim() == 1:
        t = t.unsqueeze(0).expand(B, -1)
    if t.dim() != 2 or t.shape[0] != B:
        raise ValueError(f"t_query must have shape (M,) or (B, M) with B = {B}, got {tuple(t_query.shape)}")
    _require_finite(t, "t_query")
    return t


def interpolate(chunk: Chunk, t_query: Tensor) -> Desired:
    """Desired values at ``t_query`` ((M,) shared by all envs, or (B, M)), in s on the chunk's time axis.

    Linear (as interp1d) for pos, fingers, force; shortest-arc Slerp (as scipy Slerp) for quat; clamped to
    the chunk's end points outside it. With N = 1 every value is held constant and vel = acc = 0.
    """
    t = _query_times(chunk, t_query)  # (B, M) s
    B, N = chunk.times.shape
    M = t.shape[1]
    lin = torch.cat((chunk.pos, chunk.fingers, chunk.force), dim=-1)  # (B, N, 22)
    D = lin.shape[-1]
    zeros3 = chunk.pos.new_zeros(B, M, 3)

    if N == 1:
        held = lin.expand(B, M, D).clone()  # copies, so that callers may write into the outputs
        return Desired(pos=held[..., :POS_DIM], quat=chunk.quat.expand(B, M, _QUAT_DIM).clone(),
                       fingers=held[..., POS_DIM:POS_DIM + FINGER_DIM], force=held[..., POS_DIM + FINGER_DIM:],
                       vel=zeros3, acc=zeros3.clone(), ang_vel=zeros3.clone())

    S = N - 1
    times = chunk.times.contiguous()
    seg = times[:, 1:] - times[:, :-1]  # (B, S) s, > 0 (validated)
    table = _segment_table(chunk, times, seg)  # (B, S, 16)
    C = table.shape[-1]

    # ---- per query (B, M) ---------------------------------------------------------------------------------
    t_first, t_last = times[:, :1], times[:, -1:]
    t_c = torch.clamp(t, min=t_first, max=t_last).contiguous()  # clamping = holding the end values
    inside = ((t >= t_first) & (t <= t_last)).to(lin.dtype).unsqueeze(-1)  # (B, M, 1): 0 where clamped

    # linear channels as hat-function weights W (B, M, N) and one batched matmul (cheaper than gathering the
    # 22 channels per query): w_j(t) = clamp(min(rise_j, fall_j), 0, 1), rise_j = 1 + (t - t_j) / (t_j - t_j-1),
    # fall_j = 1 - (t - t_j) / (t_j+1 - t_j); the open ends use 1/inf = 0, i.e. rise_0 = fall_N-1 = 1.
    zero = times.new_zeros(B, 1)
    inv_prev = torch.cat((zero, 1.0 / seg), dim=1).unsqueeze(1)  # (B, 1, N)
    inv_next = torch.cat((1.0 / seg, zero), dim=1).unsqueeze(1)
    d = t_c.unsqueeze(-1) - times.unsqueeze(1)  # (B, M, N) s
    w = torch.minimum(d * inv_prev, -d * inv_next).add_(1.0).clamp_(0.0, 1.0)
    val = torch.bmm(w, lin)  # (B, M, 22)

    # rotation (and the segment slopes) by segment: segment i covers [times[i], times[i+1]); right=True puts
    # a query exactly on a knot into the next segment
    idx = (torch.searchsorted(times, t_c, right=True) - 1).clamp_(0, S - 1)  # (B, M)
    rows = (idx + torch.arange(B, device=idx.device).unsqueeze(-1) * S).reshape(-1)
    g = table.reshape(B * S, C).index_select(0, rows).view(B, M, C)
    h = g[..., 1:2] * (t_c.unsqueeze(-1) - g[..., 0:1])  # half angle travelled since the segment start
    quat = geo.quat_canonicalize(g[..., 2:6] * torch.cos(h) + g[..., 6:10] * torch.sin(h))
    ang_vel = g[..., 10:13] * inside
    vel = g[..., 13:16] * inside

    return Desired(pos=val[..., :POS_DIM], quat=quat, fingers=val[..., POS_DIM:POS_DIM + FINGER_DIM],
                   force=val[..., POS_DIM + FINGER_DIM:], vel=vel, acc=zeros3, ang_vel=ang_vel)

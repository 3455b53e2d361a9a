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
    ``ang_vel`` is the analogous world-frame angular velocity of the Slerp (constant within a segment).
"""

from __future__ import annotations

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
            x = getattr(self, name)
            bad = ~torch.isfinite(x)
            if bool(bad.any()):
                where = torch.nonzero(bad)[0].tolist()
                raise ValueError(f"Chunk.{name} contains NaN/inf (first at index {where})")
        if N > 1:
            dt = times[:, 1:] - times[:, :-1]
            if bool((dt <= 0).any()):
                b = int(torch.nonzero(dt <= 0)[0, 0])
                raise ValueError(f"Chunk.times must be strictly increasing along N, env {b} has "
                                 f"{times[b].tolist()}")
        qn = torch.linalg.vector_norm(self.quat, dim=-1)
        if bool((qn < 1e-6).any()):
            raise ValueError("Chunk.quat contains a (near-)zero quaternion, which is no rotation")
        object.__setattr__(self, "quat", self.quat / qn.unsqueeze(-1))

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
        if not bool(torch.isfinite(r6).all()):
            raise ValueError("Chunk rot6d contains NaN/inf")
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
        if not bool(torch.isfinite(action).all()):
            raise ValueError("action contains NaN/inf")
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


def interpolate(chunk: Chunk, t_query: Tensor) -> Desired:
    """Desired values at ``t_query`` ((M,) shared by all envs, or (B, M)), in s on the chunk's time axis.

    Linear (as interp1d) for pos, fingers, force; shortest-arc Slerp (as scipy Slerp) for quat; clamped to
    the chunk's end points outside it. With N = 1 every value is held constant and vel = acc = 0.
    """
    if not isinstance(chunk, Chunk):
        raise ValueError(f"chunk must be a Chunk, got {type(chunk).__name__}")
    if not isinstance(t_query, Tensor):
        raise ValueError(f"t_query must be a torch.Tensor, got {type(t_query).__name__}")
    B, N = chunk.times.shape
    t = t_query.to(dtype=chunk.times.dtype, device=chunk.times.device)
    if t.dim() == 1:
        t = t.unsqueeze(0).expand(B, -1)
    if t.dim() != 2 or t.shape[0] != B:
        raise ValueError(f"t_query must have shape (M,) or (B, M) with B = {B}, got {tuple(t_query.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError("t_query contains NaN/inf")
    M = t.shape[1]
    lin = torch.cat((chunk.pos, chunk.fingers, chunk.force), dim=-1)  # (B, N, 22)
    D = lin.shape[-1]
    zeros3 = chunk.pos.new_zeros(B, M, 3)

    if N == 1:
        held = lin.expand(B, M, D).clone()  # copies, so that callers may write into the outputs
        return Desired(pos=held[..., :POS_DIM], quat=chunk.quat.expand(B, M, _QUAT_DIM).clone(),
                       fingers=held[..., POS_DIM:POS_DIM + FINGER_DIM], force=held[..., POS_DIM + FINGER_DIM:],
                       vel=zeros3, acc=zeros3.clone(), ang_vel=zeros3.clone())

    times = chunk.times.contiguous()
    # segment i covers [times[i], times[i+1]); right=True puts a query exactly on a knot into the next segment
    idx = (torch.searchsorted(times, t.contiguous(), right=True) - 1).clamp_(0, N - 2)  # (B, M)
    t_lo = times.gather(1, idx)
    seg = times.gather(1, idx + 1) - t_lo  # (B, M) > 0
    alpha_raw = (t - t_lo) / seg
    alpha = alpha_raw.clamp(0.0, 1.0).unsqueeze(-1)  # (B, M, 1); clamping = holding the end values
    inside = ((alpha_raw >= 0) & (alpha_raw <= 1)).unsqueeze(-1).to(lin.dtype)

    idx_d = idx.unsqueeze(-1)
    lo = lin.gather(1, idx_d.expand(B, M, D))
    hi = lin.gather(1, (idx_d + 1).expand(B, M, D))
    val = lo + alpha * (hi - lo)  # (B, M, 22)
    slope = (hi[..., :POS_DIM] - lo[..., :POS_DIM]) / seg.unsqueeze(-1) * inside  # (B, M, 3)

    # Slerp: per-segment relative rotation (B, N-1, 3), shortest arc because quat_to_rotvec returns |angle| <= pi
    q = chunk.quat
    delta = geo.quat_to_rotvec(geo.quat_mul(geo.quat_conjugate(q[:, :-1]), q[:, 1:]))  # body frame of q_i
    q_lo = q.gather(1, idx_d.expand(B, M, _QUAT_DIM))
    d = delta.gather(1, idx_d.expand(B, M, 3))
    quat = geo.quat_canonicalize(geo.quat_mul(q_lo, geo.rotvec_to_quat(alpha * d)))
    # world-frame angular velocity of q_lo * exp(alpha d): R(q_lo) d / seg (d is its own rotation axis)
    ang_vel = geo.quat_apply(q_lo, d) / seg.unsqueeze(-1) * inside

    return Desired(pos=val[..., :POS_DIM], quat=quat, fingers=val[..., POS_DIM:POS_DIM + FINGER_DIM],
                   force=val[..., POS_DIM + FINGER_DIM:], vel=slope, acc=zeros3, ang_vel=ang_vel)

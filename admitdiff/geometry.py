"""Batched rotation conventions in torch: rotation6d, matrices, quaternions, rotation vectors, slerp.

Every function accepts any leading batch shape ``(...)``, float32 or float64, on any device, and is
differentiable (no in-place writes into inputs, safe branches near the singular points).

Conventions (see ``admitdiff.keys``)
    Rotation matrix  ``R`` (..., 3, 3), maps body-frame vectors to world-frame vectors: ``v_w = R v_b``.
    Rotation6d       (..., 6) = ``[R[..., :, 0], R[..., :, 1]]``, the first two COLUMNS of ``R`` (Zhou et al.
                     2019). Decoded by Gram-Schmidt, so any non-degenerate 6-vector maps to a proper rotation.
    Quaternion       (..., 4) scalar-FIRST ``(w, x, y, z)`` (as MuJoCo; scipy is scalar-last, see
                     :func:`quat_wxyz_to_xyzw`). Conversions return the canonical sign ``w >= 0``; when
                     ``w == 0`` the first non-zero of ``(x, y, z)`` is made positive (scipy's rule).
    Rotation vector  (..., 3) axis * angle, rad; angle in ``[0, pi]`` for outputs.
    Composition      ``quat_mul(q_a, q_b)`` is the rotation ``R_a R_b`` (apply ``b`` first).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "rotation6d_to_matrix", "matrix_to_rotation6d",
    "matrix_to_quat", "quat_to_matrix",
    "quat_to_rotvec", "rotvec_to_quat", "rotvec_to_matrix", "matrix_to_rotvec",
    "rotation6d_to_quat", "quat_to_rotation6d",
    "quat_mul", "quat_conjugate", "quat_normalize", "quat_canonicalize", "quat_apply", "matrix_apply",
    "quat_slerp", "rotation_error", "quat_error",
    "quat_wxyz_to_xyzw", "quat_xyzw_to_wxyz",
]

# Below this squared norm, rotation vectors / quaternion vector parts use a Taylor series (the truncation
# error is O(norm^4) = 1e-16, below float64 round-off of the closed form there).
_SMALL_SQ = 1e-8


def _check(x: Tensor, trailing: tuple[int, ...], name: str) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(trailing) or tuple(x.shape[x.dim() - len(trailing):]) != trailing:
        want = ", ".join(str(d) for d in trailing)
        raise ValueError(f"{name} must have shape (..., {want}), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """Cross product over the last dim with full broadcasting of the leading dims (linalg.cross needs equal
    ranks)."""
    shape = torch.broadcast_shapes(a.shape, b.shape)
    return torch.linalg.cross(a.expand(shape), b.expand(shape), dim=-1)


def _ones_col(n: int, like: Tensor) -> Tensor:
    """(n, 1) ones (cached per dtype/device): ``x @ ones`` sums the last dim of size n. For tiny last dims
    this matmul is several times cheaper on CPU than ``x.sum(-1)``, and differentiable."""
    key = (n, like.dtype, like.device)
    t = _ONES_CACHE.get(key)
    if t is None:
        t = _ONES_CACHE[key] = torch.ones(n, 1, dtype=like.dtype, device=like.device)
    return t


_ONES_CACHE: dict[tuple[int, torch.dtype, torch.device], Tensor] = {}
_CANON_CACHE: dict[tuple[torch.dtype, torch.device], Tensor] = {}


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """Inner product over the last dim, keepdim: (..., n), (..., n) -> (..., 1)."""
    prod = a * b
    return prod @ _ones_col(prod.shape[-1], prod)


def _safe_sqrt(sq: Tensor, small: Tensor) -> Tensor:
    """sqrt that is finite (and has finite gradient) where ``small``; the caller discards those entries."""
    return torch.sqrt(torch.where(small, torch.ones_like(sq), sq))


# ---- rotation6d <-> matrix -------------------------------------------------------------------------

def rotation6d_to_matrix(r6: Tensor) -> Tensor:
    """(..., 6) rotation6d -> (..., 3, 3) proper rotation (det +1) by Gram-Schmidt (Zhou et al. 2019).

    ``a1 = r6[:3]`` gives the first column, ``a2 = r6[3:]`` is orthogonalised against it for the second,
    the third is their cross product. Degenerate inputs (``a1 ~ 0``, or ``a2`` parallel to ``a1``) have no
    defined rotation; they still return a proper rotation (a fixed perpendicular is substituted) so that a
    bad network output can never produce a reflection or NaN downstream.
    """
    _check(r6, (6,), "r6")
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    eps = torch.finfo(r6.dtype).eps
    tiny = torch.finfo(r6.dtype).tiny
    n1_sq = _dot(a1, a1)
    b1 = a1 / torch.sqrt(n1_sq.clamp_min(tiny))
    u2 = a2 - _dot(b1, a2) * b1
    n2_sq = _dot(u2, u2)
    b2 = u2 / torch.sqrt(n2_sq.clamp_min(tiny))
    degenerate = (n1_sq <= eps * eps) | (n2_sq <= (16 * eps) ** 2 * _dot(a2, a2).clamp_min(1.0))
    if bool(degenerate.any()):  # rare: only then pay for the fallback (one host sync)
        b1, b2 = _gram_schmidt_fallback(a1, b1, b2, n1_sq, degenerate, eps)
    b3 = _cross(b1, b2)
    return torch.stack((b1, b2, b3), dim=-1)  # columns


def _gram_schmidt_fallback(a1: Tensor, b1: Tensor, b2: Tensor, n1_sq: Tensor, degenerate: Tensor,
                           eps: float) -> tuple[Tensor, Tensor]:
    """Degenerate rotation6d rows: b1 := x axis if a1 ~ 0; b2 := b1 x (the basis axis least aligned with b1)."""
    ex = torch.zeros_like(a1)
    ex[..., 0] = 1.0
    b1 = torch.where(n1_sq <= eps * eps, ex, b1)
    least = torch.argmin(b1.abs(), dim=-1, keepdim=True)
    fb = _cross(b1, torch.zeros_like(b1).scatter_(-1, least, 1.0))
    fb = fb / torch.sqrt(_dot(fb, fb))
    return b1, torch.where(degenerate, fb, b2)


def matrix_to_rotation6d(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, concatenated ``[R[:, 0], R[:, 1]]``."""
    _check(R, (3, 3), "R")
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


# ---- quaternion basics -------------------------------------------------------------------------------

def quat_wxyz_to_xyzw(q: Tensor) -> Tensor:
    """Scalar-first (ours, MuJoCo) -> scalar-last (scipy)."""
    _check(q, (4,), "q")
    return torch.cat((q[..., 1:4], q[..., 0:1]), dim=-1)


def quat_xyzw_to_wxyz(q: Tensor) -> Tensor:
    """Scalar-last (scipy) -> scalar-first (ours, MuJoCo)."""
    _check(q, (4,), "q")
    return torch.cat((q[..., 3:4], q[..., 0:3]), dim=-1)


def quat_normalize(q: Tensor) -> Tensor:
    """Unit quaternion (..., 4). A zero quaternion has no rotation: the result is NaN-free but meaningless."""
    _check(q, (4,), "q")
    return q / torch.sqrt(_dot(q, q)).clamp_min(torch.finfo(q.dtype).tiny)


def quat_canonicalize(q: Tensor) -> Tensor:
    """Flip the sign so that ``w > 0``, or for ``w == 0`` the first non-zero of ``(x, y, z)`` is positive."""
    _check(q, (4,), "q")
    key = (q.dtype, q.device)
    w = _CANON_CACHE.get(key)
    if w is None:
        w = _CANON_CACHE[key] = torch.tensor([[8.0], [4.0], [2.0], [1.0]], dtype=q.dtype, device=q.device)
    # sign(q) @ (8, 4, 2, 1) has the sign of the first non-zero component (8 > 4 + 2 + 1); map {-, 0, +}
    # to {-1, +1, +1} arithmetically (a broadcast torch.where is several times slower on CPU)
    flip = torch.sign(torch.sign(torch.sign(q) @ w) + 0.5)  # (..., 1)
    return q * flip


def quat_conjugate(q: Tensor) -> Tensor:
    """(w, -x, -y, -z): the inverse rotation for a unit quaternion."""
    _check(q, (4,), "q")
    return torch.cat((q[..., 0:1], -q[..., 1:4]), dim=-1)


def quat_mul(q_a: Tensor, q_b: Tensor) -> Tensor:
    """Hamilton product ``q_a * q_b`` (rotation ``R_a R_b``), broadcasting over leading dims."""
    _check(q_a, (4,), "q_a")
    _check(q_b, (4,), "q_b")
    aw, av = q_a[..., 0:1], q_a[..., 1:4]
    bw, bv = q_b[..., 0:1], q_b[..., 1:4]
    w = aw * bw - _dot(av, bv)
    v = aw * bv + bw * av + _cross(av, bv)
    return torch.cat((w.expand(v.shape[:-1] + (1,)), v), dim=-1)


def quat_apply(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4): ``R(q) v``."""
    _check(q, (4,), "q")
    _check(v, (3,), "v")
    w, u = q[..., 0:1], q[..., 1:4]
    uv = _cross(u, v)
    return v + 2.0 * (w * uv + _cross(u, uv))


def matrix_apply(R: Tensor, v: Tensor) -> Tensor:
    """``R v`` for matrices (..., 3, 3) and vectors (..., 3), broadcasting."""
    _check(R, (3, 3), "R")
    _check(v, (3,), "v")
    return (R @ v.unsqueeze(-1)).squeeze(-1)


# ---- quaternion <-> matrix ---------------------------------------------------------------------------

def quat_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) (w, x, y, z) -> (..., 3, 3). Non-unit quaternions are normalised implicitly."""
    _check(q, (4,), "q")
    w, x, y, z = q.unbind(-1)
    two_s = 2.0 / _dot(q, q).squeeze(-1)
    R = torch.stack((
        1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
        two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
        two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
    ), dim=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def _shepperd_basis(like: Tensor) -> tuple[Tensor, Tensor]:
    """Linear map (9, 16) + offset (16,) from the row-major entries of R to K = 4 q q^T (w, x, y, z order)."""
    key = (like.dtype, like.device)
    hit = _SHEPPERD_CACHE.get(key)
    if hit is not None:
        return hit
    A = torch.zeros(9, 4, 4, dtype=torch.float64)
    c = torch.zeros(4, 4, dtype=torch.float64)
    m = {"00": 0, "01": 1, "02": 2, "10": 3, "11": 4, "12": 5, "20": 6, "21": 7, "22": 8}
    diag_signs = ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))  # 4 q_i^2 = 1 +- m00 +- m11 +- m22
    for i, sg in enumerate(diag_signs):
        c[i, i] = 1.0
        for s_, k in zip(sg, ("00", "11", "22")):
            A[m[k], i, i] = s_
    off = {(0, 1): (("21", 1), ("12", -1)), (0, 2): (("02", 1), ("20", -1)), (0, 3): (("10", 1), ("01", -1)),
           (1, 2): (("01", 1), ("10", 1)), (1, 3): (("02", 1), ("20", 1)), (2, 3): (("12", 1), ("21", 1))}
    for (i, j), terms in off.items():
        for k, s_ in terms:
            A[m[k], i, j] = A[m[k], j, i] = s_
    hit = (A.reshape(9, 16).to(**{"dtype": like.dtype, "device": like.device}),
           c.reshape(16).to(dtype=like.dtype, device=like.device))
    _SHEPPERD_CACHE[key] = hit
    return hit


_SHEPPERD_CACHE: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor]] = {}


def matrix_to_quat(R: Tensor) -> Tensor:
    """(..., 3, 3) rotation -> canonical unit quaternion (..., 4), (w, x, y, z).

    Shepperd's method, branch-free: ``K = 4 q q^T`` is linear in the entries of R (one matmul); its row with
    the largest diagonal entry (>= 1 for a rotation, since trace K = 4) is ``4 q_i q``, normalised to ``+-q``.
    Accurate at every angle including pi.
    """
    _check(R, (3, 3), "R")
    A, c = _shepperd_basis(R)
    K = (R.reshape(R.shape[:-2] + (9,)) @ A + c).view(R.shape[:-2] + (4, 4))
    # contiguous first: argmax over a strided size-4 view is ~7x slower on CPU
    best = torch.argmax(K.diagonal(dim1=-2, dim2=-1).contiguous(), dim=-1)  # (...)
    q = torch.gather(K, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    return quat_canonicalize(quat_normalize(q))


# ---- rotation vectors ----------------------------------------------------------------------------------

def quat_to_rotvec(q: Tensor) -> Tensor:
    """(..., 4) quaternion -> (..., 3) rotation vector, angle in [0, pi] (shortest representation)."""
    _check(q, (4,), "q")
    q = quat_normalize(q)
    q = q * torch.sign(torch.sign(q[..., 0:1]) + 0.5)  # w >= 0 -> angle <= pi
    w, v = q[..., 0:1], q[..., 1:4]
    n_sq = _dot(v, v)
    small = n_sq < _SMALL_SQ
    n = _safe_sqrt(n_sq, small)
    scale_big = 2.0 * torch.atan2(n, w) / n
    w_safe = torch.where(small, w, torch.ones_like(w))  # w ~ 1 in the small branch
    # angle / n = 2 atan(n / w) / n = (2 / w) (1 - n^2 / (3 w^2) + O(n^4))
    scale_small = (2.0 / w_safe) * (1.0 - n_sq / (3.0 * w_safe * w_safe))
    return v * torch.where(small, scale_small, scale_big)


def rotvec_to_quat(r: Tensor) -> Tensor:
    """(..., 3) rotation vector (rad) -> canonical unit quaternion (..., 4)."""
    _check(r, (3,), "r")
    th_sq = _dot(r, r)
    small = th_sq < _SMALL_SQ
    th = _safe_sqrt(th_sq, small)
    w = torch.cos(0.5 * th)
    # sin(th / 2) / th = 1/2 - th^2 / 48 + th^4 / 3840 - ...
    s = torch.where(small, 0.5 - th_sq / 48.0 + th_sq * th_sq / 3840.0, torch.sin(0.5 * th) / th)
    w = torch.where(small, 1.0 - th_sq / 8.0 + th_sq * th_sq / 384.0, w)
    return quat_canonicalize(torch.cat((w, r * s), dim=-1))


def rotvec_to_matrix(r: Tensor) -> Tensor:
    """(..., 3) rotation vector -> (..., 3, 3)."""
    return quat_to_matrix(rotvec_to_quat(r))


def matrix_to_rotvec(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 3) rotation vector, angle in [0, pi]."""
    return quat_to_rotvec(matrix_to_quat(R))


def rotation6d_to_quat(r6: Tensor) -> Tensor:
    """(..., 6) rotation6d -> canonical quaternion (..., 4)."""
    return matrix_to_quat(rotation6d_to_matrix(r6))


def quat_to_rotation6d(q: Tensor) -> Tensor:
    """(..., 4) quaternion -> (..., 6) rotation6d."""
    return matrix_to_rotation6d(quat_to_matrix(q))


# ---- interpolation and errors ----------------------------------------------------------------------------

def quat_slerp(q0: Tensor, q1: Tensor, t: Tensor | float) -> Tensor:
    """Spherical linear interpolation along the SHORTEST arc, ``q0 * exp(t * log(q0^-1 q1))``.

    ``q0``, ``q1`` (..., 4) and ``t`` (...) broadcast against each other; ``t = 0`` gives ``q0``, ``t = 1``
    gives ``q1`` (as a rotation). Same result as ``scipy.spatial.transform.Slerp``. Output canonical.
    """
    _check(q0, (4,), "q0")
    _check(q1, (4,), "q1")
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    q0 = quat_normalize(q0)
    delta = quat_to_rotvec(quat_mul(quat_conjugate(q0), quat_normalize(q1)))  # angle <= pi: shortest arc
    return quat_canonicalize(quat_mul(q0, rotvec_to_quat(t.unsqueeze(-1) * delta)))


def rotation_error(R_a: Tensor, R_b: Tensor) -> Tensor:
    """Rotation vector (..., 3) of ``R_a R_b^T``, world frame: the rotation that carries ``R_b`` onto ``R_a``.

    For a small error it is the world-frame angular displacement of ``R_a`` relative to ``R_b`` (what a
    rotational admittance or an IK step uses as ``e_rot = err(R, R_d)``).
    """
    _check(R_a, (3, 3), "R_a")
    _check(R_b, (3, 3), "R_b")
    return matrix_to_rotvec(R_a @ R_b.transpose(-1, -2))


def quat_error(q_a: Tensor, q_b: Tensor) -> Tensor:
    """Quaternion form of :func:`rotation_error`: rotation vector of ``q_a * q_b^-1`` (world frame)."""
    return quat_to_rotvec(quat_mul(quat_normalize(q_a), quat_conjugate(quat_normalize(q_b))))

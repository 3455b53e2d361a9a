"""admitdiff.geometry against scipy.spatial.transform.Rotation (scalar-LAST quaternions there)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from admitdiff import geometry as g

TOL = 1e-6


def _rand_rot(n: int, seed: int) -> Rotation:
    return Rotation.random(n, random_state=seed)


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def _same_rotation_quat(q_ours: torch.Tensor, q_ref_wxyz: np.ndarray) -> None:
    """Quaternions equal up to the global sign (q and -q are the same rotation)."""
    q = q_ours.detach().numpy()
    dots = np.abs(np.sum(q * q_ref_wxyz, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=TOL)


def _special_rotations() -> Rotation:
    """Angles 0, tiny, pi - tiny, exactly pi about several axes (the numerically hard cases)."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3], [-1, -1, -1]], float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = [0.0, 1e-9, 1e-5, 1e-3, np.pi / 2, np.pi - 1e-6, np.pi - 1e-9, np.pi]
    return Rotation.from_rotvec(np.concatenate([axes * a for a in angles]))


def test_matrix_quat_against_scipy_random_and_special():
    R_ref = Rotation.concatenate([_rand_rot(500, 0), _special_rotations()])
    M = _t(R_ref.as_matrix())
    q = g.matrix_to_quat(M)
    q_ref = R_ref.as_quat(canonical=True)[:, [3, 0, 1, 2]]
    # canonical sign matches except at w == 0 exactly, where both rules agree by construction
    np.testing.assert_allclose(q.numpy(), q_ref, atol=TOL)
    assert torch.all(q[:, 0] >= 0)
    np.testing.assert_allclose(g.quat_to_matrix(_t(q_ref)).numpy(), R_ref.as_matrix(), atol=TOL)


def test_rotvec_against_scipy_random_and_special():
    R_ref = Rotation.concatenate([_rand_rot(500, 1), _special_rotations()])
    rv_ref = R_ref.as_rotvec()
    q_wxyz = _t(R_ref.as_quat(canonical=True)[:, [3, 0, 1, 2]])
    rv = g.quat_to_rotvec(q_wxyz).numpy()
    # at exactly pi, r and -r are the same rotation: compare as rotations there
    np.testing.assert_allclose(Rotation.from_rotvec(rv).as_matrix(), R_ref.as_matrix(), atol=TOL)
    not_pi = np.linalg.norm(rv_ref, axis=1) < np.pi - 1e-3
    np.testing.assert_allclose(rv[not_pi], rv_ref[not_pi], atol=TOL)
    q_back = g.rotvec_to_quat(_t(rv_ref))
    _same_rotation_quat(q_back, q_wxyz.numpy())
    np.testing.assert_allclose(g.rotvec_to_matrix(_t(rv_ref)).numpy(), R_ref.as_matrix(), atol=TOL)
    np.testing.assert_allclose(g.matrix_to_rotvec(_t(R_ref.as_matrix()))[not_pi].numpy(), rv_ref[not_pi],
                               atol=TOL)


def test_rotvec_beyond_pi_and_canonical_sign():
    rv = _t([[0.0, 0.0, 1.5 * np.pi], [4.0, -3.0, 2.0]])
    q = g.rotvec_to_quat(rv)
    assert torch.all(q[:, 0] >= 0)
    np.testing.assert_allclose(g.quat_to_matrix(q).numpy(), Rotation.from_rotvec(rv.numpy()).as_matrix(),
                               atol=TOL)
    # w == 0 exactly: first non-zero of (x, y, z) positive
    q_pi = g.quat_canonicalize(_t([[0.0, 0.0, -1.0, 0.0], [0.0, -0.6, 0.8, 0.0]]))
    np.testing.assert_allclose(q_pi.numpy(), [[0, 0, 1, 0], [0, 0.6, -0.8, 0]])


def test_rotation6d_roundtrip_and_columns():
    R_ref = _rand_rot(200, 2).as_matrix()
    M = _t(R_ref)
    r6 = g.matrix_to_rotation6d(M)
    # first two COLUMNS, concatenated (keys.py convention)
    np.testing.assert_allclose(r6[:, :3].numpy(), R_ref[:, :, 0])
    np.testing.assert_allclose(r6[:, 3:].numpy(), R_ref[:, :, 1])
    np.testing.assert_allclose(g.rotation6d_to_matrix(r6).numpy(), R_ref, atol=1e-12)
    q = g.rotation6d_to_quat(r6)
    np.testing.assert_allclose(g.quat_to_rotation6d(q).numpy(), r6.numpy(), atol=TOL)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_random_6d_gives_proper_rotation(dtype):
    gen = torch.Generator().manual_seed(3)
    r6 = torch.randn(4, 250, 6, generator=gen, dtype=dtype) * 3.0
    R = g.rotation6d_to_matrix(r6)
    assert R.shape == (4, 250, 3, 3)
    eye = torch.eye(3, dtype=dtype).expand_as(R)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=tol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(4, 250, dtype=dtype), atol=tol, rtol=0)
    # Gram-Schmidt keeps the direction of the first column
    a1 = r6[..., :3] / r6[..., :3].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(R[..., :, 0], a1, atol=tol, rtol=0)


def test_degenerate_6d_still_proper():
    r6 = _t([[0, 0, 0, 0, 1, 0], [1, 0, 0, 2, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, -5]])
    R = g.rotation6d_to_matrix(r6)
    assert torch.isfinite(R).all()
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(R.transpose(-1, -2) @ R, torch.eye(3, dtype=torch.float64).expand(4, 3, 3))


def test_quat_mul_conjugate_apply_against_scipy():
    Ra, Rb = _rand_rot(300, 4), _rand_rot(300, 5)
    qa = _t(Ra.as_quat()[:, [3, 0, 1, 2]])
    qb = _t(Rb.as_quat()[:, [3, 0, 1, 2]])
    _same_rotation_quat(g.quat_mul(qa, qb), (Ra * Rb).as_quat()[:, [3, 0, 1, 2]])
    _same_rotation_quat(g.quat_conjugate(qa), Ra.inv().as_quat()[:, [3, 0, 1, 2]])
    v = np.random.default_rng(6).normal(size=(300, 3))
    np.testing.assert_allclose(g.quat_apply(qa, _t(v)).numpy(), Ra.apply(v), atol=TOL)
    np.testing.assert_allclose(g.matrix_apply(_t(Ra.as_matrix()), _t(v)).numpy(), Ra.apply(v), atol=TOL)
    # broadcasting: one quaternion, many vectors
    out = g.quat_apply(qa[0], _t(v))
    np.testing.assert_allclose(out.numpy(), Ra[0].apply(v), atol=TOL)
    np.testing.assert_allclose(g.quat_xyzw_to_wxyz(g.quat_wxyz_to_xyzw(qa)).numpy(), qa.numpy())


def test_slerp_against_scipy_and_shortest_arc():
    rng = np.random.default_rng(7)
    R0, R1 = _rand_rot(200, 8), _rand_rot(200, 9)
    t = rng.uniform(0, 1, size=200)
    ref = np.stack([Slerp([0.0, 1.0], Rotation.concatenate([R0[i], R1[i]]))(t[i]).as_quat() for i in range(200)])
    q0 = _t(R0.as_quat()[:, [3, 0, 1, 2]])
    q1 = _t(R1.as_quat()[:, [3, 0, 1, 2]])
    _same_rotation_quat(g.quat_slerp(q0, q1, _t(t)), ref[:, [3, 0, 1, 2]])
    # the sign of q1 must not matter (shortest arc on SO(3))
    _same_rotation_quat(g.quat_slerp(q0, -q1, _t(t)), ref[:, [3, 0, 1, 2]])
    # ends
    _same_rotation_quat(g.quat_slerp(q0, q1, 0.0), q0.numpy())
    _same_rotation_quat(g.quat_slerp(q0, q1, 1.0), q1.numpy())
    # angle travelled is t * (angle between), at most pi
    ang01 = (R0.inv() * R1).magnitude()
    ang0t = g.quat_to_rotvec(g.quat_mul(g.quat_conjugate(q0), g.quat_slerp(q0, q1, _t(t)))).norm(dim=-1)
    np.testing.assert_allclose(ang0t.numpy(), t * ang01, atol=TOL)


def test_slerp_identical_and_antipodal_quaternions():
    q = _t(_rand_rot(5, 10).as_quat()[:, [3, 0, 1, 2]])
    out = g.quat_slerp(q, q, 0.3)
    _same_rotation_quat(out, q.numpy())
    out = g.quat_slerp(q, -q, 0.7)  # same rotation, opposite sign: no motion
    _same_rotation_quat(out, q.numpy())
    assert torch.isfinite(out).all()


def test_rotation_error_against_scipy():
    Ra, Rb = _rand_rot(300, 11), _rand_rot(300, 12)
    ref = (Ra * Rb.inv()).as_rotvec()
    err = g.rotation_error(_t(Ra.as_matrix()), _t(Rb.as_matrix()))
    np.testing.assert_allclose(err.numpy(), ref, atol=TOL)
    qerr = g.quat_error(_t(Ra.as_quat()[:, [3, 0, 1, 2]]), _t(Rb.as_quat()[:, [3, 0, 1, 2]]))
    np.testing.assert_allclose(qerr.numpy(), ref, atol=TOL)
    zero = g.rotation_error(_t(Ra.as_matrix()), _t(Ra.as_matrix()))
    np.testing.assert_allclose(zero.numpy(), 0.0, atol=1e-9)


def test_leading_batch_dims_and_float32():
    R = torch.as_tensor(_rand_rot(24, 13).as_matrix(), dtype=torch.float32).reshape(2, 3, 4, 3, 3)
    q = g.matrix_to_quat(R)
    assert q.shape == (2, 3, 4, 4) and q.dtype == torch.float32
    torch.testing.assert_close(g.quat_to_matrix(q), R, atol=1e-5, rtol=0)
    rv = g.quat_to_rotvec(q)
    torch.testing.assert_close(g.rotvec_to_matrix(rv), R, atol=1e-5, rtol=0)


def test_gradients_finite_at_singular_points():
    rv = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    g.rotvec_to_quat(rv).sum().backward()
    assert torch.isfinite(rv.grad).all()
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    g.quat_to_rotvec(q).sum().backward()
    assert torch.isfinite(q.grad).all()
    R = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1).requires_grad_(True)
    g.rotation_error(R, torch.eye(3, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(R.grad).all()


def test_gradcheck_rotvec_quat_and_6d():
    gen = torch.Generator().manual_seed(14)
    rv = (torch.randn(5, 3, generator=gen, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(g.rotvec_to_quat, (rv,))
    rv_small = (1e-5 * torch.randn(5, 3, generator=gen, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(g.rotvec_to_quat, (rv_small,), eps=1e-8)
    r6 = torch.randn(5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(g.rotation6d_to_matrix, (r6,))


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"r6 must have shape \(\.\.\., 6\)"):
        g.rotation6d_to_matrix(torch.zeros(4, 5))
    with pytest.raises(ValueError, match=r"R must have shape \(\.\.\., 3, 3\)"):
        g.matrix_to_quat(torch.zeros(3, 4))
    with pytest.raises(ValueError, match="floating-point"):
        g.quat_to_matrix(torch.zeros(2, 4, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        g.quat_to_rotvec(np.zeros((2, 4)))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    r6 = torch.randn(3, 100, 6, generator=torch.Generator().manual_seed(15), dtype=torch.float64)
    for fn in (lambda x: g.rotation6d_to_quat(x), lambda x: g.quat_to_rotvec(g.rotation6d_to_quat(x)),
               lambda x: g.quat_slerp(g.rotation6d_to_quat(x[0]), g.rotation6d_to_quat(x[1]), 0.3)):
        torch.testing.assert_close(fn(r6.cuda()).cpu(), fn(r6), atol=1e-12, rtol=0)

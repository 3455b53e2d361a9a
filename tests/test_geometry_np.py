"""admitdiff.geometry_np against scipy.spatial.transform (scalar-LAST quaternions there) and against the torch
admitdiff.geometry it twins, on random and numerically hard rotations; its low-pass factor against the
backward-Euler discretisation of the RC filter from scipy.signal."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
import torch
from scipy.signal import cont2discrete
from scipy.spatial.transform import Rotation, Slerp

from admitdiff import geometry as g
from admitdiff import geometry_np as gn

TOL = 1e-9     # against scipy (a different algorithm: round-off only)
TWIN = 1e-12   # against the torch twin (the same formulas, in another summation order)


def _wxyz(R: Rotation) -> np.ndarray:
    return R.as_quat()[..., [3, 0, 1, 2]]


def _rotations(n: int, seed: int) -> Rotation:
    """``n`` random rotations then the hard cases: angles 0, tiny, near and exactly pi about several axes."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3], [-1, -1, -1]], float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = [0.0, 1e-9, 1e-5, 1e-3, np.pi / 2, np.pi - 1e-6, np.pi - 1e-9, np.pi]
    special = Rotation.from_rotvec(np.concatenate([axes * a for a in angles]))
    return Rotation.concatenate([Rotation.random(n, random_state=seed), special])


def _same_rotation(q: np.ndarray, q_ref: np.ndarray, tol: float = TOL) -> None:
    """Unit quaternions equal up to the global sign (q and -q are the same rotation)."""
    assert abs(abs(float(np.dot(q, q_ref))) - 1.0) < tol, (q, q_ref)


def _canonical(q: np.ndarray) -> bool:
    nz = q[np.abs(q) > 0]
    return nz.size == 0 or nz[0] > 0


def test_quat_mul_conjugate_and_canonical_sign_against_scipy():
    Ra, Rb = _rotations(200, 1), _rotations(200, 2)[::-1]
    for qa, qb, ref in zip(_wxyz(Ra), _wxyz(Rb), _wxyz(Ra * Rb)):
        _same_rotation(gn.quat_mul(qa, qb), ref)
    for q, ref in zip(_wxyz(Ra), _wxyz(Ra.inv())):
        _same_rotation(gn.quat_conjugate(q), ref)
        for s in (1.0, -1.0, 3.0):
            c = gn.quat_canonicalize(s * q)
            assert _canonical(c) and np.allclose(np.abs(c), np.abs(s * q))
        np.testing.assert_allclose(gn.quat_normalize(3.0 * q), q, atol=1e-15)
    np.testing.assert_array_equal(gn.quat_canonicalize(np.array([0.0, 0.0, -1.0, 0.0])), [0.0, 0.0, 1.0, 0.0])


def test_matrix_quat_rotvec_conversions_against_scipy():
    R = _rotations(300, 3)
    for q_ref, M, rv in zip(_wxyz(R), R.as_matrix(), R.as_rotvec()):
        np.testing.assert_allclose(gn.quat_to_matrix(q_ref), M, atol=TOL)
        q = gn.matrix_to_quat(M)
        _same_rotation(q, q_ref)
        assert _canonical(q)
        _same_rotation(gn.rotvec_to_quat(rv), q_ref)
        # scipy's angle is in [0, pi]; at exactly pi both +-axis are the rotation
        got = gn.quat_to_rotvec(q_ref)
        assert np.allclose(got, rv, atol=TOL) or (np.isclose(np.linalg.norm(rv), np.pi) and
                                                  np.allclose(got, -rv, atol=TOL))


def test_rotation6d_is_the_first_two_columns_and_decodes_to_a_proper_rotation():
    R = _rotations(200, 4)
    for q, M in zip(_wxyz(R), R.as_matrix()):
        r6 = gn.quat_to_rotation6d(q)
        np.testing.assert_allclose(r6, np.concatenate([M[:, 0], M[:, 1]]), atol=TOL)
        np.testing.assert_array_equal(gn.matrix_to_rotation6d(M), np.concatenate([M[:, 0], M[:, 1]]))
        np.testing.assert_allclose(gn.rotation6d_to_matrix(r6), M, atol=TOL)
        _same_rotation(gn.rotation6d_to_quat(r6), q)
    for r6 in np.random.default_rng(5).normal(size=(100, 6)) * 3.0:    # not orthonormal: Gram-Schmidt
        M = gn.rotation6d_to_matrix(r6)
        np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-12)
        assert np.linalg.det(M) == pytest.approx(1.0)
        np.testing.assert_allclose(M[:, 0], r6[:3] / np.linalg.norm(r6[:3]), atol=1e-12)


def test_slerp_against_scipy_shortest_arc():
    R0, R1 = _rotations(150, 6), _rotations(150, 7)[::-1]
    t = np.random.default_rng(8).uniform(0.0, 1.0, size=len(R0))
    for i in range(len(R0)):
        pair = Rotation.concatenate([R0[i], R1[i]])
        if (R0[i].inv() * R1[i]).magnitude() > np.pi - 1e-6:
            continue       # half a turn apart: two shortest arcs, scipy and we may take either
        ref = _wxyz(Slerp([0.0, 1.0], pair)(t[i]))
        q0, q1 = _wxyz(R0[i]), _wxyz(R1[i])
        _same_rotation(gn.quat_slerp(q0, q1, t[i]), ref)
        _same_rotation(gn.quat_slerp(q0, -q1, t[i]), ref)      # q1's sign must not matter
        _same_rotation(gn.quat_slerp(q0, q1, 0.0), q0)
        _same_rotation(gn.quat_slerp(q0, q1, 1.0), q1)


def test_rotation_error_is_the_rotvec_of_ra_rb_transposed():
    Ra, Rb = _rotations(200, 9), _rotations(200, 10)[::-1]
    ref = (Ra * Rb.inv()).as_rotvec()
    for Ma, Mb, qa, qb, r in zip(Ra.as_matrix(), Rb.as_matrix(), _wxyz(Ra), _wxyz(Rb), ref):
        if np.linalg.norm(r) > np.pi - 1e-6:
            continue       # at pi the sign of the axis is arbitrary
        np.testing.assert_allclose(gn.rotation_error(Ma, Mb), r, atol=TOL)
        np.testing.assert_allclose(gn.quat_error(qa, qb), r, atol=TOL)


def test_yaw_helpers_against_scipy():
    for a in np.linspace(-3.0, 3.0, 13):
        ref = Rotation.from_euler("z", a)
        _same_rotation(gn.yaw_quat(a), _wxyz(ref))
        np.testing.assert_allclose(gn.rot_z(a), ref.as_matrix(), atol=TOL)
        M = (ref * Rotation.from_euler("x", 0.2)).as_matrix()    # a roll about the body x keeps the heading
        assert gn.yaw_of(M) == pytest.approx(a, abs=TOL)
        assert gn.wrap_pi(a + 2 * np.pi) == pytest.approx(a, abs=1e-12)
    assert gn.wrap_pi(np.pi) == pytest.approx(-np.pi)


def test_agrees_with_the_torch_geometry():
    """Same formulas, so the same numbers to round-off; the demonstrators switched from one to the other."""
    R = _rotations(200, 11)
    Rb = _rotations(200, 12)[::-1]
    t = np.random.default_rng(13).uniform(0.0, 1.0, size=len(R))
    r6s = np.random.default_rng(14).normal(size=(len(R), 6))
    r6s[:4] = [[0, 0, 0, 0, 1, 0], [1, 0, 0, 2, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, -5]]  # degenerate
    T = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float64)   # noqa: E731
    for i, (q, qb, M, Mb, rv) in enumerate(zip(_wxyz(R), _wxyz(Rb), R.as_matrix(), Rb.as_matrix(), R.as_rotvec())):
        pairs = [
            (gn.quat_mul(q, qb), g.quat_mul(T(q), T(qb))),
            (gn.quat_conjugate(q), g.quat_conjugate(T(q))),
            (gn.quat_canonicalize(-q), g.quat_canonicalize(T(-q))),
            (gn.quat_to_matrix(q), g.quat_to_matrix(T(q))),
            (gn.matrix_to_quat(M), g.matrix_to_quat(T(M))),
            (gn.quat_to_rotvec(q), g.quat_to_rotvec(T(q))),
            (gn.rotvec_to_quat(rv), g.rotvec_to_quat(T(rv))),
            (gn.quat_to_rotation6d(q), g.quat_to_rotation6d(T(q))),
            (gn.rotation6d_to_matrix(r6s[i]), g.rotation6d_to_matrix(T(r6s[i]))),
            (gn.rotation6d_to_quat(r6s[i]), g.rotation6d_to_quat(T(r6s[i]))),
            (gn.quat_slerp(q, qb, t[i]), g.quat_slerp(T(q), T(qb), float(t[i]))),
            (gn.rotation_error(M, Mb), g.rotation_error(T(M), T(Mb))),
            (gn.quat_error(q, qb), g.quat_error(T(q), T(qb))),
        ]
        for k, (ours, theirs) in enumerate(pairs):
            np.testing.assert_allclose(ours, theirs.numpy(), atol=TWIN, rtol=0, err_msg=f"rotation {i}, pair {k}")


def test_compiles_under_numba():
    """Plain float64 arithmetic: a per-physics-step kernel can call these inside ``njit`` code."""
    R = _rotations(20, 15)
    for name, args in [("quat_mul", 2), ("quat_slerp", 3), ("quat_error", 2), ("quat_to_rotation6d", 1),
                       ("rotation6d_to_quat", 1), ("rotation_error", 2), ("yaw_of", 1)]:
        f, jf = getattr(gn, name), numba.njit(getattr(gn, name))
        for i in range(len(R)):
            q, qb = _wxyz(R[i]), _wxyz(R[-1 - i])
            inputs = {"quat_mul": (q, qb), "quat_slerp": (q, qb, 0.3), "quat_error": (q, qb),
                      "quat_to_rotation6d": (q,), "rotation6d_to_quat": (gn.quat_to_rotation6d(q),),
                      "rotation_error": (R[i].as_matrix(), R[-1 - i].as_matrix()),
                      "yaw_of": (R[i].as_matrix(),)}[name]
            assert len(inputs) == args
            np.testing.assert_allclose(jf(*inputs), f(*inputs), atol=1e-14, rtol=0, err_msg=name)


def test_lowpass_alpha_is_the_backward_euler_rc_filter():
    """``y += a (x - y)`` with ``a`` = lowpass_alpha is the backward-Euler discretisation of 1 / (tau s + 1)."""
    for fc, dt in [(20.0, 0.002), (10.0, 0.002), (2.0, 0.1), (500.0, 0.002)]:
        tau = 1.0 / (2.0 * math.pi * fc)
        num, den, _ = cont2discrete(([1.0], [tau, 1.0]), dt, method="backward_diff")
        num, den = np.ravel(num) / den[0], np.ravel(den) / den[0]
        # H(z) = b0 / (1 + a1 z^-1) (b1 is round-off): y_n = -a1 y_{n-1} + b0 x_n, i.e. a = b0 = 1 + a1
        assert abs(num[1]) < 1e-12 and len(den) == 2
        a = gn.lowpass_alpha(fc, dt)
        assert a == pytest.approx(num[0], rel=1e-12)
        assert 1.0 - a == pytest.approx(-den[1], rel=1e-12)
        assert 0.0 < a < 1.0 - math.exp(-dt / tau) < 1.0     # the Euler factor is below the exact one
    for bad in [(0.0, 0.002), (20.0, -1.0), (float("nan"), 0.002), (20.0, float("inf"))]:
        with pytest.raises(ValueError, match="positive finite"):
            gn.lowpass_alpha(*bad)

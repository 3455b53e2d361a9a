"""The compiled single-env admittance step agrees with the torch reference, limits active or not."""

import numpy as np
import pytest
import torch

from admitdiff.control import admittance_numba as anb
from admitdiff.control.admittance import admittance_step, step_coefficients


@pytest.mark.parametrize("limited", [False, True])
def test_matches_torch_reference(limited):
    rng = np.random.default_rng(0 if limited else 1)
    M, B, K, dt = np.array([6.0, 3.0, 10.0]), np.array([550.0, 270.0, 900.0]), np.array([3000.0, 1540.0, 5000.0]), 0.002
    lim = (0.004, 0.05, 15.0) if limited else (None, None, None)
    coef = step_coefficients(torch.tensor(M), torch.tensor(B), torch.tensor(K), dt, *lim)
    cf, cd, cs = anb.coefficients(M, B, K, dt)
    L = anb.limits(*lim)
    p, v = rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)
    pt, vt = torch.tensor(p).view(1, 3), torch.tensor(v).view(1, 3)
    flags = np.zeros(3, np.int64)
    hits = np.zeros(3)
    for _ in range(400):
        F, Fd = rng.normal(0, 12, 3), rng.normal(0, 5, 3)
        pd, vd, ad = rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3), rng.normal(0, 0.5, 3)
        T = lambda x: torch.tensor(x).view(1, 3)  # noqa: E731
        pt, vt, dev, spd, frc = admittance_step(pt, vt, T(F), T(Fd), T(pd), T(vd), T(ad), coef)
        for i, f in enumerate((dev, spd, frc)):
            hits[i] += 0 if f is None else int(f[0])
        assert anb.step(p, v, F, Fd, pd, vd, ad, cf, cd, cs, dt, L, flags)
        np.testing.assert_allclose(p, pt[0].numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, vt[0].numpy(), rtol=0, atol=1e-10)
    np.testing.assert_array_equal(flags, hits)
    if limited:
        assert (flags > 0).all()  # every limit acted at some point in this sequence
    else:
        assert (flags == 0).all()


def test_non_finite_is_reported():
    cf, cd, cs = anb.coefficients([6.0] * 3, [550.0] * 3, [3000.0] * 3, 0.002)
    p, v = np.zeros(3), np.zeros(3)
    ok = anb.step(p, v, np.array([np.nan, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), cf, cd, cs,
                  0.002, anb.limits(None, None, None), np.zeros(3, np.int64))
    assert not ok


@pytest.mark.parametrize("case", ["ordinary", "opposite_hemisphere", "degenerate"])
def test_segment_interpolation_matches_torch_reference(case):
    """The compiled two-knot interpolation (the executor's) against control.interpolate (the reference)."""
    from admitdiff import keys
    from admitdiff.control.interpolate import Chunk, interpolate

    rng = np.random.default_rng(7)
    a, b = rng.normal(0, 0.3, keys.ACTION_DIM), rng.normal(0, 0.3, keys.ACTION_DIM)
    if case == "opposite_hemisphere":  # a rotation of ~170 deg between the knots: the short arc
        a[keys.ACTION_ROT6D] = [1, 0, 0, 0, 1, 0]
        b[keys.ACTION_ROT6D] = [np.cos(2.97), np.sin(2.97), 0, -np.sin(2.97), np.cos(2.97), 0]
    if case == "degenerate":  # zero first column, parallel columns: the fallback rotation
        a[keys.ACTION_ROT6D] = [0, 0, 0, 0, 1, 0]
        b[keys.ACTION_ROT6D] = [0, 0, 2.0, 0, 0, 1.0]
    n, dt = keys.SUBSTEPS, keys.PHYSICS_DT
    t = np.arange(1, n + 1) * dt
    ref = interpolate(Chunk.from_action(torch.tensor(np.stack([a, b]))[None], 0.0, n * dt), torch.tensor(t))
    sl = [np.array([s.start, s.stop]) for s in (keys.ACTION_POS, keys.ACTION_ROT6D, keys.ACTION_FINGERS,
                                                 keys.ACTION_FORCE)]
    pos, vel, quat, fing, force = np.empty((n, 3)), np.empty(3), np.empty((n, 4)), np.empty((n, 16)), np.empty((n, 3))
    anb.segment(a, b, t, n * dt, *sl, pos, vel, quat, fing, force)
    for mine, theirs in ((pos, ref.pos), (quat, ref.quat), (fing, ref.fingers), (force, ref.force)):
        np.testing.assert_allclose(mine, theirs[0].numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.broadcast_to(vel, (n, 3)), ref.vel[0].numpy(), rtol=0, atol=1e-12)
    # and against the definition: the end of the segment is the new point (position; rotation up to sign)
    np.testing.assert_allclose(pos[-1], b[keys.ACTION_POS], atol=1e-12)

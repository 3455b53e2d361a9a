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

"""Raw-pose conversion (rotation vector -> rotation6d) and the first-order low-pass of the force label."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from admitdiff.data.convert import lowpass, lowpass_alpha, pose_rotvec_to_pos_rot6d, rotvec_to_rot6d


def test_rotvec_to_rot6d_matches_scipy_columns():
    rng = np.random.default_rng(0)
    rotvec = rng.normal(size=(50, 3)) * 1.5
    rotvec[0] = 0.0                                          # identity
    rotvec[1] = [math.pi, 0.0, 0.0]                          # half turn
    R = Rotation.from_rotvec(rotvec).as_matrix()             # (T, 3, 3)
    expected = np.concatenate([R[:, :, 0], R[:, :, 1]], axis=-1)   # first two COLUMNS
    got = rotvec_to_rot6d(torch.tensor(rotvec))
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)
    pose = torch.tensor(np.concatenate([rng.normal(size=(50, 3)), rotvec], axis=-1))
    pos, r6 = pose_rotvec_to_pos_rot6d(pose)
    assert torch.equal(pos, pose[:, :3])
    np.testing.assert_allclose(r6.numpy(), expected, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        pose_rotvec_to_pos_rot6d(torch.zeros(4, 7))


def test_lowpass_matches_scipy_lfilter():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 3)) + np.array([0.0, 5.0, -2.0])
    a = lowpass_alpha(cutoff_hz=2.0, rate_hz=10.0)
    rc, dt = 1 / (2 * math.pi * 2.0), 0.1
    assert a == pytest.approx(dt / (rc + dt))
    b_coef, a_coef = [a], [1.0, a - 1.0]                     # y_t = (1 - a) y_{t-1} + a x_t
    zi = (1.0 - a) * x[0]                                    # steady state at x_0: y_0 = x_0
    expected = np.stack([lfilter(b_coef, a_coef, x[:, d], zi=[zi[d]])[0] for d in range(3)], axis=1)
    got = lowpass(torch.tensor(x), cutoff_hz=2.0, rate_hz=10.0)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
    assert lowpass(torch.tensor(x, dtype=torch.float32), alpha=a).dtype == torch.float32


def test_lowpass_step_response_and_gain_at_cutoff():
    a = 0.3
    x = torch.ones(30, 1)
    x[0] = 0.0
    y = lowpass(x, alpha=a)
    t = torch.arange(30, dtype=torch.float64)
    torch.testing.assert_close(y[:, 0].double(), 1.0 - (1.0 - a) ** t)   # closed form of the RC step response
    # A sine at the cutoff is attenuated to ~1/sqrt(2) (continuous RC filter) when f_c << rate.
    rate, fc = 500.0, 5.0
    time = torch.arange(0, 4.0, 1 / rate, dtype=torch.float64)
    y = lowpass(torch.sin(2 * math.pi * fc * time)[:, None], cutoff_hz=fc, rate_hz=rate)
    amplitude = y[len(time) // 2:].abs().max().item()          # after the transient
    assert amplitude == pytest.approx(1 / math.sqrt(2), rel=0.02)


def test_lowpass_rejects_bad_input():
    with pytest.raises(ValueError, match="not both"):
        lowpass(torch.zeros(3, 1), alpha=0.5, cutoff_hz=1.0, rate_hz=10.0)
    with pytest.raises(ValueError, match=r"alpha must be in \(0, 1\]"):
        lowpass(torch.zeros(3, 1), alpha=1.5)
    with pytest.raises(ValueError, match="cutoff_hz must be a positive"):
        lowpass(torch.zeros(3, 1), cutoff_hz=-1.0, rate_hz=10.0)
    with pytest.raises(ValueError, match="NaN"):
        lowpass(torch.tensor([[0.0], [float("nan")]]), alpha=0.5)

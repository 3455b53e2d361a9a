"""Evaluation metrics on hand-made traces with known answers."""

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from admitdiff.evaluation.metrics import (contact_force_stats, contact_mask, episode_metrics, rms_jerk,
                                          tracking_rmse, wilson_interval)


def test_contact_only_statistics():
    f = np.zeros((100, 3))
    f[40:60, 2] = 4.0          # 20 samples at 4 N
    f[60:80, 0] = -3.0         # 20 samples at 3 N (magnitude)
    f[:40, 1] = 0.5            # below the 1 N contact threshold: free space
    s = contact_force_stats(f)
    assert s["contact_fraction"] == pytest.approx(0.4)
    assert s["force_mean_n"] == pytest.approx(3.5)
    assert s["force_std_n"] == pytest.approx(0.5)
    assert s["force_peak_n"] == pytest.approx(4.0)
    assert math.isnan(contact_force_stats(np.zeros((5, 3)))["force_mean_n"])


def test_tracking_rmse_known_errors():
    fd = np.tile([0.0, 0.0, 10.0], (4, 1))
    f = fd + np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 2.0, 0], [0, -2.0, 0]])
    r = tracking_rmse(f, fd)
    assert r["rmse_x_n"] == pytest.approx(math.sqrt(0.5))
    assert r["rmse_y_n"] == pytest.approx(math.sqrt(2.0))
    assert r["rmse_z_n"] == 0.0
    assert r["rmse_n"] == pytest.approx(math.sqrt((1 + 1 + 4 + 4) / 4))
    assert tracking_rmse(f, fd, mask=[True, False, False, False])["rmse_n"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        tracking_rmse(f, fd[:3])


def test_jerk_of_a_cubic_is_its_constant_third_derivative():
    dt = 0.002
    t = np.arange(200) * dt
    pos = np.stack([t ** 3, np.zeros_like(t), 2 * t], axis=1)  # x''' = 6
    assert rms_jerk(pos, dt) == pytest.approx(6.0, rel=1e-6)
    assert rms_jerk(np.stack([t, t, t], 1), dt) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("k,n", [(0, 20), (10, 20), (19, 20), (20, 20), (3, 7)])
def test_wilson_matches_scipy(k, n):
    lo, hi = wilson_interval(k, n)
    ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
    assert lo == pytest.approx(ci.low, abs=1e-9) and hi == pytest.approx(ci.high, abs=1e-9)
    assert lo <= k / n <= hi


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="NaN"):
        contact_mask(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 3)


def test_episode_metrics_modes():
    dt = 0.002
    f = np.zeros((50, 3)); f[10:, 2] = 5.0
    fd = np.zeros((50, 3)); fd[10:, 2] = 6.0
    pos = np.zeros((50, 3))
    m = episode_metrics(success=True, duration_s=1.0, force=f, force_desired=fd, pos=pos, dt=dt,
                        latencies_s=[0.001, 0.003, 0.002])
    assert m.tracking_rmse_n == pytest.approx(1.0) and m.latency_ms_p50 == pytest.approx(2.0)
    mp = episode_metrics(success=False, duration_s=1.0, force=f, force_desired=fd, pos=pos, dt=dt, mode="position")
    assert math.isnan(mp.tracking_rmse_n) and mp.force_mean_n == pytest.approx(5.0)

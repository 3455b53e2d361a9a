"""Evaluation metrics on hand-made traces with known answers."""

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from admitdiff import keys
from admitdiff.evaluation.metrics import (command_jitter, contact_force_stats, contact_mask, episode_metrics,
                                          rms_jerk, tracking_rmse, wilson_interval)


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


# ---- issue 23: steady pull, chatter, force-limit hits, hand-over steps --------------------------------------
from admitdiff.evaluation.metrics import (chatter_power, handover_steps, high_frequency_power, limit_hits,  # noqa: E402
                                          runs, steady_mask)

DT = 0.002


def test_high_frequency_power_of_sinusoids_is_half_the_squared_amplitude():
    """A 25 Hz component of amplitude 2 N (power 2^2 / 2 = 2 N^2) under a 1 Hz 5 N swing and a ramp: only the
    25 Hz part lies above 5 Hz. On three axes with 25 / 40 / 60 Hz of amplitudes 2 / 1 / 0.5 N: 2 + 0.5 + 0.125."""
    t = np.arange(2000) * DT                                    # 4 s
    low = 5.0 * np.sin(2 * np.pi * 1.0 * t) + 3.0 * t           # below the cut-off (the ramp is detrended)
    x = low + 2.0 * np.sin(2 * np.pi * 25.0 * t + 0.3)
    assert high_frequency_power(x, DT) == pytest.approx(2.0, rel=0.02)
    assert high_frequency_power(low, DT) < 0.01
    f3 = np.stack([low + 2.0 * np.sin(2 * np.pi * 25 * t), 1.0 * np.sin(2 * np.pi * 40 * t),
                   4.0 + 0.5 * np.cos(2 * np.pi * 60 * t)], axis=1)
    assert high_frequency_power(f3, DT) == pytest.approx(2.0 + 0.5 + 0.125, rel=0.02)
    assert math.isnan(high_frequency_power(x[:100], DT))        # shorter than one 0.5 s window


def test_chatter_power_only_counts_contact_runs():
    """Free space (0 N) then 3 s of contact at 5 N with a 20 Hz 3 N chatter (4.5 N^2); a 0.05 s dip of the force
    under the contact threshold inside the contact does not split the run."""
    t = np.arange(2500) * DT
    f = np.zeros((2500, 3))
    c = t >= 2.0
    f[c, 0] = 5.0 + 3.0 * np.sin(2 * np.pi * 20.0 * t[c])
    f[~c, 1] = 0.5 * np.sin(2 * np.pi * 30.0 * t[~c])           # under 1 N: free space, not chatter
    assert chatter_power(f, DT) == pytest.approx(4.5, rel=0.03)
    assert math.isnan(chatter_power(np.zeros((500, 3)), DT))
    # per axis: the 20 Hz chatter is all on x; a 40 Hz 1 N ripple on z in the same contact adds 0.5 N^2 there
    from admitdiff.evaluation.metrics import chatter_axes

    f[c, 2] = 1.0 * np.sin(2 * np.pi * 40.0 * t[c])
    cx, cy, cz = chatter_axes(f, DT)
    assert cx == pytest.approx(4.5, rel=0.03) and cz == pytest.approx(0.5, rel=0.03) and cy < 1e-3
    assert cx + cy + cz == pytest.approx(chatter_power(f, DT), rel=1e-9)
    m = np.zeros(100, bool)
    m[10:20] = m[22:40] = m[60:62] = True
    assert runs(m) == [(10, 20), (22, 40), (60, 62)]
    assert runs(m, min_len=5, max_gap=2) == [(10, 40)]


def test_steady_rmse_counts_the_moving_samples_after_the_transient():
    """Contact and motion from sample 100; the first 0.5 s (250 samples) are the transient (error 10 N), then
    samples 350-999 carry a known error of 0.6 N on x and 0.8 N on z (RMSE 1.0 N); the object then stops (error
    5 N, not steady). A 0.04 s stutter of the motion does not restart the transient; a short twitch of the
    object during the approach (samples 20-44, in contact) is all transient."""
    n = 1500
    fd = np.zeros((n, 3)); fd[100:, 0] = 4.0
    f = fd.copy()
    f[100:350, 2] += 10.0
    f[350:1000] += [0.6, 0.0, 0.8]
    f[1000:, 0] += 5.0
    moving = np.zeros(n, bool); moving[100:1000] = True
    moving[600:620] = False                                     # stutter: 20 samples, kept out, no new transient
    f[20:45, 2] = 3.0; moving[20:45] = True                     # twitch while touching, 0.11 s before the pull
    m = steady_mask(f, DT, moving)
    assert m.sum() == 630 and not m[610] and m[620]
    moving[600:620] = True
    m = steady_mask(f, DT, moving)
    assert m.sum() == 650 and m[350] and not m[349] and not m[1000]
    assert tracking_rmse(f, fd, m)["rmse_n"] == pytest.approx(1.0)
    em = episode_metrics(success=True, duration_s=3.0, force=f, force_desired=fd, pos=np.zeros((n, 3)), dt=DT,
                         moving=moving)
    assert em.steady_rmse_n == pytest.approx(1.0) and em.steady_fraction == pytest.approx(650 / n)
    assert em.tracking_rmse_n > 2.0                              # the all-contact RMSE includes the transient
    # per axis over the steady pull: F = F_d + (0.6, 0, 0.8) N throughout, so F_d - F has mean (-0.6, 0, -0.8)
    # and no spread: each axis's RMSE is the size of its offset
    assert (em.steady_rmse_x_n, em.steady_rmse_y_n, em.steady_rmse_z_n) == pytest.approx((0.6, 0.0, 0.8))
    assert (em.steady_bias_x_n, em.steady_bias_y_n, em.steady_bias_z_n) == pytest.approx((-0.6, 0.0, -0.8))
    pos_mode = episode_metrics(success=True, duration_s=3.0, force=f, force_desired=fd, pos=np.zeros((n, 3)),
                               dt=DT, moving=moving, mode="position")
    assert math.isnan(pos_mode.steady_rmse_n) and math.isnan(pos_mode.steady_bias_z_n)


def test_tracking_bias_separates_an_offset_from_a_fluctuation():
    """z: a +-1 N square wave about F_d (bias 0, RMSE 1); y: a constant 0.5 N under F_d (bias +0.5, RMSE 0.5);
    rmse^2 = bias^2 + variance on every axis (here x: 0.3 + a +-0.4 wave -> bias -0.3, RMSE 0.5)."""
    n = 400
    fd = np.zeros((n, 3))
    wave = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    f = np.stack([0.3 + 0.4 * wave, np.full(n, -0.5), wave], axis=1)
    r = tracking_rmse(f, fd)
    assert (r["bias_x_n"], r["bias_y_n"], r["bias_z_n"]) == pytest.approx((-0.3, 0.5, 0.0))
    assert (r["rmse_x_n"], r["rmse_y_n"], r["rmse_z_n"]) == pytest.approx((0.5, 0.5, 1.0))


def test_handover_steps_and_limit_hits():
    """Chunks of 4 points moving 1 mm per point along x, each chunk 5 mm off the straight line along y: the
    inside steps are 1 mm, the hand-over steps sqrt(1 + 25) mm."""
    t = np.arange(16)
    p = np.stack([1e-3 * t, 5e-3 * (t // 4), np.zeros(16)], axis=1)
    h = handover_steps(p, 4)
    assert h["n_handover"] == 3 and h["n_inside"] == 12
    assert h["inside"] == pytest.approx(1e-3) and h["handover"] == pytest.approx(math.sqrt(26) * 1e-3)
    assert h["handover_axis"] == pytest.approx([1e-3, 5e-3, 0.0]) and h["ratio"] == pytest.approx(math.sqrt(26))
    only_late = handover_steps(p, 4, mask=t >= 8)
    assert only_late["n_handover"] == 2 and only_late["n_inside"] == 6
    counts = np.array([[0, 3, 2, 0], [1, 0, 5, 0]])
    assert limit_hits(counts, ("a", "b", "c", "d")) == {"a": 1, "b": 3, "c": 7, "d": 0}
    pts = np.zeros((16, 28)); pts[:, :3] = p
    force = np.ones((16 * 50, 3)) * 2.0                         # all in contact
    em = episode_metrics(success=True, duration_s=1.6, force=force, force_desired=force, pos=np.zeros((800, 3)),
                         dt=DT, points=pts, chunk_len=4, force_limited=counts[:, 2])
    assert em.handover_pd_m == pytest.approx(math.sqrt(26) * 1e-3) and em.inside_fd_n == 0.0
    assert em.force_limit_hits == 7
    # the finger targets: constant inside a chunk, all 16 joints +0.05 rad at each hand-over: a step of
    # 0.05 * sqrt(16) = 0.2 rad there, none inside
    pts[:, keys.ACTION_FINGERS] = 0.05 * (t // 4)[:, None]
    em = episode_metrics(success=True, duration_s=1.6, force=force, force_desired=force, pos=np.zeros((800, 3)),
                         dt=DT, points=pts, chunk_len=4)
    assert em.handover_finger_rad == pytest.approx(0.2) and em.inside_finger_rad == 0.0


def test_steady_motion_leaves_out_the_start_the_stop_and_the_rest():
    """The drawer's opening per 0.1 s step: at rest, a slow start (1 mm), a pull at 5 mm per step, a creep
    against the stop (0.2 mm) and rest: the steady motion is the 5 mm steps alone (half the median advance of
    the advancing steps, 5 mm, is 2.5 mm), per substep."""
    from admitdiff.evaluation.rollout import moving_mask, progress_index

    steps = np.array([0.0] * 3 + [0.001] * 2 + [0.005] * 10 + [0.0002] * 2 + [0.0] * 3)
    obj = np.zeros((len(steps) + 1, 3))
    obj[:, progress_index("drawer")] = np.concatenate([[0.0], np.cumsum(steps)])
    m = moving_mask("drawer", obj)
    assert m.shape == (len(steps) * 50,)
    np.testing.assert_array_equal(m.reshape(-1, 50).all(1), steps == 0.005)
    np.testing.assert_array_equal(m.reshape(-1, 50).any(1), steps == 0.005)
    assert moving_mask("wipe", obj) is None
    assert not moving_mask("drawer", np.zeros((5, 3))).any()   # never moved


def test_command_jitter_is_zero_for_a_ramp_and_4a_for_an_alternation():
    """Second differences in closed form: a constant-velocity ramp 0; y alternating +a, -a: |y[j+1] - 2 y[j] +
    y[j-1]| = 4a at every step; z = c j^2 / 2: exactly c. A mask keeps only the centres it marks."""
    j = np.arange(40, dtype=np.float64)
    a, c = 1e-3, 2e-4
    pts = np.stack([0.005 * j, a * (-1.0) ** j, 0.5 * c * j ** 2], axis=1)
    x, y, z = command_jitter(pts)
    assert x == pytest.approx(0.0, abs=1e-15) and y == pytest.approx(4 * a) and z == pytest.approx(c)
    mask = np.zeros(40, bool)
    mask[10:20] = True
    pts[25:, 1] += 0.5                                  # a jump outside the mask does not count
    assert command_jitter(pts, mask)[1] == pytest.approx(4 * a)
    assert np.isnan(command_jitter(pts, np.zeros(40, bool))).all() and np.isnan(command_jitter(pts[:2])).all()
    # through the episode's row: the executed points' p_d columns, in contact
    full = np.zeros((40, 28))
    full[:, :3] = pts
    full[25:, 1] -= 0.5
    force = np.tile([5.0, 0.0, 0.0], (40 * 50, 1))
    em = episode_metrics(success=True, duration_s=4.0, force=force, force_desired=force, pos=np.zeros((2000, 3)),
                         dt=DT, points=full, chunk_len=4)
    assert em.pd_jitter_y_m == pytest.approx(4 * a) and em.pd_jitter_z_m == pytest.approx(c)

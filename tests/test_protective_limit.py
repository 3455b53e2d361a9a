"""One protective limit for every controller (issue 18 item 3): position mode gets the same deviation, speed and
force limits as the admittance law, so the force tables compare controllers, not safety settings.

Kinematic checks against a spring wall (closed forms), then the real arm in MuJoCo pressing a plate.
"""

import numpy as np
import pytest

from admitdiff import keys
from admitdiff.control import admittance_numba as anb
from admitdiff.control.admittance import AdmittanceConfig
from admitdiff.sim.executor import Executor
from admitdiff.sim.scene import SceneConfig
from admitdiff.sim.simulator import RobotSim
from sim_helpers import lower_until_contact, plate_extra

DT = 0.002
M, B, K = np.array([6.0, 6.0, 3.0]), np.array([550.0, 550.0, 300.0]), np.array([3000.0, 3000.0, 3000.0])
K_WALL = 5000.0   # N/m, a spring wall at x = 0 (occupying x > 0)
LIMIT = 30.0      # N
V_MAX = 0.3       # m/s


def _wall_force(p):
    """The FORCE SIGN of keys.py: the force ON the hand, pushing it back out of the wall (-x)."""
    return np.array([-K_WALL * max(p[0], 0.0), 0.0, 0.0])


def _press_wall(mode, force_limit, steps=3000, depth=0.05):
    """Drive p_d 5 cm into the wall over 0.5 s and hold it; a kinematic arm (reached = commanded)."""
    law = anb.pack_law(M, B, K, DT, None, V_MAX, force_limit)
    p, v, flags = np.zeros(3), np.zeros(3), np.zeros(4, np.int64)
    forces = np.empty(steps)
    for k in range(steps):
        f = _wall_force(p)
        p_d = np.array([min(k / 250, 1.0) * depth, 0.0, 0.0])
        v_d = np.array([depth / 0.5 if k < 250 else 0.0, 0.0, 0.0])
        tr_f, tr_cmd = np.zeros((1, 3)), np.zeros((1, 3))
        f_d = np.zeros((1, 3))
        assert anb.substep(0, mode == "admittance", p, v, f, f_d, p_d[None], v_d, law, DT, flags, tr_f, tr_cmd)
        np.testing.assert_array_equal(tr_cmd[0], p)
        forces[k] = -f[0]
    return forces, flags


@pytest.mark.parametrize("mode", ["position", "admittance"])
def test_the_same_force_limit_holds_both_controllers_at_the_limit(mode):
    forces, flags = _press_wall(mode, LIMIT)
    free, free_flags = _press_wall(mode, None)
    # without the limit: position mode presses K_wall * 5 cm = 250 N; admittance settles at the series
    # spring's K K_wall / (K + K_wall) * 5 cm = 93.75 N (eq. 7 at rest with F_d = 0)
    expected_free = K_WALL * 0.05 if mode == "position" else K * K_WALL / (K + K_WALL) * 0.05
    assert free[-1] == pytest.approx(float(np.atleast_1d(expected_free)[0]), rel=1e-3)
    assert free_flags[2] == 0
    # with it: the force never exceeds the limit by more than one substep of approach at full speed
    # (K_wall * V_MAX * DT = 3 N), and over the hold it stays within that band of the limit
    band = K_WALL * V_MAX * DT
    assert forces.max() <= LIMIT + band + 1e-9
    assert np.abs(forces[-1000:] - LIMIT).max() <= band + 1e-9
    assert flags[2] > 0  # the limit acted, and was counted


def test_position_mode_is_unchanged_where_no_limit_acts():
    """Away from every limit the command is p_d itself, bit for bit, and nothing is counted."""
    rng = np.random.default_rng(3)
    law = anb.pack_law(M, B, K, DT, 0.03, V_MAX, LIMIT)
    p, v, flags = np.zeros(3), np.zeros(3), np.zeros(4, np.int64)
    p_d = np.cumsum(rng.uniform(-1, 1, (200, 3)) * 0.0004, axis=0)
    p_d *= 0.5   # steps of <= 0.2 mm per axis per 2 ms: |v| <= 0.17 m/s < V_MAX
    tr_f, tr_cmd = np.zeros((200, 3)), np.zeros((200, 3))
    for k in range(200):
        f = rng.normal(0, 5.0, 3)  # |F| well under the limit
        assert anb.substep(k, False, p, v, f, np.zeros((200, 3)), p_d, np.zeros(3), law, DT, flags, tr_f, tr_cmd)
    np.testing.assert_array_equal(tr_cmd, p_d)
    assert (flags == 0).all()


def test_position_mode_speed_limit_is_the_admittance_one():
    """A 10 cm jump of p_d is followed at V_MAX, in position mode as in admittance mode (the speed clamp)."""
    law = anb.pack_law(M, B, K, DT, None, V_MAX, None)
    p, v, flags = np.zeros(3), np.zeros(3), np.zeros(4, np.int64)
    p_d = np.tile([[0.1, 0.0, 0.0]], (100, 1))
    tr_f, tr_cmd = np.zeros((100, 3)), np.zeros((100, 3))
    for k in range(100):
        anb.substep(k, False, p, v, np.zeros(3), np.zeros((100, 3)), p_d, np.zeros(3), law, DT, flags, tr_f, tr_cmd)
    np.testing.assert_allclose(tr_cmd[:, 0], V_MAX * DT * np.arange(1, 101), rtol=1e-12)
    assert flags[1] == 100


# ---- the real arm: position mode pressing 1 cm into a plate --------------------------------------------

@pytest.fixture(scope="module")
def plate_sim():
    sim = RobotSim(SceneConfig(cameras=(), extras=[plate_extra("limit_plate", 0.10)]), render=False)
    lower_until_contact(sim, "limit_plate")
    yield sim, float(sim.robot.ee_pos()[2])
    sim.close()


def _press_plate(sim, z_touch, mode, force_limit, depth=0.01, steps=40):
    sim.reset_home()
    gains = AdmittanceConfig(M.tolist(), B.tolist(), K.tolist(), max_deviation_m=0.03, max_speed_m_s=V_MAX,
                             force_limit_n=force_limit)
    ex = Executor(sim, gains, mode)
    point = ex.current_point()
    forces, hits = [], 0
    for k in range(steps):
        a = point.copy()
        a[keys.ACTION_POS][2] = max(z_touch + 0.015 - 0.004 * k, z_touch - depth)  # approach, then 1 cm in
        tr = ex.execute(a)
        forces.append(np.linalg.norm(tr.force, axis=1))
        hits += tr.limits["force_limited"]
    return np.concatenate(forces), hits


@pytest.mark.mujoco
def test_position_mode_on_the_arm_backs_off_at_the_limit(plate_sim):
    sim, z_touch = plate_sim
    free, free_hits = _press_plate(sim, z_touch, "position", None)
    limited, hits = _press_plate(sim, z_touch, "position", LIMIT)
    assert free_hits == 0 and free[-250:].mean() > 2.5 * LIMIT  # 1 cm into a stiff plate: far past the limit
    assert hits > 0
    # the back-off holds the last second near the limit (the F/T low-pass and the arm's servo lag add a
    # few newtons of overshoot; without the limit it is the value above)
    assert abs(limited[-500:].mean() - LIMIT) < 0.15 * LIMIT, limited[-500:].mean()
    assert limited[-500:].max() < 1.5 * LIMIT

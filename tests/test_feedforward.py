"""The low-passed desired velocity (``AdmittanceConfig.feedforward_cutoff_hz``, issue 23).

Checked against scipy's discretisation and filter of the same first-order system, and in MuJoCo on a
flat plate pressed at F_d = 10 N while p_d wobbles along the press axis: the damper's share of the force
fluctuation falls with the filter, the steady force does not move.
"""

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete, lfilter

from admitdiff import keys
from admitdiff.control.admittance import AdmittanceConfig, feedforward_weight
from admitdiff.sim.executor import Executor
from admitdiff.sim.scene import SceneConfig
from admitdiff.sim.simulator import RobotSim
from admitdiff.sim.tasks.base import TaskConfig
from sim_helpers import lower_until_contact, plate_extra

pytestmark = pytest.mark.mujoco

PLATE_TOP = 0.10  # m


def test_weight_is_the_zero_order_hold_discretisation_of_a_first_order_lowpass():
    for fc, step in [(0.5, 0.1), (2.0, 0.1), (1.0, 0.02)]:
        tau = 1.0 / (2 * math.pi * fc)
        ad, bd, *_ = cont2discrete((np.array([[-1 / tau]]), np.array([[1 / tau]]), np.eye(1), np.zeros((1, 1))), step,
                                     method="zoh")
        assert feedforward_weight(fc, step) == pytest.approx(float(bd[0, 0]), rel=1e-12)
        assert 1.0 - feedforward_weight(fc, step) == pytest.approx(float(ad[0, 0]), rel=1e-12)
    assert feedforward_weight(None, 0.1) == 1.0


def test_config_validates_the_cutoff():
    base = dict(mass=6.0, damping=550.0, stiffness=3000.0)
    assert AdmittanceConfig.from_dict(base).feedforward_cutoff_hz is None
    assert AdmittanceConfig.from_dict(base, {"feedforward_cutoff_hz": 1}).feedforward_cutoff_hz == 1.0
    for bad in (0.0, -1.0, float("nan"), "fast"):
        with pytest.raises(ValueError, match="feedforward_cutoff_hz"):
            AdmittanceConfig.from_dict(base, {"feedforward_cutoff_hz": bad})


@pytest.fixture(scope="module")
def probe():
    sim = RobotSim(SceneConfig(cameras=(), extras=[plate_extra("probe_plate", PLATE_TOP)]), render=False)
    _, _ = lower_until_contact(sim, "probe_plate")
    return sim, float(sim.robot.ee_pos()[2])


def _gains(cutoff):
    # the drawer's M and B, a soft K_z so that the press tracks F_d (as tests/test_execution_sim.py's probe)
    d = dict(TaskConfig.load("drawer").admittance, stiffness=[3000.0, 3000.0, 300.0])
    return AdmittanceConfig.from_dict(d, {"feedforward_cutoff_hz": cutoff})


def _press_wobbling(sim, z_touch, cutoff, amp_m=0.001, steps=60, settle=30):
    """Approach and press at F_d_z = 10 N; from step ``settle`` on p_d_z alternates +-amp_m every policy step
    (a 5 Hz square wobble). Returns the measured F_z of the wobbling part (N) and the v_d of every segment."""
    sim.reset_home()
    ex = Executor(sim, _gains(cutoff), "admittance")
    sent, run = [], sim.run_segment
    sim.run_segment = lambda seg, p, v: (sent.append(seg.vel.copy()), run(seg, p, v))[1]
    try:
        point, forces = ex.current_point(), []
        for k in range(steps):
            a = point.copy()
            z = max(z_touch + 0.015 - 0.004 * k, z_touch)
            a[keys.ACTION_POS][2] = z + (amp_m * (-1) ** k if k >= settle else 0.0)
            a[keys.ACTION_FORCE] = [0.0, 0.0, 10.0]
            forces.append(ex.execute(a).force[:, 2])
    finally:
        del sim.run_segment  # the instance attribute; the class's method again
    return np.concatenate(forces[settle + 5:]), np.array(sent), ex


def test_executor_feeds_the_filtered_slope(probe):
    sim, z_touch = probe
    _, exact, _ = _press_wobbling(sim, z_touch, None)
    _, filtered, ex = _press_wobbling(sim, z_touch, 0.5)
    w = feedforward_weight(0.5, keys.POLICY_DT)
    # the slopes themselves are the same commands' (p_d is not changed, only its velocity's feed-forward)
    np.testing.assert_allclose(filtered, lfilter([w], [1.0, -(1.0 - w)], exact, axis=0), atol=1e-12)
    assert np.abs(exact[-1, 2]) == pytest.approx(2 * 0.001 / keys.POLICY_DT, rel=1e-6)  # 2 mm per 0.1 s
    ex.reset()
    assert not ex.feedforward_m_s.any()


def test_lowpassed_feedforward_cuts_the_dampers_force_wobble_not_the_press(probe):
    sim, z_touch = probe
    f_exact, _, _ = _press_wobbling(sim, z_touch, None)
    f_filt, _, _ = _press_wobbling(sim, z_touch, 0.5)
    # both still press at F_d on average (the filter passes no steady velocity difference)
    assert abs(f_exact.mean() - 10.0) < 1.0 and abs(f_filt.mean() - 10.0) < 1.0, (f_exact.mean(), f_filt.mean())
    # against the stiff plate the force follows B v_d + K p_d of the command: B = 550 N s/m times the slope's
    # 0.02 m/s is ~37x K_z = 300 N/m times 1 mm, and the filter's steady response to an alternating input is
    # w / (2 - w) of it (0.16 at 0.5 Hz), so the force wobble must shrink by about that factor
    ratio = f_filt.std() / f_exact.std()
    w = feedforward_weight(0.5, keys.POLICY_DT)
    assert ratio == pytest.approx(w / (2 - w), abs=0.06), (ratio, w / (2 - w), f_exact.std(), f_filt.std())

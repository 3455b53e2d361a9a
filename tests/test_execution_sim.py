"""The paper's core claim at its smallest: a flat-surface probe pressed with F_d = 10 N.

Admittance settles on the desired force; position control against a surface raised by 5 mm (an
unmodelled kinematic error) presses much harder.
"""

import mujoco
import numpy as np
import pytest

from admitdiff import keys
from admitdiff.control.admittance import AdmittanceConfig
from admitdiff.sim.executor import Executor
from admitdiff.sim.scene import SceneConfig
from admitdiff.sim.simulator import RobotSim
from admitdiff.sim.tasks.base import TaskConfig
from sim_helpers import lower_until_contact, plate_extra


def _drawer_gains(**overrides) -> AdmittanceConfig:
    return AdmittanceConfig.from_dict(dict(TaskConfig.load("drawer").admittance, **overrides))

pytestmark = pytest.mark.mujoco

PLATE_TOP = 0.10  # m, nominal top of the probe plate


@pytest.fixture(scope="module")
def probe():
    sim = RobotSim(SceneConfig(cameras=(), extras=[plate_extra("probe_plate", PLATE_TOP)]), render=False)
    m = sim.model
    # find the EE height at which the hand first touches the plate
    plate, touching = lower_until_contact(sim, "probe_plate")
    other = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, c.geom2 if c.geom1 == plate else c.geom1) for c in touching}
    assert all(n.startswith("palm") for n in other), other  # the palm, not a finger, meets the plate
    return sim, plate, float(sim.robot.ee_pos()[2])


# Force-tracking probe gains: the drawer's M and B, soft K along z so that F -> F_d. The steady state of
# eq. 7 with p_d on the surface is F = F_d K_c / (K + K_c) for a contact of series stiffness K_c (arm
# servos + contact, about 8 kN/m here), so K_z << K_c tracks F_d; B stays near 2 sqrt(M K_c) for a
# well-damped contact.
PROBE = dict(stiffness=[3000.0, 3000.0, 300.0])


def _press(sim, plate, z_touch, mode, raise_m, steps=50, gains=PROBE):
    m = sim.model
    body = m.geom_bodyid[plate]
    z0 = m.body_pos[body][2]
    m.body_pos[body][2] = z0 + raise_m
    try:
        sim.reset_home()
        ex = Executor(sim, _drawer_gains(**gains), mode)
        point = ex.current_point()
        forces = []
        for k in range(steps):
            a = point.copy()
            a[keys.ACTION_POS][2] = max(z_touch + 0.015 - 0.004 * k, z_touch)  # approach, then hold at the surface
            a[keys.ACTION_FORCE] = [0.0, 0.0, 10.0]
            tr = ex.execute(a)
            forces.append(tr.force)
        _press.last = tr
        return np.concatenate(forces)  # (steps * 50, 3)
    finally:
        m.body_pos[body][2] = z0


def test_admittance_settles_on_desired_force(probe):
    sim, plate, z_touch = probe
    f = _press(sim, plate, z_touch, "admittance", 0.0)
    assert abs(f[-50:, 2].mean() - 10.0) < 1.0, f[-50:, 2].mean()


def test_steady_state_obeys_the_admittance_law_with_paper_gains(probe):
    """With the paper's drawer gains the steady state is p - p_d = (F - F_d) / K (eq. 7 at rest)."""
    sim, plate, z_touch = probe
    gains = _drawer_gains()
    f = _press(sim, plate, z_touch, "admittance", 0.0, gains={})
    tr = _press.last
    lhs = tr.pos_cmd[-1, 2] - tr.pos_desired[-1, 2]
    rhs = (tr.force[-1, 2] - 10.0) / gains.stiffness[2]
    assert f[-1, 2] > 1.0
    assert lhs == pytest.approx(rhs, rel=0.05, abs=2e-5)


def test_admittance_yields_to_raised_surface_position_control_does_not(probe):
    sim, plate, z_touch = probe
    f_adm = _press(sim, plate, z_touch, "admittance", 0.005)[-50:, 2].mean()
    f_pos = _press(sim, plate, z_touch, "position", 0.005)[-50:, 2].mean()
    # the controller yields: F - F_d = K (p - p_d) with p about 5 mm above p_d -> F ~ 10 N + K_z * 5 mm
    assert abs(f_adm - (10.0 + PROBE["stiffness"][2] * 0.005)) < 1.0, f_adm
    assert f_pos > 2.0 * f_adm, (f_pos, f_adm)  # the stiff arm presses 5 mm of error into the plate


def test_nan_and_bad_points_refused_before_physics(probe):
    sim, _, _ = probe
    sim.reset_home()
    ex = Executor(sim, _drawer_gains(), "admittance")
    t0 = sim.data.time
    bad = ex.current_point()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ex.execute(bad)
    with pytest.raises(ValueError, match="28"):
        ex.execute(np.zeros(27))
    with pytest.raises(ValueError, match="choices"):
        Executor(sim, _drawer_gains(), "impedance")
    assert sim.data.time == t0

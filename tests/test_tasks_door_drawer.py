"""Door and drawer tasks: scene, randomization, latch and slide physics against closed forms, predicates."""

import mujoco
import numpy as np
import pytest
import yaml
from scipy.optimize import brentq

from admitdiff import keys
from admitdiff.control.admittance import AdmittanceConfig
from test_admittance import PAPER_GAINS  # the paper's gains, written from the paper
from admitdiff.sim.tasks import door as door_task
from admitdiff.sim.tasks import draw as draw_task
from admitdiff.sim.tasks import drawer as drawer_task
from admitdiff.sim.tasks import insertion as insertion_task
from admitdiff.sim.tasks import wipe as wipe_task
from admitdiff.sim.tasks.base import CONF_DIR, TaskConfig, TaskSim

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def door():
    sim = TaskSim("door", render=False, cameras=())
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def drawer():
    sim = TaskSim("drawer", render=False, cameras=())
    yield sim
    sim.close()


def _model_values(sim):
    t, m = sim.task, sim.model
    if sim.task.name == "door":
        return np.concatenate([m.body_pos[t.frame_body], m.body_pos[t.handle_body], m.jnt_stiffness[[t.handle_jnt]],
                               m.dof_damping[[t.hinge_dadr]], m.dof_frictionloss[[t.hinge_dadr]]])
    return np.concatenate([m.body_pos[t.drawer_body], m.body_pos[t.handle_body], m.dof_damping[[t.slide_dadr]],
                           m.dof_frictionloss[[t.slide_dadr]], m.geom_solref[t.bar_geom]])


@pytest.mark.parametrize("name", ["door", "drawer"])
def test_reset_randomizes_by_seed_and_repeats(name, door, drawer):
    sim = {"door": door, "drawer": drawer}[name]
    cfg = sim.task.cfg
    p0 = sim.reset(seed=0)
    v0, s0 = _model_values(sim), sim.object_state()
    assert set(p0) == set(cfg.randomization)
    for k, (lo, hi) in cfg.randomization.items():
        assert lo <= p0[k] <= hi, k
    assert s0.shape == (sim.task.object_state_dim,)
    assert not sim.success()
    p1 = sim.reset(seed=1)
    assert all(p1[k] != p0[k] for k in p0)                      # every parameter is drawn again
    assert not np.allclose(_model_values(sim), v0)
    assert not sim.success()
    p0b = sim.reset(seed=0)
    assert p0b == p0
    np.testing.assert_array_equal(_model_values(sim), v0)
    np.testing.assert_array_equal(sim.object_state(), s0)


def test_object_state_holds_only_visible_quantities(door, drawer):
    p = door.reset(seed=3)
    W = door.task.p["door_width_m"]
    s = door.object_state()
    np.testing.assert_allclose(s[door_task.HINGE_XY], [p["door_x_m"], p["door_y_m"] + 0.5 * W], atol=1e-12)
    assert s[door_task.HINGE_ANGLE] == 0.0 and s[door_task.HANDLE_ANGLE] == 0.0
    p = drawer.reset(seed=3)
    s = drawer.object_state()
    np.testing.assert_allclose(s[drawer_task.CLOSED_FRONT_XY], [p["drawer_x_m"], p["drawer_y_m"]], atol=1e-12)
    assert s[drawer_task.OPENING] == 0.0


_LAYOUTS = {door_task: ("HINGE_XY", "HINGE_ANGLE", "HANDLE_ANGLE"),
            drawer_task: ("CLOSED_FRONT_XY", "OPENING"),
            insertion_task: ("PLUG_DATUM", "PLUG_YAW", "PRONG_TIP", "MARK_XY", "BOARD_YAW", "INSERTION_DEPTH"),
            wipe_task: ("ERASER_DATUM", "ERASER_YAW", "BOARD_XY", "MARK_XY", "ERASED_FRACTION"),
            draw_task: ("MARKER_DATUM", "TIP_POS", "PATH_KEY_XY", "INKED_FRACTION")}


@pytest.mark.parametrize("module", list(_LAYOUTS), ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_object_state_layout_names_every_entry_once(module):
    """A task's named object_state slices/indices cover 0 .. OBJECT_STATE_DIM - 1, each entry exactly once."""
    idx = np.arange(module.OBJECT_STATE_DIM)
    covered = np.concatenate([np.atleast_1d(idx[getattr(module, n)]) for n in _LAYOUTS[module]])
    np.testing.assert_array_equal(np.sort(covered), idx)
    assert len(covered) == module.OBJECT_STATE_DIM


def _apply(d, body, point, f):
    """A world force ``f`` (N) at world ``point`` on ``body`` (xfrc_applied acts at the body COM)."""
    d.xfrc_applied[body, :3] = f
    d.xfrc_applied[body, 3:] = np.cross(point - d.xipos[body], f)


def _lever_force(sim, force_n, arm_m):
    """Vertical force down on the lever axis at ``arm_m`` from the pivot."""
    d, b = sim.data, sim.task.handle_body
    _apply(d, b, d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.array([0.0, arm_m, 0.0]), np.array([0.0, 0.0, -force_n]))


def _door_force(sim, force_n):
    """Push normal to the door panel (+x when closed) at its free edge, mid-height."""
    t, m, d = sim.task, sim.model, sim.data
    body = m.geom_bodyid[t.panel_geom]
    R = d.xmat[body].reshape(3, 3)
    point = d.xpos[body] + R @ np.array([0.0, -0.95 * t.p["door_width_m"], 0.5 * t.p["door_height_m"]])
    _apply(d, body, point, R @ np.array([force_n, 0.0, 0.0]))


def _run(sim, seconds, *forces):
    for _ in range(int(seconds / keys.PHYSICS_DT)):
        for f in forces:
            f()
        sim.step(1)
    sim.data.xfrc_applied[:] = 0.0


def _press_lever(sim, force_n, arm_m, seconds=0.6):
    _run(sim, seconds, lambda: _lever_force(sim, force_n, arm_m))


def _lever_equilibrium(sim, force_n, arm_m):
    """Closed form: k (θ0 + θ) = (F L + m g c) cos θ, c = lever COM distance from the pivot."""
    t, m = sim.task, sim.model
    k = m.jnt_stiffness[t.handle_jnt]
    theta0 = t.p["handle_preload_rad"]
    b = t.handle_body
    c = m.body_ipos[b][1]                       # COM offset along the lever (body frame y), m
    g_torque = m.body_mass[b] * 9.81 * c
    return brentq(lambda th: k * (theta0 + th) - (force_n * arm_m + g_torque) * np.cos(th), -0.5, 1.5)


def test_handle_spring_and_latch_match_the_closed_form(door):
    p = door.reset(seed=5)
    t = door.task
    L = t.p["palm_lever_arm_m"]
    k, th0, thu = p["handle_stiffness_nm"], t.p["handle_preload_rad"], t.p["unlatch_rad"]
    f_unlatch = k * (th0 + thu) / L            # palm force to unlatch (gravity and cos θ aside)
    assert 20.0 <= f_unlatch <= 30.0           # the paper's 20-30 N
    # below the threshold: the lever settles where the spring balances the force, the latch holds
    _press_lever(door, 0.85 * f_unlatch, L)
    theta = t.handle_angle(door)
    assert theta == pytest.approx(_lever_equilibrium(door, 0.85 * f_unlatch, L), abs=0.01)
    assert theta < thu and t.latched(door)
    door.data.xfrc_applied[:] = 0.0
    door.reset(seed=5)
    _press_lever(door, 1.15 * f_unlatch, L)
    assert t.handle_angle(door) == pytest.approx(_lever_equilibrium(door, 1.15 * f_unlatch, L), abs=0.01)
    assert not t.latched(door)
    door.data.xfrc_applied[:] = 0.0


def test_latched_door_holds_and_unlatched_door_swings_open(door):
    t = door.task
    L = t.p["palm_lever_arm_m"]
    door.reset(seed=2)
    _run(door, 0.5, lambda: _door_force(door, 15.0), lambda: _lever_force(door, 10.0, L))  # handle not far enough
    assert t.hinge_angle(door) < 0.003 and t.latched(door)
    assert not door.success()
    door.reset(seed=2)
    _run(door, 0.3, lambda: _lever_force(door, 40.0, L))                                   # unlatch ...
    assert not t.latched(door)
    _run(door, 0.8, lambda: _door_force(door, 15.0), lambda: _lever_force(door, 40.0, L))  # ... and push
    assert t.hinge_angle(door) > t.p["success_hinge_rad"]
    _run(door, 0.2)                                    # let go of both: an open door does not re-latch
    assert door.success() and not t.latched(door)
    # closing the door with the handle released latches it again
    door.data.qpos[t.hinge_qadr] = 0.0
    door.data.qvel[t.hinge_dadr] = 0.0
    _run(door, 0.05)
    assert t.latched(door)


def test_door_success_threshold(door):
    t = door.task
    door.reset(seed=0)
    door.data.eq_active[t.latch] = 0
    for angle, ok in ((t.p["success_hinge_rad"] - 1e-3, False), (t.p["success_hinge_rad"] + 1e-3, True)):
        door.data.qpos[t.hinge_qadr] = angle
        mujoco.mj_forward(door.model, door.data)
        assert door.success() is ok


def _pull_drawer(sim, force_n, seconds):
    d, b = sim.data, sim.task.drawer_body
    _run(sim, seconds, lambda: _apply(d, b, d.xipos[b], np.array([-force_n, 0.0, 0.0])))   # toward the robot


@pytest.mark.parametrize("seed", [0, 1])
def test_drawer_slide_friction_matches_the_closed_form(drawer, seed):
    """Steady opening speed under a constant pull F above the dry friction f: v = (F - f) / b."""
    p = drawer.reset(seed=seed)
    t = drawer.task
    f, b = p["slide_frictionloss_n"], p["slide_damping_ns_per_m"]
    F = f + 1.0
    _pull_drawer(drawer, F, 0.4)          # > 2.5 time constants m/b
    o1 = t.opening(drawer)
    _pull_drawer(drawer, F, 0.1)
    v = (t.opening(drawer) - o1) / 0.1
    assert v == pytest.approx((F - f) / b, rel=0.06)
    # below the breakaway force the drawer (nearly) stays: MuJoCo's dry friction is a soft constraint
    drawer.reset(seed=seed)
    _pull_drawer(drawer, 0.8 * f, 0.5)
    assert t.opening(drawer) < 0.002
    assert not drawer.success()


def test_drawer_success_threshold(drawer):
    t = drawer.task
    drawer.reset(seed=0)
    need = t.p["success_fraction"] * t.p["drawer_travel_m"]
    for q, ok in ((need - 1e-4, False), (need + 1e-4, True)):
        drawer.data.qpos[t.slide_qadr] = q
        mujoco.mj_forward(drawer.model, drawer.data)
        assert drawer.success() is ok
        assert drawer.object_state()[drawer_task.OPENING] == pytest.approx(q)


def test_no_task_geometry_touches_the_robot_at_reset(door, drawer):
    for sim in (door, drawer):
        for seed in (0, 1, 2):
            sim.reset(seed=seed)
            sim.step(50)
            assert sim.data.ncon == 0, [(mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_GEOM, c.geom1),
                                         mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_GEOM, c.geom2))
                                        for c in sim.data.contact[:sim.data.ncon]]
            assert np.abs(sim.robot.wrench()[:3]).max() < 0.5


def test_unknown_task_names_the_choices():
    with pytest.raises(ValueError, match="choices"):
        TaskConfig.load("pour")
    with pytest.raises(ValueError, match="door"):
        TaskSim("pour", render=False)


def test_bad_task_params_name_the_field():
    cfg = TaskConfig.load("door")
    del cfg.params["lever_length_m"]
    from admitdiff.sim.tasks.door import DoorTask
    from admitdiff.sim.tasks.drawer import DrawerTask

    with pytest.raises(ValueError, match="lever_length_m"):
        DoorTask(cfg)
    cfg = TaskConfig.load("drawer", params={**TaskConfig.load("drawer").params, "handle_radius_m": -0.01})
    with pytest.raises(ValueError, match="handle_radius_m"):
        DrawerTask(cfg)
    cfg = TaskConfig.load("drawer")
    cfg.randomization["slide_frictionloss"] = [1.0, 2.0]       # a typo must not pass silently
    with pytest.raises(ValueError, match="slide_frictionloss"):
        DrawerTask(cfg)


@pytest.mark.parametrize("name", keys.TASKS)
def test_every_task_config_has_the_paper_gains(name):
    raw = yaml.safe_load((CONF_DIR / f"{name}.yaml").read_text())
    cfg = TaskConfig.load(name)
    adm = AdmittanceConfig.from_dict(raw["admittance"])
    m, b, k = PAPER_GAINS[name]
    assert adm.mass == (m,) * 3 and adm.damping == (b,) * 3 and adm.stiffness == (k,) * 3
    assert adm.force_limit_n is not None and adm.max_deviation_m is not None and adm.max_speed_m_s is not None
    assert 0 < cfg.episode_seconds <= 60
    assert cfg.randomization, f"{name}: no randomization ranges"

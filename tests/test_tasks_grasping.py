"""The grasping tasks (insertion, wipe, draw): scenes build, reset by seed, and their physics predicates (erasing,
ink, seating, jam) behave as specified; a tool caged by the hand holds under the task's nominal force.

The tools are free bodies. Where a test needs one upright without the hand, a PD torque on the free body (in the
test only) keeps it upright while a force presses it onto its surface.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from admitdiff.sim.tasks import draw as draw_task
from admitdiff.sim.tasks import insertion as insertion_task
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks import wipe as wipe_task
from admitdiff.sim.tasks.base import TaskConfig, TaskSim
from admitdiff.sim.tasks.draw import SHAPES, resample_polyline, shape_key_points

pytestmark = pytest.mark.mujoco
GRASP_TASKS = ("insertion", "wipe", "draw")


@pytest.fixture(scope="module")
def sims(robot_models):
    out = {t: TaskSim(t, render=False, cameras=()) for t in GRASP_TASKS}
    yield out
    for s in out.values():
        s.close()


# ------------------------------------------------------------------------------------------------ helpers
def tool_body(sim) -> int:
    return getattr(sim.task, {"insertion": "plug_body", "wipe": "eraser_body", "draw": "marker_body"}[sim.task.name])


def press(sim, body: int, force_n: float, seconds: float, xy_world=None) -> None:
    """Push ``body`` down (world −z) with ``force_n`` at its origin for ``seconds`` while a PD torque keeps it
    upright and, if ``xy_world`` is given, a PD force holds its origin there horizontally."""
    m, d = sim.model, sim.data
    qv = m.jnt_dofadr[m.body_jntadr[body]]
    for _ in range(round(seconds / m.opt.timestep)):
        R = d.xmat[body].reshape(3, 3)
        axis = R[:, 2]
        tilt = np.cross(axis, [0.0, 0.0, 1.0])                  # rotation axis taking the tool axis to +z
        w = R @ d.qvel[qv + 3:qv + 6]                           # angular velocity, world (free joint: body frame)
        w_perp = w - (w @ axis) * axis                          # damp tilting only: the spin inertia is ~1e-6 kg m²
        d.xfrc_applied[body, 3:] = 0.5 * tilt - 0.002 * w_perp  # and an explicit damper on it would be unstable
        f = np.array([0.0, 0.0, -force_n])
        if xy_world is not None:
            f[:2] = 1000.0 * (np.asarray(xy_world) - d.xpos[body][:2]) - 12.0 * d.qvel[qv:qv + 2]
        d.xfrc_applied[body, :3] = f
        sim.step(1)
    d.xfrc_applied[body] = 0.0


def park_robot_high(sim) -> None:
    """Keep the (home-posed) hand well away from the objects."""
    sim.robot.set_ee_target(sim.robot.ee_pos() + [0.0, 0.0, 0.1], sim.robot.ee_quat())
    sim.step(200)


# ------------------------------------------------------------------------------------------------ build / reset
@pytest.mark.parametrize("task", GRASP_TASKS)
def test_task_builds_and_resets_reproducibly(sims, task):
    sim = sims[task]
    p1 = sim.reset(seed=3)
    s1 = sim.object_state()
    assert s1.shape == (sim.task.object_state_dim,) and np.all(np.isfinite(s1))
    assert not sim.success() and sim.task.failure(sim) is None
    sim.step(50)
    p2 = sim.reset(seed=3)
    np.testing.assert_array_equal(sim.object_state(), s1)
    assert p1 == p2
    p3 = sim.reset(seed=4)
    assert p3 != p1
    assert set(p1) == set(sim.task.cfg.randomization)
    for k, (lo, hi) in sim.task.cfg.randomization.items():
        assert lo <= p1[k] <= hi, k
    assert not sim.check_warnings()


def test_tool_stands_still_at_reset(sims):
    """Each tool rests on its stand/table: after 0.5 s (hand parked above) it has moved < 1 mm."""
    for task in GRASP_TASKS:
        sim = sims[task]
        sim.reset(seed=1)
        b = tool_body(sim)
        p0 = sim.data.xpos[b].copy()
        park_robot_high(sim)
        sim.step(250)
        assert np.linalg.norm(sim.data.xpos[b] - p0) < 1e-3, task


def test_bad_config_values_fail_loudly():
    cfg = TaskConfig.load("wipe")
    cfg.params = dict(cfg.params, erased_fraction=1.5)
    with pytest.raises(ValueError, match="erased_fraction"):
        TaskSim("wipe", cfg, render=False, cameras=())
    cfg = TaskConfig.load("draw")
    cfg.params = dict(cfg.params, ink_force_max_n=20.0)
    with pytest.raises(ValueError, match="ink_force_min_n < ink_force_max_n < break_force_n"):
        from admitdiff.sim.tasks.draw import DrawTask
        DrawTask(cfg)
    cfg = TaskConfig.load("insertion")
    cfg.params = dict(cfg.params, dock_hole_half_m=0.006)
    with pytest.raises(ValueError, match="half diagonal"):
        from admitdiff.sim.tasks.insertion import InsertionTask
        InsertionTask(cfg)
    cfg = TaskConfig.load("insertion")
    cfg.params = {k: v for k, v in cfg.params.items() if k != "jam_force_n"}
    with pytest.raises(ValueError, match="missing \\['jam_force_n'\\]"):
        from admitdiff.sim.tasks.insertion import InsertionTask
        InsertionTask(cfg)


# ------------------------------------------------------------------------------------------------ geometry
def test_grasp_frame_geometry():
    """GRASP_QUAT is GRASP_R; the datum offset is the EE-frame datum rotated into the world; yaw rotates it."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, tools.GRASP_QUAT)
    np.testing.assert_allclose(R.reshape(3, 3), tools.GRASP_R, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(tools.GRASP_R), 1.0)
    off = tools.datum_offset(0.0)
    np.testing.assert_allclose(off, [tools.DATUM_IN_EE[2], -tools.DATUM_IN_EE[0], -tools.DATUM_IN_EE[1]])
    a = 0.4
    np.testing.assert_allclose(tools.datum_offset(a), tools.rot_z(a) @ off, atol=1e-12)
    datum = np.array([0.4, 0.2, 0.05])
    np.testing.assert_allclose(tools.grasp_ee_pos(datum, a) + tools.datum_offset(a), datum, atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_path_shapes(shape):
    """Each shape has KEY_POINTS points, spans ``size`` across, and its dots are evenly spaced on the polyline."""
    key = shape_key_points(shape, 0.06)
    assert key.shape == (7, 2)
    span = key.max(0) - key.min(0)
    assert 0.055 <= span.max() <= 0.0601
    dots = resample_polyline(key, 40)
    length = np.linalg.norm(np.diff(key, axis=0), axis=1).sum()
    np.testing.assert_allclose(dots[[0, -1]], key[[0, -1]], atol=1e-12)
    # every dot lies on the polyline, and no two neighbours are farther apart than length / 39 (arc-length spacing)
    a, b = key[:-1], key[1:]
    for q in dots:
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0, 1)
        assert np.min(np.linalg.norm(a + t[:, None] * ab - q, axis=1)) < 1e-9
    assert np.linalg.norm(np.diff(dots, axis=0), axis=1).max() <= length / 39 + 1e-9
    if shape == "arc":   # key points on a circle of radius size/2
        c = np.array([0.0, key[3, 1] - 0.03])
        np.testing.assert_allclose(np.linalg.norm(key - c, axis=1), 0.03, atol=1e-9)


# ------------------------------------------------------------------------------------------------ wipe
def test_wipe_erases_only_under_threshold_force(sims):
    sim = sims["wipe"]
    sim.reset(seed=0)
    t = sim.task
    park_robot_high(sim)
    m, d = sim.model, sim.data
    board_top = m.body_pos[t.board_body][2]
    cells = t.cells_world
    centre = cells.mean(0) + [0.006, 0.0]
    tools.set_free_pose(m, d, t.eraser_body, [centre[0], centre[1], board_top + t.p["pad_size_m"][2] + 0.0005],
                        [1.0, 0.0, 0.0, 0.0])
    mujoco.mj_forward(m, d)
    press(sim, t.eraser_body, 0.5, 0.4, xy_world=centre)            # a light touch: weight + 0.5 N
    assert 0.5 < t.pad_force(sim).sum() < t.p["erase_force_n"]
    assert not t.erased.any(), "a light touch erased ink"
    press(sim, t.eraser_body, 7.0, 0.3, xy_world=centre)            # well above the 4 N threshold
    half = 0.5 * np.array(t.p["pad_size_m"][:2])
    under = np.all(np.abs(cells - centre) <= half - 1e-3, axis=1)
    outside = np.any(np.abs(cells - centre) > half + 1e-3, axis=1)
    assert under.sum() >= 10
    assert t.erased[under].all(), "cells under the pressed pad were not erased"
    assert not t.erased[outside].any(), "cells outside the pad's footprint were erased"
    assert np.all(m.geom_rgba[t.cell_geoms[t.erased], 3] == 0.0)    # erased cells are invisible
    assert np.all(m.geom_rgba[t.cell_geoms[~t.erased], 3] == 1.0)
    np.testing.assert_allclose(sim.object_state()[wipe_task.ERASED_FRACTION], t.erased.mean())
    sim.reset(seed=0)
    assert not t.erased.any() and np.all(m.geom_rgba[t.cell_geoms, 3] == 1.0)


# ------------------------------------------------------------------------------------------------ draw
def test_draw_inks_inside_the_force_band_only(sims):
    """At a steady force below or above the band the tip slides over a dot without inking it; inside the band it
    inks the dots within the ink radius and no others; far above, the tip breaks."""
    sim = sims["draw"]
    sim.reset(seed=2)
    t = sim.task
    park_robot_high(sim)
    m, d = sim.model, sim.data
    m.geom_friction[t.tip_geom, 0] = 0.05          # slippery, so the test's PD force can slide the tip precisely
    target = t.dots_world[20]
    cand = target + 0.02 * np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)])
    away = cand[np.argmax([np.min(np.linalg.norm(t.dots_world - c, axis=1)) for c in cand])]
    assert np.min(np.linalg.norm(t.dots_world - away, axis=1)) > 0.008
    tools.set_free_pose(m, d, t.marker_body, [away[0], away[1], t.board_top + t.tip_end + 0.0003],
                        [1.0, 0.0, 0.0, 0.0])
    mujoco.mj_forward(m, d)
    for extra_n, inks in ((0.3, False), (8.0, False), (2.5, True)):
        press(sim, t.marker_body, extra_n, 0.4, xy_world=away)      # settle off the path
        assert not t.inked.any()
        press(sim, t.marker_body, extra_n, 0.4, xy_world=target)    # slide onto the dot at that force
        f = t.tip_force_ink
        in_band = t.p["ink_force_min_n"] <= f <= t.p["ink_force_max_n"]
        assert in_band == inks, f"tip force {f:.2f} N"
        if not inks:
            assert not t.inked.any(), f"inked at {f:.2f} N, outside the band"
            press(sim, t.marker_body, extra_n, 0.4, xy_world=away)  # back off the path at the same force
    near = np.linalg.norm(t.dots_world - target, axis=1) <= t.p["ink_radius_m"] - 5e-4
    assert near.sum() >= 2 and t.inked[near].all()
    # no dot beyond the ink radius (+2 mm for the PD's residual error) of the target was inked
    assert not t.inked[np.linalg.norm(t.dots_world - target, axis=1) > t.p["ink_radius_m"] + 2e-3].any()
    from admitdiff.sim.tasks.draw import _INK_RGBA
    np.testing.assert_allclose(m.geom_rgba[t.dot_geoms[t.inked]], np.tile(_INK_RGBA, (t.inked.sum(), 1)), atol=1e-6)
    assert sim.task.failure(sim) is None and not sim.success()
    press(sim, t.marker_body, 16.0, 0.3, xy_world=target)           # pressing too hard breaks the felt tip
    assert t.broken and "broken tip" in sim.task.failure(sim)
    assert not sim.success()


def test_draw_break_ignores_one_step_impulse(sims):
    """The task's own physics hook, fed the tip's touch reading by hand: one 2 ms step at 30 N moves the 5 Hz
    low-passed force by 30 a (a = dt / (1 / (2 pi 5 Hz) + dt) = 1.8 N, a first-order filter's closed form) and
    does not break the tip; 30 N held breaks it within the steps that closed form predicts."""
    sim = sims["draw"]
    sim.reset(seed=3)
    t = sim.task
    dt, tau = float(sim.model.opt.timestep), 1.0 / (2 * math.pi * 5.0)
    a, brk = dt / (tau + dt), t.p["break_force_n"]
    adr = int(t.touch)                                  # the tip's touch sensor: the sensordata the hook reads
    sim.data.sensordata[adr] = 30.0
    t.physics_hook(sim)
    assert t.tip_force_filtered == pytest.approx(30.0 * a, rel=1e-12)
    sim.data.sensordata[adr] = 0.0
    for _ in range(50):
        t.physics_hook(sim)
    assert not t.broken and t.failure(sim) is None and t.max_tip_force == pytest.approx(30.0 * a, rel=1e-12)
    # held: y_n = 30 (1 - (1 - a)^n) (from ~0 after the decay) passes brk at n = ceil(log(1 - brk / 30) / log(1 - a))
    n_break = math.ceil(math.log(1 - brk / 30.0) / math.log(1 - a))
    sim.data.sensordata[adr] = 30.0
    for _ in range(n_break - 2):
        t.physics_hook(sim)
    assert not t.broken
    for _ in range(4):
        t.physics_hook(sim)
    assert t.broken and t.failure(sim).startswith("broken tip")


# ------------------------------------------------------------------------------------------------ insertion
def _plug_over(sim, xy, yaw):
    t = sim.task
    m, d = sim.model, sim.data
    hole, _ = t.hole_frame(sim)
    datum = [xy[0], xy[1], hole[2] + t._prong_tip + 0.001]
    tools.set_free_pose(m, d, t.plug_body, datum, tools.yaw_quat(yaw))
    mujoco.mj_forward(m, d)


def test_insertion_seats_when_aligned(sims):
    sim = sims["insertion"]
    sim.reset(seed=5)
    t = sim.task
    park_robot_high(sim)
    hole, R = t.hole_frame(sim)
    _plug_over(sim, hole[:2], tools.yaw_of(R))
    press(sim, t.plug_body, 8.0, 1.0, xy_world=hole[:2])
    assert t.insertion_depth(sim) >= t.p["prong_length_m"] - t.p["seat_tolerance_m"]
    assert sim.success() and t.failure(sim) is None
    np.testing.assert_allclose(sim.object_state()[insertion_task.INSERTION_DEPTH], t.insertion_depth(sim))
    # the tape marks the nominal hole: the visible mark is off the true hole by exactly the hidden offset
    pr = t.params
    np.testing.assert_allclose(sim.object_state()[insertion_task.MARK_XY],
                               hole[:2] - [pr["hole_offset_x_m"], pr["hole_offset_y_m"]], atol=1e-12)


def test_insertion_jam_at_the_rim_is_a_failure(sims):
    sim = sims["insertion"]
    sim.reset(seed=5)
    t = sim.task
    park_robot_high(sim)
    hole, R = t.hole_frame(sim)
    rim = hole[:2] + R[:2, 0] * (t.hole_half + 0.003)                # prong centre 3 mm beyond the hole's edge
    _plug_over(sim, rim, tools.yaw_of(R))
    press(sim, t.plug_body, 10.0, 0.6, xy_world=rim)                 # firm but below the jam force: no failure
    assert t.failure(sim) is None and t.insertion_depth(sim) == 0.0
    press(sim, t.plug_body, 45.0, 0.8, xy_world=rim)                 # forced on the rim, no progress
    assert t.insertion_depth(sim) == 0.0
    assert not sim.success()
    reason = t.failure(sim)
    assert reason is not None and reason.startswith("jam")
    assert t.max_contact_force > t.p["jam_force_n"]


# ------------------------------------------------------------------------------------------------ the grasp holds
def _grasp_with_demonstrator(task: str, seed: int):
    """Run the task's demonstrator until the tool is lifted; return (sim, demo, obs) with the hand holding it."""
    from admitdiff.demos import DEMONSTRATORS, make_sim
    from admitdiff.demos.base import DEMO_STREAM, DemoNoise, demo_env, observation

    sim = make_sim(task)
    env = demo_env(sim)
    env.base_env.seed_next_episode(seed)
    td = env.reset()
    demo = DEMONSTRATORS[task](sim, np.random.default_rng([seed, DEMO_STREAM]), DemoNoise.none())
    obs = observation(td)
    demo.start(obs, env.base_env.executor.last_point.copy())
    for _ in range(200):
        td = env.step(td.set("action", torch.from_numpy(demo.act(obs))[None]))["next"]
        obs = observation(td)
        if demo.phase == "approach":
            return sim, obs
    raise AssertionError(f"{task}: the demonstrator never finished the pick")


_DATUM = {"wipe": wipe_task.ERASER_DATUM, "insertion": insertion_task.PLUG_DATUM, "draw": draw_task.MARKER_DATUM}


@pytest.mark.parametrize("task,force_n,lateral_n", [("wipe", 8.0, -3.6), ("insertion", 8.0, 1.0), ("draw", 3.0, 0.9)])
def test_caged_tool_holds_under_nominal_force(robot_models, task, force_n, lateral_n):
    """Once grasped and lifted, the tool's pose relative to the palm drifts < 5 mm over 2 s of sim time while its
    working end is pushed up with the task's nominal force plus the expected friction across it (wipe: into the
    palm, as the demonstrator's push strokes load it; the others: out of the palm, the cage's weaker side). First
    the tool settles within the cage's clearance (< 2 cm: the axial play
    between the collars and the rattle of a 9 mm shaft in the finger bowl, docs/tasks.md)."""
    sim, obs = _grasp_with_demonstrator(task, seed=0)
    m, d, r = sim.model, sim.data, sim.robot
    b = tool_body(sim)
    palm = tools.body_id(m, "palm")
    lifted = d.xpos[b][2]
    datum = _DATUM[task]
    start = sim.task.object_state(sim)[datum]
    assert lifted > 0.08, f"{task}: tool not lifted (datum z {lifted:.3f} m)"
    r.set_ee_target(r.ee_pos().copy(), r.ee_quat().copy())            # hold the hand still

    def rel():
        Rp = d.xmat[palm].reshape(3, 3)
        return Rp.T @ (d.xpos[b] - d.xpos[palm])

    end_local = np.array([0.0, 0.0, -0.03])                           # the working end, below the datum
    f = np.array([lateral_n, 0.0, force_n])                           # surface reaction: up, plus friction

    def load(steps):
        for _ in range(steps):
            Rt = d.xmat[b].reshape(3, 3)
            lever = Rt @ end_local + d.xpos[b] - d.xipos[b]
            d.xfrc_applied[b, :3] = f
            d.xfrc_applied[b, 3:] = np.cross(lever, f)
            sim.step(1)

    p_before = rel()
    load(250)                                                         # 0.5 s: the lower collar meets the ring finger
    p0 = rel()
    settle = np.linalg.norm(p0 - p_before)
    assert settle < 0.02, f"{task}: the tool moved {settle * 1e3:.1f} mm in the hand when loaded"
    load(1000)                                                        # 2 s
    drift = np.linalg.norm(rel() - p0)
    d.xfrc_applied[b] = 0.0
    assert drift < 0.005, f"{task}: the tool drifted {drift * 1e3:.2f} mm in the hand under {force_n} N"
    assert np.linalg.norm(sim.task.object_state(sim)[datum] - start) < 0.02
    sim.close()

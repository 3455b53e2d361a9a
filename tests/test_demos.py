"""Scripted compliant demonstrators: they succeed, regulate force as documented, and label as documented."""

import mujoco
import numpy as np
import pytest
import torch

from admitdiff import keys
from admitdiff.demos import (DEMO_GAINS, DEMO_PHASE, DEMO_POINT, TRACE_KEYS, TRACE_LIMITS, DemoNoise,
                             make_sim, run_episode)
from admitdiff.sim.tasks import door as door_task
from admitdiff.sim.tasks import drawer as drawer_task

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def door_sim():
    sim = make_sim("door")
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def drawer_sim():
    sim = make_sim("drawer")
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def door_rec(door_sim):
    return run_episode("door", 11, sim=door_sim)


@pytest.fixture(scope="module")
def drawer_rec(drawer_sim):
    return run_episode("drawer", 11, sim=drawer_sim)


def _phase(rec, name):
    return rec.phase_mask(name)


def test_door_demo_succeeds_pressing_20_to_30_newtons(door_rec):
    rec = door_rec
    assert rec.success and rec.meta["info"]["finished"]
    assert rec.duration_s <= 12.0
    F = rec.steps[keys.ACTION][:, keys.ACTION_FORCE]       # (T, 3) labelled force, env on hand, world
    push = _phase(rec, "manipulate")
    # the palm holds the lever down while the door swings: the lever pushes the hand UP (F_z > 0)
    assert 20.0 <= F[push, 2].mean() <= 30.0
    assert rec.meta["info"]["steady_force_n"] == pytest.approx(F[push, 2][3:-2].mean())
    # the door resists the push: the environment pushes the hand back toward the robot (F_x < 0), a few N
    assert -8.0 < F[push, 0].mean() < -1.0
    # the handle was pressed past the unlatch angle before the door moved
    obj = rec.steps[keys.OBJECT_STATE]                     # (T, 4), door_task's layout
    first_open = np.flatnonzero(obj[:, door_task.HINGE_ANGLE] > 0.01)[0]
    assert obj[:first_open, door_task.HANDLE_ANGLE].max() >= 0.25
    assert rec.meta["info"]["final_object_state"][door_task.HINGE_ANGLE] > 0.3


def test_drawer_demo_pulls_with_a_steady_positive_reaction(drawer_rec):
    rec = drawer_rec
    assert rec.success and rec.meta["info"]["finished"]
    assert rec.duration_s <= 12.0
    pull = np.flatnonzero(_phase(rec, "manipulate"))[3:-2]    # skip the ramp-up and the stop
    Fx = rec.steps[keys.ACTION][pull, keys.ACTION_FORCE][:, 0]
    # pulling toward −X: the handle pulls the hand back toward +X (FORCE SIGN: env on hand) by 4-5 N,
    # the slide's dry friction (3.5-4.5 N) plus damping x speed; the paper's −4.5 N is the robot's force
    assert 3.5 <= Fx.mean() <= 6.0
    assert Fx.std() < 0.4
    p = rec.meta["params"]
    v = -np.diff(rec.steps[keys.EE_POS][pull, 0]).mean() / keys.POLICY_DT   # hand speed, m/s
    assert Fx.mean() == pytest.approx(p["slide_frictionloss_n"] + p["slide_damping_ns_per_m"] * v, abs=0.5)
    opening = rec.steps[keys.OBJECT_STATE][pull, drawer_task.OPENING]
    assert np.all(np.diff(opening) > 0)                   # it moves toward the robot all along the pull


@pytest.mark.parametrize("which", ["door", "drawer"])
def test_labels_follow_the_documented_convention(which, door_rec, drawer_rec):
    rec = {"door": door_rec, "drawer": drawer_rec}[which]
    s, T = rec.steps, rec.n_steps
    for key, dim in ((keys.EE_POS, 3), (keys.EE_ROT6D, 6), (keys.FINGERS, 16), (keys.WRENCH, 6),
                     (keys.ACTION, 28), (DEMO_POINT, 28), (DEMO_GAINS, 9), (TRACE_LIMITS, 4)):
        assert s[key].shape == (T, dim), key
    for key in TRACE_KEYS:
        assert s[key].shape == (T, keys.SUBSTEPS, 3), key
    assert s[DEMO_PHASE].shape == (T,)
    a = s[keys.ACTION]
    # pose label = the pose reached at the END of step t = the observation at the start of step t + 1
    np.testing.assert_array_equal(a[:-1, keys.ACTION_POS], s[keys.EE_POS][1:])
    np.testing.assert_array_equal(a[:-1, keys.ACTION_ROT6D], s[keys.EE_ROT6D][1:])
    np.testing.assert_array_equal(a[:-1, keys.ACTION_FORCE], s[keys.WRENCH][1:, :3])   # filtered, world
    np.testing.assert_array_equal(a[:, keys.ACTION_POS][-1], s[keys.TRACE_POS][-1, -1])
    # finger label = the commanded finger targets
    np.testing.assert_array_equal(a[:, keys.ACTION_FINGERS], s[DEMO_POINT][:, keys.ACTION_FINGERS])
    # the force label is a measurement, not the demonstrator's F_d: in contact they differ
    contact = np.abs(a[:, keys.ACTION_FORCE]).max(1) > 2.0
    assert contact.any()
    assert np.abs(a[contact, keys.ACTION_FORCE] - s[DEMO_POINT][contact, keys.ACTION_FORCE]).max() > 0.1
    # rotation6d labels are orthonormal column pairs
    r6 = a[:, keys.ACTION_ROT6D]
    np.testing.assert_allclose(np.linalg.norm(r6[:, :3], axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose((r6[:, :3] * r6[:, 3:]).sum(1), 0.0, atol=1e-9)
    # the gains recorded are the task's
    m, b, k = rec.meta["info"]["admittance"]["mass"], rec.meta["info"]["admittance"]["damping"], \
        rec.meta["info"]["admittance"]["stiffness"]
    np.testing.assert_array_equal(s[DEMO_GAINS][0], np.concatenate([m, b, k]))
    # phases appear in order
    ph = s[DEMO_PHASE]
    assert np.all(np.diff(ph) >= 0) and ph[0] == 0 and ph[-1] == len(rec.meta["info"]["phases"]) - 1


def test_record_feeds_the_episode_store(drawer_rec):
    from admitdiff.data import EpisodeMeta, validate_episode

    meta = EpisodeMeta(**drawer_rec.meta)
    assert meta.success and meta.task == "drawer" and set(meta.params) == set(drawer_rec.meta["params"])
    td = validate_episode({k: torch.as_tensor(v) for k, v in drawer_rec.steps.items()})
    assert td.batch_size[0] == drawer_rec.n_steps


def test_same_seed_same_episode_other_seed_other_episode(door_sim, door_rec):
    again = run_episode("door", 11, sim=door_sim)
    assert again.meta == door_rec.meta
    for k, v in door_rec.steps.items():
        np.testing.assert_array_equal(again.steps[k], v, err_msg=k)
    other = run_episode("door", 12, sim=door_sim, max_seconds=1.0)
    assert other.meta["params"] != door_rec.meta["params"]
    assert not np.array_equal(other.steps[DEMO_POINT], door_rec.steps[DEMO_POINT][:other.n_steps])


def test_noise_varies_the_demonstration_not_the_world(drawer_sim):
    a = run_episode("drawer", 4, sim=drawer_sim, max_seconds=1.5)
    b = run_episode("drawer", 4, sim=drawer_sim, max_seconds=1.5, noise=DemoNoise.none())
    assert a.meta["params"] == b.meta["params"]
    assert not np.allclose(a.steps[DEMO_POINT], b.steps[DEMO_POINT])


def test_point_hook_replaces_the_executed_point(drawer_sim):
    """A hook that holds every finger target at a posture the drawer demonstrator never commands early on
    (joint 0 at 0.6 rad, every other at 0): the record keeps the hooked points, and the simulated joint
    follows them, not the demonstrator (whose joint 0 ends the first 1.5 s at about 0.2 rad)."""
    target = np.zeros(keys.FINGER_DIM)
    target[0] = 0.6
    seen = []

    def hold_fingers(step, point, phase):
        seen.append(step)
        point[keys.ACTION_FINGERS] = target
        return point

    rec = run_episode("drawer", 4, sim=drawer_sim, max_seconds=1.5, point_hook=hold_fingers,
                      admittance_overrides={"stiffness": [3000.0, 100.0, 100.0]})
    plain = run_episode("drawer", 4, sim=drawer_sim, max_seconds=1.5)
    assert seen == list(range(rec.n_steps))
    assert np.array_equal(rec.steps[DEMO_POINT][:, keys.ACTION_FINGERS], np.tile(target, (rec.n_steps, 1)))
    reached = rec.steps[keys.FINGERS][-1, 0]
    assert abs(reached - 0.6) < 0.15 and abs(plain.steps[keys.FINGERS][-1, 0] - 0.6) > 0.3, reached
    assert rec.meta["info"]["admittance"]["stiffness"] == [3000.0, 100.0, 100.0]
    assert plain.meta["info"]["admittance"]["stiffness"] == [3000.0, 3000.0, 3000.0]   # conf/task/drawer.yaml
    with pytest.raises(ValueError, match="point_hook returned shape"):
        run_episode("drawer", 4, sim=drawer_sim, max_seconds=0.3, point_hook=lambda step, point, phase: point[:3])


def test_render_records_uint8_images_at_the_policy_rate():
    rec = run_episode("drawer", 0, render=True, max_seconds=0.3)
    img = rec.steps[keys.IMAGE_GLOBAL]
    assert img.dtype == np.uint8 and img.shape == (3, 3, 96, 96)
    assert img.std() > 5  # not a blank frame


def test_bad_requests_fail_loudly(door_sim):
    with pytest.raises(ValueError, match="choices"):
        run_episode("pour", 0)
    with pytest.raises(ValueError, match="seed"):
        run_episode("door", -1, sim=door_sim)
    with pytest.raises(ValueError, match="runs task 'door'"):
        run_episode("drawer", 0, sim=door_sim)
    with pytest.raises(ValueError, match="cameras"):
        run_episode("door", 0, sim=door_sim, render=True)
    with pytest.raises(ValueError, match="time_scale"):
        DemoNoise(time_scale=(1.2, 0.8))
    with pytest.raises(ValueError, match="pos_std_m"):
        DemoNoise(pos_std_m=float("nan"))


def test_draw_path_and_its_ink_are_visible_to_the_global_camera():
    """The target path's dots (5 mm squares: as discs they halved the frame rate) show at 96 px: the light-blue path
    changes a few pixels of the global frame against the bare board, and the dark ink changes more, around the
    same pixels (the policy can see the path and its progress)."""
    from admitdiff.sim.tasks.base import TaskSim
    from admitdiff.sim.tasks.draw import _INK_RGBA

    sim = TaskSim("draw", render=True, cameras=("global",))
    sim.reset(seed=0)
    m, dots = sim.model, sim.task.dot_geoms

    def frame():
        mujoco.mj_forward(m, sim.data)
        return sim.cameras.render(sim.data)["global"].astype(int)          # (3, 96, 96)

    shown = frame()
    m.geom_rgba[dots, 3] = 0.0                                              # the bare board
    bare = frame()
    m.geom_rgba[dots] = _INK_RGBA
    inked = frame()
    path_px = np.abs(shown - bare).max(axis=0) > 20                         # (96, 96)
    ink_px = np.abs(inked - bare).max(axis=0) > 20
    assert path_px.sum() >= 3 and ink_px.sum() >= 10, (path_px.sum(), ink_px.sum())
    assert (path_px & ~ink_px).sum() == 0                                   # the ink lies where the path is
    rows, cols = np.nonzero(ink_px)
    assert np.ptp(rows) <= 20 and np.ptp(cols) <= 20                        # one path 5-7 cm across, not noise

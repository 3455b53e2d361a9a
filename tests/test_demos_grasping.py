"""Scripted demonstrators of the grasping tasks: a fixed-seed episode of each succeeds through the admittance
executor, regulates its contact force through F_d (sign of ``admitdiff.keys``: env on hand), and is reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from admitdiff import keys
from admitdiff.demos import run_episode
from admitdiff.demos.base import DEMO_PHASE, DEMO_POINT, DemoNoise
from admitdiff.demos.grasping import GRASP_PHASES
from admitdiff.sim.tasks.base import TaskConfig

pytestmark = pytest.mark.mujoco

# task -> (seed, lowest and highest acceptable mean F_z (N, world, env on hand) during the force phase)
CASES = {"wipe": (0, 4.0, 10.0), "insertion": (0, 0.5, 4.0), "draw": (0, 1.0, 6.0)}


@pytest.fixture(scope="module")
def records(robot_models):
    return {t: run_episode(t, seed) for t, (seed, _, _) in CASES.items()}


@pytest.mark.parametrize("task", list(CASES))
def test_demonstration_succeeds(records, task):
    rec = records[task]
    info = rec.meta["info"]
    assert rec.success, f"{task}: failure={info['failure']} final={info['final_object_state']}"
    assert info["failure"] is None and info["finished"]
    assert info["phases"] == list(GRASP_PHASES)
    assert all(info["phase_steps"][ph] > 0 for ph in GRASP_PHASES), info["phase_steps"]
    assert rec.duration_s < TaskConfig.load(task).episode_seconds, "the demonstration ran into the time limit"
    assert info["demo_notes"]["lifted_m"] > 0.05, "the tool did not come up with the hand"


@pytest.mark.parametrize("task", list(CASES))
def test_contact_force_is_regulated_through_fd(records, task):
    """During the force phase the demonstrator asks for a pressing force (F_d_z > 0) and the labelled force is a
    push of the surface on the hand, F_z > 0, of the size asked for."""
    rec = records[task]
    _, lo, hi = CASES[task]
    ph = rec.steps[DEMO_PHASE]
    names = rec.meta["info"]["phases"]
    manip = ph == names.index("manipulate")
    fd = rec.steps[DEMO_POINT][manip][:, keys.ACTION_FORCE]            # (n, 3)
    f = rec.steps[keys.ACTION][manip][:, keys.ACTION_FORCE]            # (n, 3) labels: measured, filtered
    assert fd[:, 2].max() > 0.5 * lo and np.all(fd[:, 2] >= 0.0)
    level = fd[:, 2].max() if task != "insertion" else np.median(fd[fd[:, 2] > 0.1, 2])
    # at a steady F_d_z (not its ramps, not lifts; insertion: the search, since a plug sliding into the hole
    # meets no resistance until it seats)
    pressing = np.abs(fd[:, 2] - level) <= 0.1 * level
    assert pressing.sum() >= 5
    fz, fdz = f[pressing, 2].mean(), fd[pressing, 2].mean()
    assert lo <= fz <= hi, f"{task}: mean F_z {fz:.2f} N while F_d_z = {fdz:.2f} N"
    assert 0.5 * fdz <= fz <= 1.5 * fdz, f"{task}: mean F_z {fz:.2f} N is far from F_d_z = {fdz:.2f} N"
    # before any contact the demonstrator asks for no force
    reach = ph == names.index("reach")
    np.testing.assert_allclose(rec.steps[DEMO_POINT][reach][:, keys.ACTION_FORCE], 0.0)
    # labels follow the executed state: the next observation's wrench is this step's force label
    np.testing.assert_allclose(rec.steps[keys.ACTION][:-1, keys.ACTION_FORCE], rec.steps[keys.WRENCH][1:, :3])


def test_wipe_strokes_push_along_x(records):
    """Push strokes: while F_d_x is non-zero the point moves toward +X and F_d_x is the expected friction, < 0."""
    rec = records["wipe"]
    pts = rec.steps[DEMO_POINT]
    rubbing = np.abs(pts[:, keys.ACTION_FORCE][:, 0]) > 1e-6
    assert rubbing.sum() > 10
    assert np.all(pts[rubbing][:, keys.ACTION_FORCE][:, 0] < 0.0)
    dx = np.diff(pts[:, keys.ACTION_POS][:, 0])[rubbing[1:] & rubbing[:-1]]
    assert np.all(dx >= -1e-9) and dx.sum() > 0.05


@pytest.mark.parametrize("task, threshold", [("wipe", "erased_fraction"), ("draw", "inked_fraction")])
def test_task_progress_reads_the_share_done(records, task, threshold):
    """The evaluation's ``task_progress`` of wipe and draw is the share of the cells erased / dots inked: none at
    the first observation, rising, and at the end of a successful demonstration at least the fraction the
    task's own success check needs (conf/task/<task>.yaml); a draw episode cut at 6 s stays below it."""
    from admitdiff.evaluation.rollout import task_progress

    rec = records[task]
    progress = np.array([task_progress(task, o) for o in rec.steps[keys.OBJECT_STATE]])
    need = TaskConfig.load(task).params[threshold]
    assert progress[0] < 0.05 and np.all((progress >= 0) & (progress <= 1))
    assert progress[-1] >= need and task_progress(task, np.array(rec.meta["info"]["final_object_state"])) >= need
    assert np.all(np.diff(progress) >= -1e-9), "erased cells and inked dots stay so"
    if task == "draw":
        short = run_episode("draw", 0, max_seconds=6.0)
        assert not short.success and task_progress("draw", short.steps[keys.OBJECT_STATE][-1]) < need


def test_same_seed_same_demonstration(robot_models):
    """World and demonstrator noise both come from the seed: two runs of a short draw episode are identical."""
    a = run_episode("draw", 7, max_seconds=6.0)
    b = run_episode("draw", 7, max_seconds=6.0)
    assert a.meta["params"] == b.meta["params"]
    np.testing.assert_array_equal(a.steps[DEMO_POINT], b.steps[DEMO_POINT])
    np.testing.assert_array_equal(a.steps[keys.ACTION], b.steps[keys.ACTION])
    c = run_episode("draw", 7, max_seconds=6.0, noise=DemoNoise.none())
    assert not np.array_equal(a.steps[DEMO_POINT], c.steps[DEMO_POINT])

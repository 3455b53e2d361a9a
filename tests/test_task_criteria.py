"""Failure and success predicates with a time window are judged on a filtered force or on the fraction of the
window above the threshold, so contact chatter (single samples far from the rest) can neither make nor reset them.

The force the predicate sees is injected (the contact-force query for the insertion jam, the touch sensors'
readings for the wipe), so each case has an exact, hand-computed answer.
"""

from __future__ import annotations

import numpy as np
import pytest

from admitdiff.sim.tasks import insertion as insertion_mod
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks.base import TaskSim

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def insertion_sim(robot_models):
    sim = TaskSim("insertion", render=False, cameras=())
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def wipe_sim(robot_models):
    sim = TaskSim("wipe", render=False, cameras=())
    yield sim
    sim.close()


def _feed_jam(sim, monkeypatch, forces_n) -> bool:
    """Run the insertion task's 20 Hz jam check on ``forces_n`` (one value per check); return ``jammed``."""
    t = sim.task
    sim.reset(seed=3)
    seq = iter(forces_n)
    monkeypatch.setattr(insertion_mod.tools, "contact_force_between", lambda *a, **k: next(seq))
    for _ in range(len(forces_n) * insertion_mod._JAM_EVERY):   # physics_hook samples every _JAM_EVERY calls
        t.physics_hook(sim)
    return t.jammed


def test_jam_window_is_half_a_second_of_20hz_samples(insertion_sim):
    t = insertion_sim.task
    assert t.p["jam_force_n"] == 30.0 and t.p["jam_time_s"] == 0.5
    assert t._jam_steps == 10                       # 0.5 s / (25 steps x 2 ms)


def test_chattering_rim_contact_is_still_a_jam(insertion_sim, monkeypatch):
    """45 N with every fourth sample dropping to 20 N (contact chatter): 0.75 s of it is a jam. A count that one
    low sample restarts (the earlier rule) never gets to 10 samples in a row and misses it."""
    forces = [20.0 if i % 4 == 3 else 45.0 for i in range(15)]
    assert _feed_jam(insertion_sim, monkeypatch, forces)


def test_intermittent_pressing_is_not_a_jam(insertion_sim, monkeypatch):
    """Above the force only half of the time (7 of every 14 samples low): below JAM_FRACTION, no jam."""
    forces = [45.0 if i % 2 else 10.0 for i in range(30)]
    assert not _feed_jam(insertion_sim, monkeypatch, forces)


def test_a_jam_needs_most_of_the_window(insertion_sim, monkeypatch):
    """JAM_FRACTION = 0.8 of the 10-sample window: 7 samples (0.35 s) above the force then release is no jam,
    8 samples (0.4 s, 80 % of jam_time_s) is one."""
    assert insertion_mod.JAM_FRACTION == 0.8
    assert not _feed_jam(insertion_sim, monkeypatch, [45.0] * 7 + [0.0] * 10)
    assert _feed_jam(insertion_sim, monkeypatch, [45.0] * 8 + [0.0] * 2)


def test_a_plug_going_in_is_not_jammed(insertion_sim, monkeypatch):
    """Pressing hard while the depth rises by 1 mm across the window is progress, not a jam."""
    t = insertion_sim.task
    depths = iter(np.linspace(0.0, 0.002, 20))
    monkeypatch.setattr(type(t), "insertion_depth", lambda self, sim: float(next(depths)))
    monkeypatch.setattr(type(t), "success", lambda self, sim: False)
    assert not _feed_jam(insertion_sim, monkeypatch, [45.0] * 20)


def test_lowpass_alpha_matches_the_first_order_step_response():
    """After n steps of a unit step, y = 1 - (1 - a)^n; for dt << tau that is 1 - exp(-t / tau) (t = n dt)."""
    dt, fc = 0.002, 20.0
    a = tools.lowpass_alpha(fc, dt)
    tau = 1 / (2 * np.pi * fc)
    assert a == pytest.approx(dt / (tau + dt))
    y = 0.0
    for _ in range(20):
        y += a * (1.0 - y)
    assert y == pytest.approx(1 - np.exp(-20 * dt / tau), abs=0.02)


def _feed_wipe(sim, monkeypatch, readings) -> list[np.ndarray]:
    """Write each (4,) touch reading into sensordata, run the erase hook, record what it would erase."""
    t = sim.task
    sim.reset(seed=3)
    calls = []
    monkeypatch.setattr(t, "_erase", lambda s, pressed: calls.append(pressed.copy()))
    for r in readings:
        sim.data.sensordata[t._t0:t._t0 + 4] = r
        t.physics_hook(sim)
    return calls


def test_wipe_impulses_do_not_erase(wipe_sim, monkeypatch):
    """A rattling pad: single 2 ms spikes of 4 N on a quadrant (4x the 1 N quadrant threshold) every 20 ms.
    The 20 Hz low-pass (a ~ 0.2) sees a mean of 0.4 N and peaks of 4 a / (1 - (1 - a)^10) ~ 0.9 N; the raw
    readings would have erased 10 times."""
    spike = np.array([4.0, 0.0, 0.0, 0.0])
    readings = [spike if i % 10 == 0 else np.zeros(4) for i in range(100)]
    a = tools.lowpass_alpha(20.0, wipe_sim.model.opt.timestep)
    # closed form of the filter's peak just after a spike, in its periodic steady state
    peak = 4 * a / (1 - (1 - a) ** 10)
    assert peak < wipe_sim.task._thr                # the injected case is below the threshold after filtering
    assert _feed_wipe(wipe_sim, monkeypatch, readings) == []


def test_wipe_sustained_press_erases_on_the_pressed_quadrants(wipe_sim, monkeypatch):
    """1.5 N held on quadrants 0 and 2 (threshold 1 N): erasing starts once the filter passes 1 N, i.e. after
    n steps with 1.5 (1 - (1 - a)^n) >= 1, and only those quadrants are pressed."""
    t = wipe_sim.task
    a = tools.lowpass_alpha(20.0, wipe_sim.model.opt.timestep)
    n_first = int(np.ceil(np.log(1 - 1.0 / 1.5) / np.log(1 - a)))
    calls = _feed_wipe(wipe_sim, monkeypatch, [np.array([1.5, 0.0, 1.5, 0.0])] * 50)
    assert t._thr == pytest.approx(1.0)
    assert len(calls) == 50 - n_first + 1
    assert all(list(c) == [True, False, True, False] for c in calls)

"""Wrist pose mapping: clutch without jumps, scaling, workspace clamp, speed limits, tracking loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from admitdiff.teleop.wrist import WristMapConfig, WristMapper

EE_POS = np.array([0.45, 0.0, 0.30])
EE_QUAT = np.array([0.5 ** 0.5, 0.0, 0.5 ** 0.5, 0.0])   # fingers along world +x, palm down


def _wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def _angle(qa, qb) -> float:
    ra = Rotation.from_quat([qa[1], qa[2], qa[3], qa[0]])
    rb = Rotation.from_quat([qb[1], qb[2], qb[3], qb[0]])
    return float((ra * rb.inv()).magnitude())


def _free(**kw) -> WristMapper:
    base = dict(max_lin_speed=math.inf, max_ang_speed=math.inf)
    base.update(kw)
    return WristMapper(WristMapConfig(**base))


def test_engage_equals_robot_pose_and_follows_relative_motion():
    m = _free()
    hp, hq = np.array([1.0, 2.0, 3.0]), _wxyz(Rotation.from_rotvec([0.3, -0.2, 1.0]))
    t = m.engage(hp, hq, EE_POS, EE_QUAT)
    assert t.engaged
    np.testing.assert_allclose(t.pos, EE_POS)
    assert _angle(t.quat, EE_QUAT) < 1e-12
    t = m.update(hp, hq, 0.01)                                      # same tracker pose: no jump
    np.testing.assert_allclose(t.pos, EE_POS, atol=1e-12)
    assert _angle(t.quat, EE_QUAT) < 1e-9
    # relative motion: 5 cm along tracker x (identity calibration) and a 0.2 rad world-z turn
    rz = Rotation.from_rotvec([0, 0, 0.2])
    t = m.update(hp + [0.05, 0, 0], _wxyz(rz * Rotation.from_quat(np.r_[hq[1:], hq[0]])), 0.01)
    np.testing.assert_allclose(t.pos, EE_POS + [0.05, 0, 0], atol=1e-12)
    expect = rz * Rotation.from_quat(np.r_[EE_QUAT[1:], EE_QUAT[0]])
    assert _angle(t.quat, _wxyz(expect)) < 1e-9


def test_clutch_out_holds_and_reengage_has_no_jump():
    m = _free()
    hq = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    moved = m.update(np.array([0.1, 0, 0]), hq, 0.01).pos
    m.disengage()
    for p in ([0.3, 0, 0], [0.5, -0.4, 0.2]):                       # operator repositions the hand
        held = m.update(np.array(p), _wxyz(Rotation.from_rotvec([0.5, 0, 0])), 0.01)
        assert not held.engaged
        np.testing.assert_allclose(held.pos, moved)
    # the robot ended up slightly elsewhere (e.g. admittance); re-engage anchors at ITS pose
    robot_now = moved + [0.0, 0.002, -0.001]
    hp2, hq2 = np.array([0.5, -0.4, 0.2]), _wxyz(Rotation.from_rotvec([0.5, 0, 0]))
    t = m.engage(hp2, hq2, robot_now, EE_QUAT)
    np.testing.assert_allclose(t.pos, robot_now)
    t = m.update(hp2, hq2, 0.01)
    np.testing.assert_allclose(t.pos, robot_now, atol=1e-12)
    assert _angle(t.quat, EE_QUAT) < 1e-9
    t = m.update(hp2 + [0, 0, 0.01], hq2, 0.01)
    np.testing.assert_allclose(t.pos, robot_now + [0, 0, 0.01], atol=1e-12)


def test_motion_scaling_and_calibration_rotation():
    # tracker x -> robot y (a 90 deg turn about z), half-scale motion
    q_cal = _wxyz(Rotation.from_rotvec([0, 0, math.pi / 2]))
    m = _free(tracker_to_robot_quat=tuple(q_cal), pos_scale=0.5)
    hq = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    t = m.update(np.array([0.2, 0.0, 0.04]), hq, 0.01)
    np.testing.assert_allclose(t.pos - EE_POS, [0.0, 0.1, 0.02], atol=1e-12)


def test_calibrate_aligned_maps_hand_axes_onto_ee_axes():
    m = _free()
    hq = _wxyz(Rotation.from_rotvec([0.4, 1.1, -0.3]))             # the tracker's pose while aligned
    m.calibrate_aligned(hq, EE_QUAT)
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    # moving along the hand's own x axis moves the EE along ITS own x axis
    hand_x = Rotation.from_quat(np.r_[hq[1:], hq[0]]).apply([1, 0, 0])
    ee_x = Rotation.from_quat(np.r_[EE_QUAT[1:], EE_QUAT[0]]).apply([1, 0, 0])
    t = m.update(0.03 * hand_x, hq, 0.01)
    np.testing.assert_allclose(t.pos - EE_POS, 0.03 * ee_x, atol=1e-12)


def test_workspace_clamp():
    m = _free(workspace_lo=(0.2, -0.3, 0.05), workspace_hi=(0.7, 0.3, 0.5))
    hq = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    t = m.update(np.array([1.0, -1.0, -1.0]), hq, 0.01)
    np.testing.assert_allclose(t.pos, [0.7, -0.3, 0.05])
    assert t.clamped
    t = m.update(np.array([0.0, 0.0, 0.05]), hq, 0.01)            # back inside: follows again
    np.testing.assert_allclose(t.pos, EE_POS + [0, 0, 0.05], atol=1e-12)
    assert not t.clamped


def test_speed_limits_hold_per_update():
    v_max, w_max, dt = 0.25, 1.5, 0.02
    m = WristMapper(WristMapConfig(max_lin_speed=v_max, max_ang_speed=w_max))
    hq0 = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq0, EE_POS, EE_QUAT)
    far_p, far_q = np.array([0.2, 0.1, -0.1]), _wxyz(Rotation.from_rotvec([0, 0, 2.0]))
    prev_p, prev_q = EE_POS.copy(), EE_QUAT.copy()
    steps = 0
    for _ in range(200):
        t = m.update(far_p, far_q, dt)
        assert np.linalg.norm(t.pos - prev_p) <= v_max * dt + 1e-12
        assert _angle(t.quat, prev_q) <= w_max * dt + 1e-9
        if np.allclose(t.pos, prev_p) and _angle(t.quat, prev_q) < 1e-12:
            break
        prev_p, prev_q, steps = t.pos, t.quat, steps + 1
    # it still arrives: 0.245 m at 0.25 m/s and 2 rad at 1.5 rad/s take ceil(2 / 1.5 / dt) = 67 updates
    np.testing.assert_allclose(t.pos, EE_POS + far_p, atol=1e-9)
    assert steps == math.ceil(2.0 / (w_max * dt))


def test_exponential_smoothing_is_first_order():
    tau, dt = 0.1, 0.01
    m = _free(smoothing_tau=tau)
    hq = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    for k in range(1, 31):
        t = m.update(np.array([0.1, 0, 0]), hq, dt)
        np.testing.assert_allclose(t.pos[0] - EE_POS[0], 0.1 * (1 - math.exp(-k * dt / tau)), atol=1e-12)


def test_tracking_loss_holds_then_reanchors_without_jump():
    m = _free()
    hq = np.array([1.0, 0, 0, 0])
    m.engage(np.zeros(3), hq, EE_POS, EE_QUAT)
    held = m.update(np.array([0.02, 0, 0]), hq, 0.01).pos
    lost = m.update(np.full(3, np.nan), hq, 0.01)
    assert not lost.tracking and lost.engaged
    np.testing.assert_allclose(lost.pos, held)
    t = m.update(np.array([5.0, 5.0, 5.0]), hq, 0.01)              # re-localised far away
    np.testing.assert_allclose(t.pos, held, atol=1e-12)
    t = m.update(np.array([5.0, 5.01, 5.0]), hq, 0.01)
    np.testing.assert_allclose(t.pos, held + [0, 0.01, 0], atol=1e-12)


def test_bad_inputs_fail_loudly():
    with pytest.raises(ValueError, match="workspace"):
        WristMapConfig(workspace_lo=(0, 0, 0), workspace_hi=(1, -1, 1))
    with pytest.raises(ValueError, match="pos_scale"):
        WristMapConfig(pos_scale=0)
    m = WristMapper()
    with pytest.raises(RuntimeError, match="reset"):
        m.update(np.zeros(3), np.array([1.0, 0, 0, 0]), 0.01)
    m.reset(EE_POS, EE_QUAT)
    with pytest.raises(ValueError, match="unit"):
        m.engage(np.zeros(3), np.array([2.0, 0, 0, 0]), EE_POS, EE_QUAT)
    with pytest.raises(ValueError, match="dt"):
        m.update(np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        m.update(np.zeros(2), np.array([1.0, 0, 0, 0]), 0.01)

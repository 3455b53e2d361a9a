"""The device-agnostic teleop loop: clutch, wrist mapping, fingers from presets and from landmarks, feedback."""

from __future__ import annotations

import math
import os
import select
import time
import tty

import numpy as np
import pytest
import torch

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.teleop.devices import BUTTON_CLUTCH, DeviceReading, KeyboardDevice, ReplayDevice, StreamWriter, grasp_preset
from admitdiff.teleop.haptics import FrameDecoder, HapticsConfig, HapticsSender
from admitdiff.teleop.session import TeleopConfig, TeleopSession
from admitdiff.teleop.wrist import WristMapConfig, WristMapper

EE_POS = np.array([0.45, 0.0, 0.30])
EE_QUAT = np.array([0.5 ** 0.5, 0.0, 0.5 ** 0.5, 0.0])
DT = 0.1


def _session(device, **kw):
    wrist = WristMapper(WristMapConfig(max_lin_speed=math.inf, max_ang_speed=math.inf))
    return TeleopSession(device, wrist=wrist, **kw)


def test_keyboard_session_clutch_action_and_feedback():
    kb = KeyboardDevice(step_pos=0.005)
    s = _session(kb, config=TeleopConfig(finger_max_speed=math.inf))
    s.start(EE_POS, EE_QUAT)
    kb.feed("w", "w")                                                            # clutch out: ignored by the arm
    cmd = s.step(EE_POS, EE_QUAT, np.zeros(3), DT)
    assert not cmd.engaged
    np.testing.assert_allclose(cmd.ee_pos, EE_POS)
    kb.feed(" ")                                                                 # engage at the robot's pose
    cmd = s.step(EE_POS, EE_QUAT, np.zeros(3), DT)
    assert cmd.engaged
    np.testing.assert_allclose(cmd.ee_pos, EE_POS, atol=1e-12)
    kb.feed("w", "w", "w", "r", "2")
    cmd = s.step(EE_POS, EE_QUAT, np.array([0.0, 0.0, 10.0]), DT)
    np.testing.assert_allclose(cmd.ee_pos, EE_POS + [0.015, 0, 0.005], atol=1e-12)
    np.testing.assert_allclose(cmd.fingers, grasp_preset("power"))
    np.testing.assert_allclose(cmd.intensity, [0.5])                             # 10 N of 0-20 N
    a = cmd.action(force_d=np.array([0.0, 0.0, 10.0]))
    assert a.shape == (keys.ACTION_DIM,)
    np.testing.assert_allclose(a[keys.ACTION_POS], cmd.ee_pos)
    R = geo.rotation6d_to_matrix(torch.as_tensor(a[keys.ACTION_ROT6D]))
    np.testing.assert_allclose(R.numpy(), geo.quat_to_matrix(torch.as_tensor(EE_QUAT)).numpy(), atol=1e-12)
    np.testing.assert_allclose(a[keys.ACTION_FINGERS], grasp_preset("power"))
    np.testing.assert_allclose(a[keys.ACTION_FORCE], [0, 0, 10.0])
    kb.feed(" ", "s", "s")                                                       # clutch out: hold, fingers too
    cmd2 = s.step(EE_POS, EE_QUAT, np.zeros(3), DT)
    np.testing.assert_allclose(cmd2.ee_pos, cmd.ee_pos)
    kb.feed("1")
    np.testing.assert_allclose(s.step(EE_POS, EE_QUAT, np.zeros(3), DT).fingers, grasp_preset("power"))


def test_finger_speed_limit():
    kb = KeyboardDevice()
    s = _session(kb, config=TeleopConfig(finger_max_speed=2.0))
    s.start(EE_POS, EE_QUAT)
    kb.feed(" ", "2")
    cmd = s.step(EE_POS, EE_QUAT, np.zeros(3), DT)
    assert np.abs(cmd.fingers - grasp_preset("open")).max() <= 2.0 * DT + 1e-12


@pytest.mark.mujoco
def test_replayed_landmarks_drive_the_fingers(tmp_path):
    from admitdiff.sim.assets import AssetError, find_models
    from admitdiff.teleop.retarget import VectorRetargeter
    try:
        rt = VectorRetargeter(leap_xml=find_models().leap_xml)
    except AssetError as e:
        pytest.skip(f"robot models not available: {e}")
    q_true = rt.kin.random_q(1, torch.Generator().manual_seed(2), margin=0.3)
    lm = (rt.kin.landmarks(q_true) / rt.config.alpha)[0].numpy()
    path = tmp_path / "hand.jsonl"
    with StreamWriter(path) as w:
        for k in range(3):
            w.write(DeviceReading([0, 0, 0.01 * k], [1, 0, 0, 0], lm, {BUTTON_CLUTCH: True}, t=0.1 * k))
    # the haptics sender on a pty: the loop's feedback reaches the wire
    master, slave = os.openpty()
    tty.setraw(master)
    ticks = iter(np.arange(100.0, 200.0, DT))                                    # one loop period per call
    hs = HapticsSender(HapticsConfig(port=os.ttyname(slave), max_rate_hz=20.0), clock=lambda: next(ticks))
    s = _session(ReplayDevice(path), retargeter=rt, haptics=hs, config=TeleopConfig(finger_max_speed=math.inf))
    s.start(EE_POS, EE_QUAT)
    cmds = [s.step(EE_POS, EE_QUAT, np.array([0.0, 0.0, f]), DT) for f in (4.0, 8.0, 12.0)]
    assert all(c.hand_tracking and c.engaged for c in cmds)
    f_true = rt.robot_vectors(q_true)
    f_got = rt.robot_vectors(torch.as_tensor(cmds[-1].fingers)[None])
    assert torch.linalg.vector_norm(f_got - f_true, dim=-1).mean() < 2e-3
    np.testing.assert_allclose(cmds[-1].ee_pos, EE_POS + [0, 0, 0.02], atol=1e-12)
    end = s.step(EE_POS, EE_QUAT, np.zeros(3), DT)                                # replay exhausted
    assert end.quit
    dec, frames = FrameDecoder(), []
    deadline = time.monotonic() + 2.0
    while len(frames) < 4 and time.monotonic() < deadline:                       # the pty delivers in pieces
        if select.select([master], [], [], 0.05)[0]:
            frames += dec.feed(os.read(master, 4096))
    assert [f.duties for f in frames] == [(200,), (400,), (600,), (0,)]
    s.close()
    os.close(master)
    os.close(slave)

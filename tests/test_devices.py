"""Teleop devices: keyboard mapping, replay round-trip, grasp presets (by FK), hardware adapters' messages."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.teleop.devices import (BUTTON_CALIBRATE, BUTTON_CLUTCH, BUTTON_QUIT, GRASP_PRESETS,
                                      T265_FACING_ROBOT_X, DeviceReading, DeviceUnavailable, KeyboardDevice,
                                      LeapMotionDevice, QueueKeySource, ReplayDevice, SpaceMouseDevice,
                                      StreamWriter, T265Device, grasp_preset, open_device, read_stream)


def test_keyboard_key_to_motion_mapping():
    kb = KeyboardDevice(step_pos=0.01, step_rot=0.1)
    r0 = kb.read()
    np.testing.assert_allclose(r0.wrist_pos, 0.0)
    assert r0.buttons == {BUTTON_CLUTCH: False, BUTTON_QUIT: False, BUTTON_CALIBRATE: False}
    kb.feed("w", "w", "w", "a", "f", "x")                                       # x is unmapped: ignored
    np.testing.assert_allclose(kb.read().wrist_pos, [0.03, 0.01, -0.01], atol=1e-15)
    kb.feed("s", "d", "r")
    np.testing.assert_allclose(kb.read().wrist_pos, [0.02, 0.0, 0.0], atol=1e-15)
    kb.feed("j", "j", "i")                                                      # yaw +0.2, then pitch +0.1 (fixed axes)
    q = kb.read().wrist_quat
    expect = Rotation.from_rotvec([0, 0.1, 0]) * Rotation.from_rotvec([0, 0, 0.2])
    got = Rotation.from_quat([q[1], q[2], q[3], q[0]])
    assert (got * expect.inv()).magnitude() < 1e-12
    kb.feed(" ")
    assert kb.read().buttons[BUTTON_CLUTCH] is True
    kb.feed(" ", "c")
    r = kb.read()
    assert r.buttons[BUTTON_CLUTCH] is False and r.buttons[BUTTON_CALIBRATE] is True
    assert kb.read().buttons[BUTTON_CALIBRATE] is False                         # one-shot
    kb.feed("2")
    np.testing.assert_allclose(kb.read().finger_targets, grasp_preset("power"))
    kb.feed("q")
    assert kb.read().buttons[BUTTON_QUIT]


def test_glfw_keycodes_from_a_viewer_callback():
    src = QueueKeySource()
    kb = KeyboardDevice(source=src, step_pos=0.01)
    for code in (ord("W"), 32, 256):                                            # GLFW: 'W', space, escape
        src.push_glfw(code)
    r = kb.read()
    np.testing.assert_allclose(r.wrist_pos, [0.01, 0, 0])
    assert r.buttons[BUTTON_CLUTCH] and r.buttons[BUTTON_QUIT]


def test_replay_round_trip_with_lost_tracking(tmp_path):
    rng = np.random.default_rng(0)
    recs = []
    for k in range(5):
        kp = rng.normal(size=(21, 3)) * 0.05
        if k == 2:
            kp[:] = np.nan                                                      # tracking lost
        q = rng.normal(size=4)
        recs.append(DeviceReading(rng.normal(size=3), q / np.linalg.norm(q), kp if k != 4 else None,
                                  {BUTTON_CLUTCH: bool(k % 2)}, grasp_preset("tripod") if k == 4 else None, 0.1 * k))
    path = tmp_path / "stream.jsonl"
    with StreamWriter(path) as w:
        for r in recs:
            w.write(r)
    head = json.loads(path.read_text().splitlines()[0])
    assert head["format"] == "admitdiff-teleop-stream" and head["fingers"] == list(keys.FINGER_JOINTS)
    assert "NaN" not in path.read_text()                                        # strict JSON
    dev = ReplayDevice(path)
    back = [dev.read() for _ in recs]
    assert dev.done
    with pytest.raises(EOFError, match="5 records"):
        dev.read()
    for a, b in zip(recs, back):
        np.testing.assert_array_equal(a.wrist_pos, b.wrist_pos)
        np.testing.assert_array_equal(a.wrist_quat, b.wrist_quat)
        assert a.buttons == b.buttons and a.t == b.t
        if a.keypoints is None:
            assert b.keypoints is None
        else:
            np.testing.assert_array_equal(a.keypoints, b.keypoints)             # NaN == NaN here
        if a.finger_targets is not None:
            np.testing.assert_array_equal(a.finger_targets, b.finger_targets)


def test_replay_realtime_skips_to_the_latest_record(tmp_path):
    path = tmp_path / "s.jsonl"
    with StreamWriter(path) as w:
        for k in range(10):
            w.write(DeviceReading([k, 0, 0], [1, 0, 0, 0], t=0.1 * k))
    now = [50.0]
    dev = ReplayDevice(path, realtime=True, clock=lambda: now[0])
    assert dev.read().wrist_pos[0] == 0
    now[0] += 0.35
    assert dev.read().wrist_pos[0] == 3
    now[0] += 10
    assert dev.read().wrist_pos[0] == 9 and dev.done


def test_bad_stream_files_fail_loudly(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"format": "something-else"}\n')
    with pytest.raises(ValueError, match="admitdiff-teleop-stream"):
        read_stream(p)
    with StreamWriter(p) as w:
        w.write(DeviceReading([0, 0, 0], [1, 0, 0, 0]))
    with open(p, "a") as f:
        f.write('{"t": 1.0, "wrist_pos": [1, 2]}\n')
    with pytest.raises(ValueError, match=":3"):
        read_stream(p)


def test_reading_validates_shapes():
    with pytest.raises(ValueError, match=r"\(21, 3\)"):
        DeviceReading(np.zeros(3), [1, 0, 0, 0], keypoints=np.zeros((20, 3)))
    with pytest.raises(ValueError, match="FINGER_JOINTS"):
        DeviceReading(np.zeros(3), [1, 0, 0, 0], finger_targets=np.zeros(15))


@pytest.mark.parametrize("cls, module, hint", [
    (SpaceMouseDevice, "pyspacemouse", r"admitdiff\[hardware\]"),
    (T265Device, "pyrealsense2", r"admitdiff\[hardware\]"),
    (LeapMotionDevice, "leap", "leapc-python-bindings"),
])
def test_hardware_adapters_name_the_missing_sdk(cls, module, hint):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed here")
    with pytest.raises(DeviceUnavailable, match=rf"'{module}'.*{hint}"):
        cls()


def test_open_device_names_the_choices():
    with pytest.raises(ValueError, match="keyboard"):
        open_device("joystick")
    assert isinstance(open_device("keyboard"), KeyboardDevice)


def test_t265_calibration_constant_is_the_documented_rotation():
    R = geo.quat_to_matrix(torch.tensor(T265_FACING_ROBOT_X, dtype=torch.float64)).numpy()
    # T265 x right -> robot -y, y up -> robot +z, z backward -> robot -x
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], [-1, 0, 0], atol=1e-12)


# ---- presets, checked by the hand's own kinematics --------------------------------------------------------------
@pytest.fixture(scope="module")
def kin():
    from admitdiff.sim.assets import AssetError, find_models
    from admitdiff.teleop.retarget import LeapHandKinematics
    try:
        xml = find_models().leap_xml
    except AssetError as e:
        pytest.skip(f"robot models not available: {e}")
    return LeapHandKinematics(xml, points=("wrist", "if", "mf", "rf", "th", "if_pip", "mf_pip"))


def _tips(kin, name, **kw):
    p = kin.points(torch.as_tensor(grasp_preset(name, **kw))[None])[0].numpy()
    return dict(zip(kin.point_names, p))


@pytest.mark.mujoco
def test_presets_are_within_limits_and_have_their_shapes(kin):
    lo, hi = kin.lower.numpy(), kin.upper.numpy()
    for name in GRASP_PRESETS:
        q = grasp_preset(name)
        assert set(GRASP_PRESETS[name]) == set(keys.FINGER_JOINTS)
        assert ((q >= lo) & (q <= hi)).all(), name
    power = GRASP_PRESETS["power"]
    for f in ("if", "mf", "rf"):                                                # the design notes' cage grasp
        assert (power[f"{f}_mcp"], power[f"{f}_rot"], power[f"{f}_pip"], power[f"{f}_dip"]) == (1.0, 0.0, 1.3, 1.7)
    assert all(power[j] == 0.0 for j in keys.FINGER_JOINTS if j.startswith("th_"))
    np.testing.assert_allclose(grasp_preset("power", tighten=0.15)[keys.FINGER_JOINTS.index("if_pip")], 1.45)
    assert grasp_preset("power", tighten=0.15)[keys.FINGER_JOINTS.index("if_rot")] == 0.0

    p = _tips(kin, "power")
    for f in ("if", "mf", "rf"):                                                # curled back under the palm
        assert p[f][2] < -0.04 and p[f][0] < 0.0
    t = _tips(kin, "tripod")
    sides = [np.linalg.norm(t[a] - t[b]) for a, b in (("th", "if"), ("th", "mf"), ("if", "mf"))]
    assert all(0.015 < s < 0.035 for s in sides), sides
    assert max(t["th"][2], t["if"][2], t["mf"][2]) < -0.1                       # meet well below the palm
    h = _tips(kin, "hook")
    for f in ("if", "mf"):
        assert h[f][2] < -0.05 and h[f][0] < h[f"{f}_pip"][0]                   # tip curled back past the pip
    assert h["rf"][0] > 0.12                                                    # ring stays straight
    fl = _tips(kin, "flat")
    assert abs(fl["th"][2] - fl["if"][2]) < 0.01 and 0.02 < fl["th"][1] - fl["if"][1] < 0.06
    o = _tips(kin, "open")
    assert o["th"][1] > 0.1 and math.isclose(o["if"][2], o["rf"][2], abs_tol=1e-9)
    with pytest.raises(KeyError, match="tripod"):
        grasp_preset("fist")

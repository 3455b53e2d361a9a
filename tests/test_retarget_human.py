"""Retargeting on human-shaped input: the human hand model, the scale calibration, a known answer through
the model, the escape restart's guarantee, and the teleop session's calibration step."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from admitdiff.teleop.calibrate import ScaleCalibrator, open_hand, robot_open_reach, scale_from_open_hand
from admitdiff.teleop.human_hand import (ANGLE_NAMES, HandGeometry, HumanHand, camera_motion, couple, human_sequence,
                                         key_pose, landmarks_from_leap)
from admitdiff.teleop.retarget import (LeapHandKinematics, RetargetConfig, VectorRetargeter,
                                       hand_frame_from_landmarks)
from admitdiff.teleop.retarget_eval import kabsch_residual

pytestmark = pytest.mark.mujoco

TIPS = ("wrist", "th", "if", "mf", "rf")


@pytest.fixture(scope="module")
def kin():
    from admitdiff.sim.assets import AssetError, find_models
    try:
        return LeapHandKinematics(find_models().leap_xml, points=RetargetConfig().points)
    except AssetError as e:
        pytest.skip(f"robot models not available: {e}")


def _tips(kin, q) -> np.ndarray:
    """(T, 5, 3) m: wrist point and the 4 fingertips of the LEAP at q, palm frame."""
    k = LeapHandKinematics.__new__(LeapHandKinematics)
    k.__dict__.update(kin.__dict__)
    k.set_points(TIPS)
    return k.points(np.asarray(q)).numpy()


def _through(presets: list[str], hold: int, move: int, lead: int) -> np.ndarray:
    """(T, 16) rad: LEAP grasp presets joined by minimum-jerk moves, ``lead`` frames of the first pose."""
    from admitdiff.teleop.devices import grasp_preset
    q = [grasp_preset(p) for p in presets]
    out = [q[0]] * lead
    for a, b in zip(q[:-1], q[1:]):
        s = np.arange(1, move + 1) / move
        s = (s ** 3 * (10 - 15 * s + 6 * s * s))[:, None]
        out += list(a + s * (b - a)) + [b] * hold
    return np.asarray(out)


# ---- the human hand model ------------------------------------------------------------------------------------
def test_human_hand_layout_frame_and_couplings():
    hand = HumanHand()
    flat = hand.landmarks(np.zeros(len(ANGLE_NAMES)))
    R, ok = hand_frame_from_landmarks(torch.as_tensor(flat[None]))
    assert bool(ok[0])
    np.testing.assert_allclose(R[0].numpy(), np.eye(3), atol=1e-12)            # the model's frame is the hand frame
    assert np.isclose(np.linalg.norm(flat[12]), 0.185, atol=1e-3)               # adult wrist -> middle tip
    assert flat[4, 1] > 0.05 and flat[8, 1] > flat[12, 1] > flat[16, 1] > flat[20, 1]   # thumb +y, index..pinky
    fist = hand.landmarks(key_pose("fist"))
    assert (fist[[8, 12, 16, 20], 2] < -0.01).all()                             # flexion closes toward -z (palm)
    assert (fist[[8, 12, 16, 20], 0] < fist[[6, 10, 14, 18], 0]).all()          # tips curled back past the PIPs
    a = couple(np.r_[np.zeros(16), np.zeros(4)] + np.r_[[0, 0.5, 0.9, 0.0] * 4, [0.0] * 4])
    assert np.allclose(a[3::4][:4], 0.6)                                        # DIP = 2/3 PIP
    pinch = hand.landmarks(key_pose("pinch"))
    assert np.linalg.norm(pinch[4] - pinch[8]) < 0.025                          # the pinch closes the gap
    small = HumanHand(HandGeometry.adult(0.16))
    np.testing.assert_allclose(small.reach(), hand.reach() * 0.16 / 0.185)


def test_inverse_kinematics_reaches_what_the_hand_can_reach():
    hand = HumanHand()
    rng = np.random.default_rng(0)
    a_true = couple(rng.uniform(hand.lower, hand.upper, size=(20, 20)) * 0.6, pinky=False)
    tips = hand.landmarks(a_true)
    a, res = hand.fit_tips({"index": tips[:, 8], "middle": tips[:, 12]}, key_pose("open"))
    assert max(res["index"].max(), res["middle"].max()) < 1e-5                  # m
    far = {"index": np.array([[0.5, 0.0, 0.0]])}                                 # out of reach: a residual says so
    assert hand.fit_tips(far, key_pose("open"))[1]["index"][0] > 0.2


# ---- scale calibration ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("hand_length", [0.16, 0.185, 0.21])
def test_calibrated_scale_of_adult_hands_within_5_percent(kin, hand_length):
    """The operator's open hand (noisy, in a moving camera frame) gives robot reach / human reach."""
    hand = HumanHand(HandGeometry.adult(hand_length))
    s_true = robot_open_reach(kin).mean() / hand.reach()[:3].mean()
    seq = human_sequence(30, seed=3, hand=hand, open_s=3.0)
    cal = ScaleCalibrator(robot_open_reach(kin))
    for lm in seq.landmarks[:90]:
        if cal.add(lm, 1 / 30):
            break
    assert cal.alpha is not None, cal.reason
    assert abs(cal.alpha / s_true - 1) < 0.05, (cal.alpha, s_true)
    assert abs(1.24 / s_true - 1) > 0.05 or hand_length == 0.185                # a fixed constant would not do


def test_calibration_refuses_a_closed_hand(kin):
    hand = HumanHand()
    fist = np.repeat(hand.landmarks(key_pose("power"))[None], 120, axis=0)
    assert not open_hand(fist).any()
    assert math.isnan(scale_from_open_hand(fist, robot_open_reach(kin))[0])
    cal = ScaleCalibrator(robot_open_reach(kin))
    for lm in fist:
        cal.add(lm, 0.2)
    assert cal.done and cal.alpha is None and "open-hand frames" in cal.reason


# ---- a known answer through the human hand model ---------------------------------------------------------------
@pytest.fixture(scope="module")
def leap_driven(kin):
    """LEAP joint angles through the task presets -> human-model landmarks with the LEAP's tips / 1.35."""
    s_true = 1.35
    q_true = _through(["open", "power", "open", "tripod", "hook", "flat", "open"], hold=5, move=20, lead=90)
    hand = HumanHand(HandGeometry.matching_leap(kin, s_true))
    lm, _, _ = landmarks_from_leap(q_true, kin, s_true, hand)
    return s_true, q_true, lm


def test_known_answer_noise_free_is_recovered(kin, leap_driven):
    """Without noise and without the smoothness lag (beta = 0) the LEAP's own tips come back to ~0.1 mm."""
    s_true, q_true, lm = leap_driven
    rt = VectorRetargeter(RetargetConfig(alpha=s_true, beta=0.0), kinematics=kin)
    rt.reset()
    q = np.stack([rt.retarget(x).q.numpy() for x in lm[90:]])
    err = np.linalg.norm(_tips(kin, q)[:, 1:] - _tips(kin, q_true[90:])[:, 1:], axis=-1)
    assert err.mean() < 0.5e-3 and err.max() < 3e-3, (err.mean(), err.max())


def test_known_answer_noisy_moving_camera_calibrated_scale(kin, leap_driven):
    """1-2 mm noise, a moving camera, alpha calibrated from the first 3 s (open hand), default config:
    alpha within 5 % of the known scale and the fingertips within 4 mm (mean, 6 mm p90) after a rigid
    alignment (the frame estimated from noisy landmarks is off by a few degrees)."""
    s_true, q_true, lm = leap_driven
    rng = np.random.default_rng(7)
    R, p = camera_motion(len(lm), 30.0, rng)
    sigma = rng.uniform(1.0, 2.0, size=21) * 1e-3
    cam = lm @ R.transpose(0, 2, 1) + p[:, None] + sigma[None, :, None] * rng.standard_normal(lm.shape)
    cal = ScaleCalibrator(robot_open_reach(kin))
    for x in cam[:90]:
        cal.add(x, 1 / 30)
    assert cal.alpha is not None and abs(cal.alpha / s_true - 1) < 0.05, cal.reason
    rt = VectorRetargeter(RetargetConfig(alpha=cal.alpha), kinematics=kin)
    rt.reset()
    q = np.stack([rt.retarget(x).q.numpy() for x in cam[90:]])
    err = kabsch_residual(_tips(kin, q), _tips(kin, q_true[90:]))[:, 1:]
    assert err.mean() < 4e-3 and np.percentile(err, 90) < 6e-3, (err.mean(), np.percentile(err, 90))
    wrong = kabsch_residual(_tips(kin, np.zeros_like(q)), _tips(kin, q_true[90:]))[:, 1:]
    assert wrong.mean() > 3 * err.mean()                                         # the bound is not trivial


# ---- the escape restart never makes a frame worse --------------------------------------------------------------
def test_escape_never_worse_than_the_warm_solve(kin):
    """Property over seeded random frames: from the same state, retarget() (warm solve + possible restart)
    ends with a vector error <= the plain warm-started solve of the same frame, row by row."""
    rt = VectorRetargeter(RetargetConfig(escape_error=0.004), kinematics=kin)
    g = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    tried = accepted = 0
    for trial in range(12):
        B = 16
        q_prev = kin.random_q(B, g, margin=0.05).numpy()
        step = [0.05, 0.3, 1.0, 3.0][trial % 4]                                  # small moves to unrelated poses
        q_next = np.clip(q_prev + step * rng.standard_normal(q_prev.shape), kin.lower.numpy(), kin.upper.numpy())
        lm = kin.landmarks(q_next).numpy() / rt.config.alpha
        lm += rng.uniform(0, 3e-3) * rng.standard_normal(lm.shape)              # noise: unreachable targets too
        targets = rt.config.alpha * rt.human_vectors(lm)[0]
        _, err_warm, _ = rt.solve(targets, q_prev)                               # the warm solve alone
        rt.reset(q_prev, warm=True)
        res = rt.retarget(lm)
        assert bool(res.tracking.all())
        assert (res.vector_error.numpy() <= err_warm.numpy() + 1e-12).all()
        tried, accepted = tried + rt.escape_tries, accepted + rt.escapes
    assert tried > 20 and accepted > 5                                            # the restart did run and win


def test_escape_only_on_a_jump_not_on_a_steady_high_error(kin):
    """A stream whose error is high but steady (the robot cannot copy the pose) does not restart."""
    hand = HumanHand(HandGeometry.adult(0.185))
    seq = human_sequence(40, seed=1, hand=hand, poses=("open",), jitter=0.0)   # open, noisy, moving camera
    lm = seq.landmarks                                                          # at alpha 1.6: out of reach
    rt = VectorRetargeter(RetargetConfig(alpha=1.6), kinematics=kin)
    rt.reset()
    errs = [float(rt.retarget(x).vector_error[0]) for x in lm]
    assert min(errs[1:]) > rt.config.escape_error                                # above the old threshold ...
    assert rt.escape_tries == 0                                                   # ... yet never re-solved


# ---- the teleop session calibrates the scale first -------------------------------------------------------------
def test_session_calibrates_the_scale_then_retargets(kin):
    from admitdiff.teleop.devices import BUTTON_CLUTCH, DeviceReading, ReplayDevice, grasp_preset
    from admitdiff.teleop.session import TeleopConfig, TeleopSession

    hand = HumanHand(HandGeometry.adult(0.17))
    s_true = robot_open_reach(kin).mean() / hand.reach()[:3].mean()
    seq = human_sequence(40, seed=5, hand=hand, open_s=2.5, poses=("power",))
    frames = [DeviceReading(np.zeros(3), np.array([1.0, 0, 0, 0]), lm, {BUTTON_CLUTCH: True}, t=k / 30)
              for k, lm in enumerate(seq.landmarks)]

    class Frames(ReplayDevice):
        def __init__(self):
            self._it = iter(frames)

        def read(self):
            try:
                return next(self._it)
            except StopIteration:
                raise EOFError from None

        def close(self):
            pass

    rt = VectorRetargeter(kinematics=kin)
    s = TeleopSession(Frames(), retargeter=rt, config=TeleopConfig(calibrate_scale=True, finger_max_speed=math.inf))
    s.start(np.array([0.4, 0.0, 0.3]), np.array([1.0, 0, 0, 0]))
    cmds = [s.step(np.array([0.4, 0.0, 0.3]), np.array([1.0, 0, 0, 0]), np.zeros(3), 1 / 30) for _ in frames]
    calibrating = [c.info["calibrating"] for c in cmds]
    n = calibrating.index(False)
    assert 55 <= n <= 75                                                          # ~2 s of open hand at 30 Hz
    assert all(np.array_equal(c.fingers, grasp_preset("open")) for c in cmds[:n])   # fingers held meanwhile
    assert s.hand_scale is not None and abs(s.hand_scale / s_true - 1) < 0.05
    assert rt.config.alpha == s.hand_scale and cmds[-1].info["hand_scale"] == s.hand_scale
    assert not np.array_equal(cmds[-1].fingers, grasp_preset("open"))           # then the power grasp follows

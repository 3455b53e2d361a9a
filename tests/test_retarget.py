"""Vector retargeting onto the LEAP hand: kinematics against MuJoCo, the paper's cost, limits, smoothness."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from admitdiff import keys
from admitdiff.teleop.retarget import (FINGERTIP_OFFSETS, POINT_LANDMARKS, LeapHandKinematics, RetargetConfig,
                                       VectorRetargeter, hand_frame_from_landmarks, leap_kinematics_mjcf)

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def leap_xml():
    from admitdiff.sim.assets import AssetError, find_models
    try:
        return find_models().leap_xml
    except AssetError as e:
        pytest.skip(f"robot models not available: {e}")


@pytest.fixture(scope="module")
def kin(leap_xml):
    return LeapHandKinematics(leap_xml, points=tuple(POINT_LANDMARKS))


@pytest.fixture(scope="module")
def retargeter(leap_xml):
    return VectorRetargeter(RetargetConfig(), leap_xml=leap_xml)


def _smooth_sequence(kin, n_keys: int, frames_per_key: int, seed: int, batch: int = 1) -> torch.Tensor:
    """(T, B, 16) cosine blends between random key poses (0.2 rad inside the limits)."""
    g = torch.Generator().manual_seed(seed)
    keyq = kin.random_q(n_keys * batch, g, margin=0.2).reshape(n_keys, batch, -1)
    out = []
    for k in range(n_keys - 1):
        for f in range(frames_per_key):
            w = 0.5 - 0.5 * math.cos(math.pi * f / frames_per_key)
            out.append(keyq[k] * (1 - w) + keyq[k + 1] * w)
    return torch.stack(out)


# ---- kinematics --------------------------------------------------------------------------------------------
def test_fk_matches_mujoco_on_the_unmodified_file(leap_xml, kin):
    """pytorch-kinematics on the preprocessed string == MuJoCo on the cached file (palm at the origin)."""
    import mujoco
    m = mujoco.MjModel.from_xml_path(str(leap_xml))
    d = mujoco.MjData(m)
    q = kin.random_q(5, torch.Generator().manual_seed(3))
    kin_tips = LeapHandKinematics(leap_xml, points=("if", "mf", "rf", "th", "if_dip", "th_ip"))
    ours = kin_tips.points(q).numpy()                                         # (5, 6, 3)
    for b in range(q.shape[0]):
        d.qpos[:] = 0
        d.qpos[3] = 1.0                                                       # free joint: identity at origin
        for name, val in zip(keys.FINGER_JOINTS, q[b].tolist()):
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = val
        mujoco.mj_kinematics(m, d)
        R_palm = d.xmat[m.body("palm").id].reshape(3, 3)                      # the file's palm quat "0 1 0 0"
        p_palm = d.xpos[m.body("palm").id]
        ref = []
        for body in ("if_ds", "mf_ds", "rf_ds", "th_ds"):
            bid = m.body(body).id
            ref.append(d.xmat[bid].reshape(3, 3) @ np.asarray(FINGERTIP_OFFSETS[body]) + d.xpos[bid])
        ref += [d.xpos[m.body("if_ds").id], d.xpos[m.body("th_ds").id]]
        ref_palm = (np.asarray(ref) - p_palm) @ R_palm                         # world -> palm frame
        np.testing.assert_allclose(ours[b], ref_palm, rtol=0, atol=1e-7)   # 0.1 um (quat normalisation)


def test_jacobian_matches_finite_differences(kin):
    q = kin.random_q(4, torch.Generator().manual_seed(0))
    _, J = kin.points_and_jacobian(q)
    eps = 1e-6
    for j in range(16):
        dq = torch.zeros_like(q)
        dq[:, j] = eps
        num = (kin.points(q + dq) - kin.points(q - dq)) / (2 * eps)
        assert torch.allclose(J[..., j], num, atol=1e-8), keys.FINGER_JOINTS[j]


def test_palm_frame_axes_as_documented(kin):
    """Fingers extend along palm +x and close toward -z; index on +y of the ring finger; thumb on +y at q=0."""
    names = kin.point_names
    P = lambda q: dict(zip(names, kin.points(q)[0]))                          # noqa: E731
    z = torch.zeros(1, 16, dtype=torch.float64)
    p0 = P(z)
    for tip in ("if", "mf", "rf"):
        assert p0[tip][0] - p0["wrist"][0] > 0.2                              # extended along +x
        q = z.clone()
        q[0, keys.FINGER_JOINTS.index(f"{tip}_mcp")] = 0.5
        d = P(q)[tip] - p0[tip]
        assert d[2] < -0.05 and abs(d[1]) < 1e-5                              # closing: toward -z, in the x-z plane
    assert p0["if"][1] > p0["mf"][1] > p0["rf"][1]
    assert p0["th"][1] > 0.1
    # the synthetic landmarks give the identity hand frame: human and robot axes coincide
    R, ok = hand_frame_from_landmarks(kin.landmarks(z))
    assert bool(ok.all())
    torch.testing.assert_close(R[0], torch.eye(3, dtype=torch.float64), atol=1e-3, rtol=0)


def test_fingertip_offsets_sit_on_the_tip_pad(leap_xml):
    """The offset lies in the tip mesh's box, within 1 mm of its palmar (-x) face and 5 mm of its distal end."""
    import mujoco
    m = mujoco.MjModel.from_xml_path(str(leap_xml))
    for body, geom in (("mf_ds", "mf_tip"), ("rf_ds", "rf_tip"), ("th_ds", "th_tip")):
        gid = m.geom(geom).id
        mid = m.geom_dataid[gid]
        v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[gid])
        vb = v @ R.reshape(3, 3).T + m.geom_pos[gid]                           # body frame
        off = np.asarray(FINGERTIP_OFFSETS[body])
        assert (off >= vb.min(0)).all() and (off <= vb.max(0)).all(), body
        assert off[0] - vb[:, 0].min() < 1e-3
        assert off[1] - vb[:, 1].min() < 5e-3
    assert FINGERTIP_OFFSETS["if_ds"] == FINGERTIP_OFFSETS["mf_ds"]          # ignores the spurious if_tip pos


def test_kinematics_xml_leaves_the_file_alone_and_drops_the_free_joint(leap_xml):
    before = leap_xml.read_bytes()
    xml = leap_kinematics_mjcf(leap_xml)
    assert leap_xml.read_bytes() == before
    assert "freejoint" not in xml and 'type="free"' not in xml
    assert all(f'{t}_tip_site' in xml for t in keys.FINGERTIPS)


# ---- the paper's cost ----------------------------------------------------------------------------------------
def test_random_poses_are_recovered_within_5mm(retargeter):
    """v = f(q_true) / alpha from 100 random poses within limits -> retargeted vectors within 5 mm on average."""
    rt = retargeter
    q_true = rt.kin.random_q(100, torch.Generator().manual_seed(11))
    lm = rt.kin.landmarks(q_true) / rt.config.alpha
    rt.reset(batch=100)
    res = rt.retarget(lm)
    target = rt.config.alpha * rt.human_vectors(lm)[0]
    err = torch.linalg.vector_norm(rt.robot_vectors(res.q) - target, dim=-1)  # (100, 7) m
    assert bool(res.tracking.all())
    assert err.mean() < 5e-3
    assert torch.allclose(res.vector_error, err.mean(-1))
    # joint limits hold exactly
    assert bool(((res.q >= rt.lower) & (res.q <= rt.upper)).all())


def test_joint_limits_hold_for_unreachable_hands(retargeter):
    rt = retargeter
    g = torch.Generator().manual_seed(5)
    rt.reset(batch=16)
    for _ in range(5):
        lm = torch.randn(16, 21, 3, generator=g, dtype=torch.float64) * 0.3   # nonsense, far out of reach
        q = rt.retarget(lm).q
        assert bool(((q >= rt.lower) & (q <= rt.upper)).all())
        assert bool(torch.isfinite(q).all())


def test_streaming_tracks_a_smooth_motion_with_default_beta(retargeter):
    rt = retargeter
    seq = _smooth_sequence(rt.kin, 3, 25, seed=2, batch=4)                    # (50, 4, 16)
    rt.reset(seq[0])
    errs = []
    for qt in seq:
        res = rt.retarget(rt.kin.landmarks(qt) / rt.config.alpha)
        errs.append(res.vector_error)
    assert torch.stack(errs).mean() < 5e-3


def test_escape_leaves_a_wrong_basin(leap_xml):
    """Warm-starting from unrelated poses strands many rows in local minima; the restart rescues them."""
    kin = LeapHandKinematics(leap_xml)
    g = torch.Generator().manual_seed(21)
    a, b = kin.random_q(40, g), kin.random_q(40, g)
    errs = {}
    for name, esc in (("plain", None), ("escape", 0.008)):
        rt = VectorRetargeter(RetargetConfig(beta=0.0, escape_error=esc), kinematics=kin)
        rt.reset(batch=40)
        rt.retarget(kin.landmarks(a) / rt.config.alpha)                       # cold frame at poses a
        res = rt.retarget(kin.landmarks(b) / rt.config.alpha)                 # warm frame, far away
        errs[name] = res.vector_error
        if esc is not None:
            assert rt.escapes > 0
    assert (errs["plain"] > 0.008).sum() >= 5                                # the failure is real
    assert errs["escape"].mean() < 5e-3 and errs["escape"].mean() < 0.3 * errs["plain"].mean()


def test_beta_smooths_a_noisy_sequence(leap_xml):
    """Same noisy keypoints: beta > 0 gives smaller frame-to-frame joint jumps than beta = 0."""
    kin = LeapHandKinematics(leap_xml)
    rough = VectorRetargeter(RetargetConfig(beta=0.0), kinematics=kin)
    smooth = VectorRetargeter(RetargetConfig(beta=4e-3), kinematics=kin)
    seq = _smooth_sequence(kin, 3, 20, seed=7, batch=6)                       # (40, 6, 16)
    g = torch.Generator().manual_seed(8)
    frames = [kin.landmarks(q) / rough.config.alpha + 0.003 * torch.randn(6, 21, 3, generator=g, dtype=torch.float64)
              for q in seq]                                                   # 3 mm tracking noise
    jumps = {}
    for name, rt in (("rough", rough), ("smooth", smooth)):
        rt.reset(seq[0])
        qs = torch.stack([rt.retarget(f).q for f in frames])                  # (T, 6, 16)
        jumps[name] = (qs[1:] - qs[:-1]).abs().mean().item()
    assert jumps["smooth"] < 0.7 * jumps["rough"], jumps


# ---- tracking loss, layout, frames ------------------------------------------------------------------------------
def test_nan_keypoints_hold_the_last_solution_and_flag(retargeter):
    rt = retargeter
    q_true = rt.kin.random_q(1, torch.Generator().manual_seed(4), margin=0.3)
    lm = (rt.kin.landmarks(q_true) / rt.config.alpha)[0]
    rt.reset()
    q1 = rt.retarget(lm).q.clone()
    lost = lm.clone()
    lost[8] = float("nan")                                                    # index tip not tracked
    res = rt.retarget(lost)
    assert not bool(res.tracking[0]) and torch.equal(res.q, q1) and bool(torch.isnan(res.vector_error).all())
    assert int(rt.lost_frames[0]) == 1
    res = rt.retarget(torch.full((21, 3), float("nan"), dtype=torch.float64))
    assert torch.equal(res.q, q1) and int(rt.lost_frames[0]) == 2
    back = rt.retarget(lm)
    assert bool(back.tracking[0]) and int(rt.lost_frames[0]) == 0 and back.vector_error[0] < 1e-3


def test_wrong_keypoint_count_names_the_layout(retargeter):
    with pytest.raises(ValueError, match=r"21.*MediaPipe"):
        retargeter.retarget(np.zeros((20, 3)))
    with pytest.raises(ValueError, match="MediaPipe"):
        retargeter.retarget(np.zeros((2, 21, 2)))


def test_landmarks_in_any_tracker_frame_give_the_same_joints(retargeter):
    """input_frame='estimate' rebuilds the hand frame from landmarks 0, 5, 9, 17: a rigid motion changes nothing."""
    from scipy.spatial.transform import Rotation
    rt = retargeter
    q_true = rt.kin.random_q(3, torch.Generator().manual_seed(9), margin=0.3)
    lm = rt.kin.landmarks(q_true) / rt.config.alpha                           # (3, 21, 3) hand frame
    R = torch.as_tensor(Rotation.random(3, random_state=1).as_matrix())       # (3, 3, 3)
    moved = lm @ R.transpose(1, 2) + torch.tensor([0.3, -0.2, 0.9], dtype=torch.float64)
    v0, ok0 = rt.human_vectors(lm)
    v1, ok1 = rt.human_vectors(moved)
    assert bool(ok0.all() and ok1.all())
    torch.testing.assert_close(v0, v1, atol=1e-12, rtol=0)
    v2, _ = rt.human_vectors(moved, hand_rot=R)                               # a given wrist frame
    torch.testing.assert_close(v0, v2, atol=1e-12, rtol=0)


def test_batch_size_change_is_refused(retargeter):
    rt = retargeter
    rt.reset(batch=2)
    with pytest.raises(ValueError, match="reset"):
        rt.retarget(np.zeros((3, 21, 3)))


@pytest.mark.parametrize("kw, match", [
    ({"alpha": 0.0}, "alpha"), ({"beta": -1.0}, "beta"), ({"vectors": ()}, "vectors"),
    ({"vectors": (("wrist", "pinky"),)}, "vectors"), ({"weights": (1.0,)}, "weights"),
    ({"input_frame": "world"}, "input_frame"), ({"human_to_palm": ((1, 0, 0), (0, 1, 0), (0, 0, -1))}, "rotation"),
    ({"max_iters": 0}, "max_iters"),
])
def test_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        RetargetConfig(**kw)

"""A human right-hand keypoint model in MediaPipe's 21-landmark layout, for retargeting benchmarks and tests.

Frame (the HAND frame of :mod:`admitdiff.teleop.retarget`): origin at the wrist landmark, x toward the middle
finger's MCP, y toward the thumb, z out of the back of the hand (the palm faces -z). Units m and rad. The
palm is rigid; the index, middle, ring and pinky MCPs lie on a gentle transverse arch, with the index and
pinky MCPs at the same height so that the frame estimated from landmarks 0, 5, 9, 17 is exactly this one.

Joints (:data:`ANGLE_NAMES`, 20 per pose): each finger has MCP abduction (about the hand z axis, + toward
the thumb), MCP, PIP and DIP flexion (about the finger's lateral axis, + closes toward the palm). The thumb
has CMC flexion (+ across the palm), CMC abduction (+ opens the web, away from the index), MCP and IP
flexion; its metacarpal pronates by half the CMC flexion as it opposes (a coupled axial rotation, as in a
real thumb). The usual human couplings are applied by :func:`couple`: DIP = 2/3 PIP (the tendon coupling
of the flexor profundus) and the pinky enslaved to the ring finger's flexion.

Link lengths (:meth:`HandGeometry.adult`) are an adult's for a hand length of 0.185 m (wrist crease to the
middle fingertip), after Buchholz, Armstrong and Goldstein (1992, segment lengths as fractions of hand
length) with MediaPipe's landmark placement (joint centres; TIP at the end of the finger pad).

Also here: named key poses through the grasps the tasks use (:data:`POSE_NAMES`), smooth noisy sequences
seen by a moving camera (:func:`human_sequence`), and a generator that drives this hand from LEAP joint
angles through a known scale (:func:`landmarks_from_leap`), which makes the retargeting answer known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["ANGLE_NAMES", "FINGERS", "POSE_NAMES", "HandGeometry", "HumanHand", "HumanSequence", "couple",
           "human_sequence", "key_pose", "landmarks_from_leap", "camera_motion", "TIP_LANDMARKS"]

FINGERS = ("index", "middle", "ring", "pinky")
ANGLE_NAMES = tuple(f"{f}_{j}" for f in FINGERS for j in ("abd", "mcp", "pip", "dip")) + (
    "thumb_cmc_flex", "thumb_cmc_abd", "thumb_mcp", "thumb_ip")
N_ANGLES = len(ANGLE_NAMES)
TIP_LANDMARKS = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
_TH = 16                                    # first thumb angle
DIP_PER_PIP = 2.0 / 3.0


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    """Rotations (B, 3, 3) about the x (0), y (1) or z (2) axis by angles a (B,) rad."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., j, j], R[..., i, j], R[..., j, i] = c, c, -s, s
    return R


@dataclass(frozen=True)
class HandGeometry:
    """Rigid palm points and segment lengths, hand frame, m."""

    mcp: tuple[tuple[float, float, float], ...]        # index, middle, ring, pinky MCP joint centres
    finger_yaw: tuple[float, ...]                       # rad, each finger's rest direction about z (fan)
    phalanges: tuple[tuple[float, float, float], ...]  # per finger: MCP->PIP, PIP->DIP, DIP->TIP
    thumb_cmc: tuple[float, float, float]               # thumb CMC landmark
    thumb_lengths: tuple[float, float, float]           # CMC->MCP, MCP->IP, IP->TIP
    thumb_rest: tuple[float, float, float]              # rad: yaw (about z), pitch (palmar tilt), roll (pronation)

    @classmethod
    def adult(cls, hand_length: float = 0.185) -> "HandGeometry":
        """An adult right hand whose wrist -> middle fingertip length (flat hand) is ``hand_length`` m."""
        g = cls(mcp=((0.078, 0.023, -0.003), (0.081, 0.0, 0.0), (0.076, -0.019, -0.002), (0.069, -0.036, -0.003)),
                finger_yaw=(0.06, 0.0, -0.06, -0.14),
                phalanges=((0.046, 0.026, 0.022), (0.050, 0.030, 0.024), (0.047, 0.029, 0.023), (0.037, 0.021, 0.021)),
                thumb_cmc=(0.026, 0.022, -0.012), thumb_lengths=(0.042, 0.032, 0.029),
                thumb_rest=(0.75, 0.10, -1.20))
        return g.scaled(hand_length / 0.185)

    @classmethod
    def matching_leap(cls, kin, scale: float) -> "HandGeometry":
        """This model's layout, joints and couplings with the LEAP hand's proportions divided by ``scale``:
        palm landmarks at the LEAP's (:meth:`LeapHandKinematics.landmarks` at q = 0, relative to its wrist
        point), phalanges as long as the LEAP's joint-to-joint and last-joint-to-fingertip-pad distances,
        the adult thumb's rest orientation. Its open hand is the LEAP's open hand / ``scale`` (the tests'
        known scale); an adult hand's fingers are relatively shorter than the LEAP's."""
        import torch
        lm = kin.landmarks(torch.zeros(1, 16, dtype=kin.dtype))[0].numpy()
        lm = (lm - lm[0]) / scale
        seg = lambda a, b: float(np.linalg.norm(lm[b] - lm[a]))                # noqa: E731
        fingers = [(5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20)]
        return cls(mcp=tuple(tuple(float(v) for v in lm[f[0]]) for f in fingers), finger_yaw=(0.0, 0.0, 0.0, 0.0),
                   phalanges=tuple((seg(a, b), seg(b, c), seg(c, d)) for a, b, c, d in fingers),
                   thumb_cmc=tuple(float(v) for v in lm[1]), thumb_lengths=(seg(1, 2), seg(2, 3), seg(3, 4)),
                   thumb_rest=cls.adult().thumb_rest)

    def scaled(self, k: float) -> "HandGeometry":
        """The same hand, every length multiplied by ``k`` (angles unchanged)."""
        s = lambda t: tuple(tuple(k * v for v in row) for row in t)        # noqa: E731
        return replace(self, mcp=s(self.mcp), phalanges=s(self.phalanges),
                       thumb_cmc=tuple(k * v for v in self.thumb_cmc),
                       thumb_lengths=tuple(k * v for v in self.thumb_lengths))


def couple(angles: np.ndarray, pinky: bool = True) -> np.ndarray:
    """Apply the human couplings to (..., 20) angles: DIP = 2/3 PIP on every finger and, with ``pinky``,
    the pinky's MCP/PIP flexion follows the ring finger's (its abduction stays its own)."""
    a = np.array(angles, dtype=float, copy=True)
    if pinky:
        a[..., 13:15] = a[..., 9:11]
    for f in range(4):
        a[..., 4 * f + 3] = DIP_PER_PIP * a[..., 4 * f + 2]
    return a


class HumanHand:
    """Forward kinematics of the model: (B, 20) angles -> (B, 21, 3) landmarks in the hand frame, m."""

    #: joint limits (rad), ANGLE_NAMES order
    lower = np.array([-0.35, -0.40, -0.05, -0.05] * 4 + [-0.40, -0.90, -0.30, -0.30])
    upper = np.array([0.35, 1.65, 1.90, 1.40] * 4 + [1.30, 0.90, 1.10, 1.40])

    def __init__(self, geometry: HandGeometry | None = None):
        self.geometry = geometry or HandGeometry.adult()
        g = self.geometry
        self._mcp = np.asarray(g.mcp, dtype=float)
        self._len = np.asarray(g.phalanges, dtype=float)
        self._cmc = np.asarray(g.thumb_cmc, dtype=float)
        self._tlen = np.asarray(g.thumb_lengths, dtype=float)
        y, p, self._roll = g.thumb_rest
        self._R_th0 = _rot(2, np.array(y)) @ _rot(1, np.array(p))           # rest direction, before the CMC

    def landmarks(self, angles: np.ndarray) -> np.ndarray:
        """(B, 20) or (20,) rad -> (B, 21, 3) (or (21, 3)) m, MediaPipe order, hand frame. No coupling is
        applied here (see :func:`couple`)."""
        a = np.asarray(angles, dtype=float)
        single = a.ndim == 1
        a = a[None] if single else a
        if a.shape[-1] != N_ANGLES:
            raise ValueError(f"angles must have {N_ANGLES} columns ({', '.join(ANGLE_NAMES)}), got {a.shape}")
        out = np.zeros((a.shape[0], 21, 3))
        for f in range(4):
            out[:, 5 + 4 * f: 9 + 4 * f] = self.digit(a, f)
        out[:, 1:5] = self.digit(a, 4)
        return out[0] if single else out

    def digit(self, a: np.ndarray, d: int) -> np.ndarray:
        """(B, 20) rad -> (B, 4, 3) m: the landmarks of digit ``d`` (0-3 index..pinky: MCP, PIP, DIP, TIP;
        4 thumb: CMC, MCP, IP, TIP)."""
        B = a.shape[0]
        out = np.empty((B, 4, 3))
        if d < 4:
            abd, mcp, pip, dip = (a[:, 4 * d + k] for k in range(4))
            R = _rot(2, self.geometry.finger_yaw[d] + abd) @ _rot(1, mcp)
            base, lengths, bends = self._mcp[d], self._len[d], (pip, dip)
        else:
            cf, ca, tm, ti = (a[:, _TH + k] for k in range(4))
            # CMC: abduction in the (tilted) palm plane, then flexion toward the palm, then the metacarpal's
            # axial rotation: the rest pronation plus half the CMC flexion (the thumb turns its pad to the fingers)
            R = self._R_th0 @ _rot(2, ca) @ _rot(1, cf) @ _rot(0, self._roll - 0.5 * cf)
            base, lengths, bends = self._cmc, self._tlen, (tm, ti)
        out[:, 0] = base
        for k in range(3):
            out[:, k + 1] = out[:, k] + lengths[k] * R[..., :, 0]            # along the bone's local x
            if k < 2:
                R = R @ _rot(1, bends[k])
        return out

    def reach(self) -> np.ndarray:
        """(4,) m: wrist -> tip straight-line length of index, middle, ring, pinky with the hand flat (q = 0)."""
        lm = self.landmarks(np.zeros(N_ANGLES))
        return np.linalg.norm(lm[[8, 12, 16, 20]], axis=-1)

    def fit_tips(self, targets: dict[str, np.ndarray], init: np.ndarray, iters: int = 60,
                 prior: float = 0.002) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Inverse kinematics: move each named digit ("thumb", "index", "middle", "ring") so its TIP lands
        on ``targets[name]`` ((B, 3) m, hand frame), starting from ``init`` ((B, 20) or (20,)).

        A finger moves its abduction, MCP and PIP (DIP = 2/3 PIP); the thumb its four joints, with a weak pull
        toward ``init`` (``prior`` m per rad) for its one redundant degree. Batched Levenberg-Marquardt with
        finite-difference Jacobians, clamped to the limits. Returns (angles (B, 20), {name: residual (B,) m});
        a residual well above 0 means the target is out of this hand's reach.
        """
        B = len(next(iter(targets.values())))
        a = couple(np.broadcast_to(np.asarray(init, dtype=float), (B, N_ANGLES)), pinky=False)
        res = {}
        for name, tgt in targets.items():
            d = 4 if name == "thumb" else FINGERS.index(name)
            idx = [_TH + k for k in range(4)] if d == 4 else [4 * d + k for k in range(3)]
            a, res[name] = self._fit_one(a, d, idx, np.asarray(tgt, dtype=float), iters,
                                         prior if d == 4 else 0.0)
        return a, res

    def _fit_one(self, a, d, idx, tgt, iters, prior):
        n = len(idx)
        a0, lo, hi = a[:, idx].copy(), self.lower[idx], self.upper[idx]

        def tip(x):
            y = a.copy()
            y[:, idx] = x
            y = couple(y, pinky=False)
            return self.digit(y, d)[:, 3], y

        def cost(x):
            p = tip(x)[0]
            return ((p - tgt) ** 2).sum(-1) + prior ** 2 * ((x - a0) ** 2).sum(-1), p

        x = a0.copy()
        c, p = cost(x)
        lam = np.full(len(x), 1e-4)
        eye, eps = np.eye(n), 1e-6
        for _ in range(iters):
            Jp = np.stack([(tip(x + eps * eye[k])[0] - p) / eps for k in range(n)], axis=-1)   # (B, 3, n)
            g = (Jp.transpose(0, 2, 1) @ (p - tgt)[..., None])[..., 0] + prior ** 2 * (x - a0)
            H = Jp.transpose(0, 2, 1) @ Jp + prior ** 2 * eye
            x_new = np.clip(x - np.linalg.solve(H + lam[:, None, None] * eye, g[..., None])[..., 0], lo, hi)
            c_new, p_new = cost(x_new)
            ok = c_new < c
            x, c, p = np.where(ok[:, None], x_new, x), np.where(ok, c_new, c), np.where(ok[:, None], p_new, p)
            lam = np.clip(np.where(ok, lam * 0.3, lam * 10.0), 1e-9, 1e3)
        y = tip(x)[1]
        return y, np.linalg.norm(p - tgt, axis=-1)


# ---- key poses -------------------------------------------------------------------------------------------
def _fingers(mcp, pip, abd=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.zeros(N_ANGLES)
    mcp = np.broadcast_to(mcp, 4)
    pip = np.broadcast_to(pip, 4)
    for f in range(4):
        a[4 * f: 4 * f + 3] = (abd[f], mcp[f], pip[f])
    return couple(a, pinky=False)


def _with_thumb(a: np.ndarray, thumb) -> np.ndarray:
    a = a.copy()
    a[_TH:] = thumb
    return a


def _pinch_thumb(hand: HumanHand, a: np.ndarray, fingers: tuple[str, ...], gap: float) -> np.ndarray:
    """Thumb angles that bring the thumb tip ``gap`` m short of the mean of the given fingertips."""
    lm = hand.landmarks(a[None])[0]
    goal = np.mean([lm[TIP_LANDMARKS[f]] for f in fingers], axis=0)
    d = lm[4] - goal
    target = goal + gap * d / max(np.linalg.norm(d), 1e-9)
    out, _ = hand.fit_tips({"thumb": target[None]}, a[None])
    return out[0]


def key_pose(name: str, hand: HumanHand | None = None) -> np.ndarray:
    """(20,) rad: a named pose of :data:`POSE_NAMES` (pinch and tripod close the thumb by inverse kinematics
    on ``hand``, default the adult hand).

    open: relaxed open hand; flat: fingers straight and together, thumb beside the index (the "flat"
    preset); power: cylindrical grasp of a ~40 mm handle (the "power" preset); fist; hook: index and
    middle hooked, the others relaxed; pinch: thumb to index pads; tripod: thumb to index + middle.
    """
    hand = hand or HumanHand()
    if name == "open":
        return _with_thumb(_fingers(0.10, 0.15, (0.10, 0.0, -0.08, -0.15)), (0.10, 0.30, 0.10, 0.10))
    if name == "flat":
        return _with_thumb(_fingers(0.0, 0.0, (-0.02, 0.0, 0.02, 0.04)), (-0.10, -0.45, 0.05, 0.05))
    if name == "power":
        return _with_thumb(_fingers(0.95, 1.25), (0.75, 0.30, 0.45, 0.55))
    if name == "fist":
        return _with_thumb(_fingers(1.50, 1.80), (1.05, 0.10, 0.75, 0.70))
    if name == "hook":
        return _with_thumb(_fingers((0.25, 0.25, 0.5, 0.5), (1.40, 1.40, 0.8, 0.8)), (0.20, 0.30, 0.20, 0.20))
    if name == "pinch":
        a = _fingers((0.55, 0.35, 0.35, 0.35), (0.75, 0.45, 0.45, 0.45), (0.05, 0.0, -0.05, -0.1))
        return _pinch_thumb(hand, _with_thumb(a, (0.6, 0.2, 0.3, 0.3)), ("index",), 0.012)
    if name == "tripod":
        a = _fingers((0.60, 0.60, 0.40, 0.40), (0.75, 0.75, 0.50, 0.50), (-0.02, 0.02, -0.05, -0.1))
        return _pinch_thumb(hand, _with_thumb(a, (0.7, 0.2, 0.3, 0.3)), ("index", "middle"), 0.015)
    raise KeyError(f"unknown pose {name!r}; choose from {POSE_NAMES}")


POSE_NAMES = ("open", "flat", "power", "fist", "hook", "pinch", "tripod")


# ---- sequences -------------------------------------------------------------------------------------------
@dataclass
class HumanSequence:
    """A generated stream at ``fps``. ``landmarks`` is what a tracker would report (camera frame, noisy);
    ``truth`` the noise-free landmarks in the hand frame; ``cam_R``/``cam_p`` map hand -> camera
    (x_cam = cam_R x_hand + cam_p)."""

    landmarks: np.ndarray       # (T, 21, 3) m, camera frame, with noise
    truth: np.ndarray           # (T, 21, 3) m, hand frame, no noise
    angles: np.ndarray          # (T, 20) rad
    cam_R: np.ndarray           # (T, 3, 3)
    cam_p: np.ndarray           # (T, 3) m
    fps: float
    poses: tuple[str, ...]      # key poses visited, in order


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def camera_motion(n: int, fps: float, rng: np.random.Generator, rot_amp: float = 0.35,
                  pos_amp: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Hand pose in a camera frame over ``n`` frames: (R (n, 3, 3), p (n, 3) m). The palm faces the camera
    (0.45 m in front of it, along camera +z) and wobbles smoothly: up to ``rot_amp`` rad about each axis and
    ``pos_amp`` m along each, at 0.1-0.4 Hz, so the landmarks' frame is never the hand frame."""
    t = np.arange(n) / fps
    f = rng.uniform(0.1, 0.4, size=(2, 3))
    ph = rng.uniform(0, 2 * np.pi, size=(2, 3))
    ang = rot_amp * np.sin(2 * np.pi * f[0] * t[:, None] + ph[0])                 # (n, 3)
    R0 = _rot(0, np.array(math.pi))                        # palm (-z) toward the camera (-z_cam)
    R = R0 @ _rot(0, ang[:, 0]) @ _rot(1, ang[:, 1]) @ _rot(2, ang[:, 2])
    p = np.array([0.0, 0.0, 0.45]) + pos_amp * np.sin(2 * np.pi * f[1] * t[:, None] + ph[1])
    return R, p


def human_sequence(frames: int = 300, fps: float = 30.0, seed: int = 0, hand: HumanHand | None = None,
                   poses: tuple[str, ...] | None = None, noise_mm: tuple[float, float] = (1.0, 2.0),
                   jitter: float = 0.08, move_s: tuple[float, float] = (0.5, 1.0),
                   hold_s: tuple[float, float] = (0.2, 0.6), open_s: float = 0.0) -> HumanSequence:
    """A smooth stream through key poses (:func:`key_pose`, visited in a seeded random order unless
    ``poses`` is given), each perturbed by up to ``jitter`` rad per joint, minimum-jerk moves of
    ``move_s`` s with each finger starting up to 0.1 s apart, holds of ``hold_s`` s, seen by a moving camera
    (:func:`camera_motion`), with Gaussian landmark noise of a fixed per-landmark sigma drawn in ``noise_mm``
    (mm). ``open_s`` > 0 starts with that long an open hand (what the scale calibration sees)."""
    rng = np.random.default_rng(seed)
    hand = hand or HumanHand()
    base = {n: key_pose(n, hand) for n in POSE_NAMES}
    names = list(poses) if poses else []
    n_open = int(round(open_s * fps))
    T = frames + n_open
    ang = np.empty((T, N_ANGLES))
    ang[:n_open] = base["open"]
    cur, t, k = base["open"], n_open, 0
    visited = ["open"]
    while t < T:
        name = names[k % len(names)] if names else str(rng.choice([p for p in POSE_NAMES if p != visited[-1]]))
        k += 1
        goal = np.clip(couple(base[name] + rng.uniform(-jitter, jitter, N_ANGLES), pinky=False),
                       hand.lower, hand.upper)
        n_move = int(rng.uniform(*move_s) * fps)
        lag = rng.uniform(0, 0.1 * fps, size=5)                                   # per digit start delay
        digit = np.repeat(np.arange(5), [4, 4, 4, 4, 4])                           # angle -> digit
        s = (np.arange(n_move + int(0.1 * fps))[:, None] - lag[digit]) / n_move
        seg = cur + _min_jerk(s) * (goal - cur)
        seg = np.concatenate((seg, np.repeat(goal[None], int(rng.uniform(*hold_s) * fps), axis=0)))
        m = min(len(seg), T - t)
        ang[t:t + m] = seg[:m]
        t, cur = t + m, goal
        visited.append(name)
    truth = hand.landmarks(ang)
    R, p = camera_motion(T, fps, rng)
    sigma = rng.uniform(*noise_mm, size=21) * 1e-3
    cam = truth @ R.transpose(0, 2, 1) + p[:, None] + sigma[None, :, None] * rng.standard_normal((T, 21, 3))
    return HumanSequence(cam, truth, ang, R, p, fps, tuple(visited))


# ---- driven by LEAP joint angles -------------------------------------------------------------------------
def landmarks_from_leap(q: np.ndarray, kin, scale: float, hand: HumanHand | None = None,
                        init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Human landmarks whose fingertips are the LEAP hand's at joint angles ``q`` through a known ``scale``.

    ``q`` (T, 16) rad (keys.FINGER_JOINTS), ``kin`` a :class:`~admitdiff.teleop.retarget.LeapHandKinematics`
    whose points include wrist, th, if, mf, rf. The palm (wrist and MCP landmarks) is ``hand``'s, so the hand
    frame estimated from landmarks 0, 5, 9, 17 is the model's own; the thumb, index, middle and ring TIPs are
    pinned at (robot tip - robot wrist point) / scale (palm frame = hand frame), and the rest of each digit
    follows by inverse kinematics of ``hand`` toward that tip (:meth:`HumanHand.fit_tips`, from ``init``,
    default the open pose); the pinky follows the ring finger. So with alpha = ``scale`` the paper's cost
    of every wrist -> tip and thumb -> tip vector is exactly zero at ``q``: the retargeter's answer is known.
    The intermediate joints are exact only where the adult hand can reach the LEAP's tip (the LEAP's
    fingers are relatively longer and its thumb opens further); the IK residual says how far.

    Returns (landmarks (T, 21, 3) m hand frame, angles (T, 20) rad, IK residual (T, 4) m for thumb,
    index, middle, ring).
    """
    import torch
    hand = hand or HumanHand()
    pts = kin.points(torch.as_tensor(np.asarray(q, dtype=float), dtype=kin.dtype)).numpy()   # (T, P, 3)
    names = kin.point_names
    wrist = pts[:, names.index("wrist")]
    goal = {d: (pts[:, names.index(p)] - wrist) / scale
            for d, p in (("thumb", "th"), ("index", "if"), ("middle", "mf"), ("ring", "rf"))}
    a0 = key_pose("open", hand) if init is None else np.asarray(init, dtype=float)
    a, r = hand.fit_tips(goal, a0)
    angles = couple(a, pinky=True)
    lm = hand.landmarks(angles)
    for d, g in goal.items():
        lm[:, TIP_LANDMARKS[d]] = g
    res = np.stack([r[d] for d in ("thumb", "index", "middle", "ring")], axis=-1)
    return lm, angles, res

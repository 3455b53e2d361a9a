"""Hand-scale calibration: the retargeting scale alpha from a few seconds of the operator's open hand.

alpha multiplies the human keypoint vectors before they are matched to the robot's (see
:mod:`admitdiff.teleop.retarget`). A fixed alpha fits one hand size: too large and an open hand asks for
fingers longer than the robot's, too small and the robot never opens fully. Here alpha is measured: the
operator holds the hand open and flat, and for each frame

    alpha_t = sum_i L_r,i L_h,i(t) / sum_i L_h,i(t)^2        (least squares on lengths, i = index, middle, ring)

where L_h,i is the human wrist -> fingertip distance (landmark 0 -> 8, 12, 16; m, any frame: lengths are
frame-free) and L_r,i the robot's wrist point -> fingertip distance at q = 0 (the LEAP open hand; 0.231,
0.229, 0.237 m). The thumb is left out: its open pose differs too much between people and robots (the LEAP
thumb at q = 0 sticks straight out sideways). A frame counts only if the three fingers are open: straight
(MCP -> TIP distance >= ``min_straightness`` of the path MCP -> PIP -> DIP -> TIP; an open human finger
scores ~0.99, the LEAP's 0.986, a relaxed curl 0.9) and not bent at the knuckle (MCP -> TIP at most
``max_flexion`` rad out of the palm plane of the hand frame), so a curled finger cannot shrink the hand
(a 0.3 rad curl at MCP and PIP shortens it by 4 %); the estimate is the median over the counted frames,
which shrugs off tracking noise and a few bad frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CALIBRATION_FINGERS", "ScaleCalibrationConfig", "ScaleCalibrator", "finger_flexion",
           "finger_straightness", "open_hand", "robot_open_reach", "scale_from_open_hand"]

# MediaPipe landmark chains MCP -> PIP -> DIP -> TIP, by the robot point of the tip
CALIBRATION_FINGERS = {"if": (5, 6, 7, 8), "mf": (9, 10, 11, 12), "rf": (13, 14, 15, 16)}


def robot_open_reach(kin) -> np.ndarray:
    """(3,) m: the robot's wrist point -> index, middle, ring fingertip distance at q = 0 (open hand).
    ``kin`` a :class:`~admitdiff.teleop.retarget.LeapHandKinematics` (any point set)."""
    import torch
    from admitdiff.teleop.retarget import LeapHandKinematics
    k = LeapHandKinematics.__new__(LeapHandKinematics)
    k.__dict__.update(kin.__dict__)        # same chain, own point selection: kin is left as it was
    k.set_points(("wrist",) + tuple(CALIBRATION_FINGERS))
    p = k.points(torch.zeros(1, len(kin.joint_names), dtype=kin.dtype))[0].numpy()
    return np.linalg.norm(p[1:] - p[0], axis=-1)


def finger_straightness(landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 21, 3) m -> (wrist -> tip distance (T, 3) m, straightness (T, 3) in (0, 1]) for index, middle, ring;
    straightness = |MCP -> TIP| / (|MCP -> PIP| + |PIP -> DIP| + |DIP -> TIP|)."""
    lm = np.asarray(landmarks, dtype=float)
    reach, ratio = [], []
    for chain in CALIBRATION_FINGERS.values():
        p = lm[:, list(chain)]
        path = np.linalg.norm(np.diff(p, axis=1), axis=-1).sum(-1)
        ratio.append(np.linalg.norm(p[:, -1] - p[:, 0], axis=-1) / np.maximum(path, 1e-9))
        reach.append(np.linalg.norm(p[:, -1] - lm[:, 0], axis=-1))
    return np.stack(reach, -1), np.stack(ratio, -1)


def finger_flexion(landmarks: np.ndarray) -> np.ndarray:
    """(T, 21, 3) m -> (T, 3) rad: how far each finger's MCP -> TIP direction leaves the palm plane (the x-y
    plane of the hand frame estimated from landmarks 0, 5, 9, 17), + toward the palm."""
    from admitdiff.teleop.retarget import _hand_frame_np
    lm = np.asarray(landmarks, dtype=float)
    R, _ = _hand_frame_np(np.nan_to_num(lm))
    out = []
    for chain in CALIBRATION_FINGERS.values():
        d = lm[:, chain[-1]] - lm[:, chain[0]]
        z = (d * R[:, :, 2]).sum(-1) / np.maximum(np.linalg.norm(d, axis=-1), 1e-9)
        out.append(np.arcsin(np.clip(-z, -1.0, 1.0)))
    return np.stack(out, -1)


def open_hand(landmarks: np.ndarray, min_straightness: float = 0.97, max_flexion: float = 0.3) -> np.ndarray:
    """(T, 21, 3) m -> (T,) bool: index, middle and ring straight and not bent at the knuckle (finite)."""
    lm = np.asarray(landmarks, dtype=float)
    L, s = finger_straightness(lm)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(L).all(-1) & (s >= min_straightness).all(-1)
        return ok & (np.abs(finger_flexion(lm)) <= max_flexion).all(-1)


def scale_from_open_hand(landmarks: np.ndarray, robot_reach: np.ndarray, min_straightness: float = 0.97,
                         max_flexion: float = 0.3) -> tuple[float, int, float]:
    """alpha from open-hand frames (T, 21, 3) m (see the module docstring): (median alpha, frames used,
    relative spread: half the 16-84 % range over the median). NaN and 0 frames when none qualifies."""
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 21, 3)
    L, _ = finger_straightness(lm)
    ok = open_hand(lm, min_straightness, max_flexion)
    if not ok.any():
        return float("nan"), 0, float("nan")
    L = L[ok]
    a = (L * robot_reach).sum(-1) / (L * L).sum(-1)
    med = float(np.median(a))
    lo, hi = np.percentile(a, [16, 84])
    return med, int(ok.sum()), float((hi - lo) / 2 / med)


@dataclass
class ScaleCalibrationConfig:
    """How long to watch the open hand (s, of stream time) and what to accept."""

    seconds: float = 2.0            # of qualifying (open-hand) frames before the scale is set
    min_frames: int = 10            # and at least this many of them
    timeout_s: float = 15.0         # give up (keep the current scale) after this long without enough
    min_straightness: float = 0.97  # per finger, see finger_straightness
    max_flexion: float = 0.3        # rad, per finger, see finger_flexion
    alpha_range: tuple[float, float] = (0.8, 2.5)   # a result outside is refused (not a hand, or not open)

    def __post_init__(self):
        if not (self.seconds > 0 and self.timeout_s >= self.seconds and int(self.min_frames) >= 1):
            raise ValueError(f"ScaleCalibrationConfig: need seconds > 0, timeout_s >= seconds, min_frames >= 1; "
                             f"got {self.seconds}, {self.timeout_s}, {self.min_frames}")
        lo, hi = self.alpha_range
        if not 0 < self.min_straightness <= 1 or not 0 < self.max_flexion or not 0 < lo < hi:
            raise ValueError(f"ScaleCalibrationConfig: need min_straightness in (0, 1], max_flexion > 0 rad and "
                             f"0 < alpha_range[0] < alpha_range[1]; got {self.min_straightness}, "
                             f"{self.max_flexion}, {self.alpha_range}")


class ScaleCalibrator:
    """Collects open-hand frames from a stream and returns alpha when it has seen enough.

    ``add(landmarks, dt)`` once per tracked frame ((21, 3) m, any frame; ``dt`` s of stream time since the
    last call). ``done`` turns True when ``seconds`` worth of open-hand frames (and ``min_frames``) were
    seen, then ``alpha`` holds the estimate, or after ``timeout_s`` with ``alpha`` None and ``reason`` saying
    why. Non-open or lost frames (non-finite) count toward the timeout only.
    """

    def __init__(self, robot_reach: np.ndarray, config: ScaleCalibrationConfig | None = None):
        self.robot_reach = np.asarray(robot_reach, dtype=float)
        self.config = config or ScaleCalibrationConfig()
        self.frames: list[np.ndarray] = []
        self.elapsed = 0.0       # s since start
        self.open_time = 0.0     # s of open-hand frames
        self.alpha: float | None = None
        self.done = False
        self.reason = ""
        self.used = 0
        self.spread = float("nan")

    def add(self, landmarks, dt: float) -> bool:
        """Feed one frame; returns ``done``."""
        if self.done:
            return True
        cfg = self.config
        self.elapsed += float(dt)
        lm = np.asarray(landmarks, dtype=float).reshape(1, 21, 3)
        # landmarks 0-16 for the fingers, 17 (pinky MCP) for the palm plane of finger_flexion
        if np.isfinite(lm[0, :18]).all() and open_hand(lm, cfg.min_straightness, cfg.max_flexion)[0]:
            self.frames.append(lm[0])
            self.open_time += float(dt)
        if self.open_time >= cfg.seconds - 1e-9 and len(self.frames) >= cfg.min_frames:   # 60 x 1/30 s is 2 s
            self._finish()
        elif self.elapsed >= cfg.timeout_s:
            self.done = True
            self.reason = (f"saw {len(self.frames)} open-hand frames ({self.open_time:.1f} s) in {self.elapsed:.1f} s; "
                           f"need {cfg.seconds:.1f} s with the fingers straight")
        return self.done

    def _finish(self) -> None:
        cfg = self.config
        a, n, spread = scale_from_open_hand(np.stack(self.frames), self.robot_reach, cfg.min_straightness,
                                            cfg.max_flexion)
        lo, hi = self.config.alpha_range
        self.done, self.used, self.spread = True, n, spread
        if np.isfinite(a) and lo <= a <= hi:
            self.alpha, self.reason = a, f"alpha {a:.3f} from {n} open-hand frames (spread {100 * spread:.1f} %)"
        else:
            self.reason = f"alpha {a:.3f} outside {self.config.alpha_range}: not an open hand? kept the old scale"

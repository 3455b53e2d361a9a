"""Wrist pose mapping: tracked operator wrist pose (tracker frame) -> end-effector target (robot world frame).

Frames and symbols (quaternions scalar-first (w, x, y, z); positions in m)
    Tracker frame   the tracking device's fixed frame (e.g. the T265 odometry frame); ``p_h, R_h`` the
                    tracked wrist pose in it.
    Calibration     ``R_cal``: rotates tracker-frame vectors into the robot WORLD frame (fixed for a setup:
                    :meth:`WristMapper.calibrate_aligned` captures it with the operator's hand held aligned
                    with the robot hand, or pass it in :class:`WristMapConfig`).
    Anchor          captured on each clutch ENGAGE from the tracker pose ``(p_h0, R_h0)`` and the robot's
                    CURRENT EE pose ``(p_r0, R_r0)``, so the target at engage equals the robot pose (no jump).

While engaged (``s`` = motion scale)::

    p_raw = p_r0 + s * R_cal (p_h - p_h0)
    R_raw = R_cal R_h R_off,   R_off = (R_cal R_h0)^T R_r0     (the hand-to-EE offset, body frame)

then, per update of length ``dt``: clamp ``p_raw`` into the workspace box; exponential smoothing
``y <- y + a (x - y)``, ``a = 1 - exp(-dt / tau)`` (position), slerp by the same ``a`` (rotation); and a speed
limit on the step (``|dp| <= v_max dt``, rotation angle ``<= w_max dt``). While disengaged the target holds.
If the tracker reports a non-finite pose (tracking lost) the target holds; when tracking returns the anchor
is re-captured at the held target, so a re-localisation jump of the tracker never reaches the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from admitdiff import geometry as geo

__all__ = ["WristMapConfig", "WristTarget", "WristMapper"]

_DT = torch.float64


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=float), dtype=_DT)


def _check_pose(pos, quat, what: str, allow_nan: bool = False) -> tuple[np.ndarray, np.ndarray, bool]:
    p = np.asarray(pos, dtype=float)
    q = np.asarray(quat, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"{what} position must have shape (3,) in m, got {p.shape}")
    if q.shape != (4,):
        raise ValueError(f"{what} quaternion must have shape (4,) (w, x, y, z), got {q.shape}")
    finite = bool(np.isfinite(p).all() and np.isfinite(q).all())
    if not finite:
        if allow_nan:
            return p, q, False
        raise ValueError(f"{what} pose must be finite, got pos {p.tolist()}, quat {q.tolist()}")
    n = float(np.linalg.norm(q))
    if not 0.9 < n < 1.1:
        raise ValueError(f"{what} quaternion must be unit (w, x, y, z), got norm {n:.4f}: {q.tolist()}")
    return p, q / n, True


@dataclass
class WristMapConfig:
    """Options of :class:`WristMapper`; checked on construction. Defaults suit the UR5e table scene."""

    tracker_to_robot_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # R_cal, (w, x, y, z)
    pos_scale: float = 1.0                                  # robot m per operator m
    workspace_lo: tuple[float, float, float] = (0.15, -0.50, 0.02)   # m, world box
    workspace_hi: tuple[float, float, float] = (0.85, 0.50, 0.70)    # m, world box
    max_lin_speed: float = 0.5                              # m/s
    max_ang_speed: float = 2.0                              # rad/s
    smoothing_tau: float = 0.0                              # s, exponential time constant, 0 = off

    def __post_init__(self):
        q = np.asarray(self.tracker_to_robot_quat, dtype=float)
        if q.shape != (4,) or not np.isfinite(q).all() or not 0.99 < np.linalg.norm(q) < 1.01:
            raise ValueError(f"WristMapConfig.tracker_to_robot_quat must be a unit (w, x, y, z), got {q.tolist()}")
        if not (math.isfinite(self.pos_scale) and self.pos_scale > 0):
            raise ValueError(f"WristMapConfig.pos_scale must be > 0, got {self.pos_scale}")
        lo, hi = np.asarray(self.workspace_lo, float), np.asarray(self.workspace_hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo >= hi).any():
            raise ValueError(f"WristMapConfig workspace must be two finite (3,) corners with lo < hi, got "
                             f"lo {lo.tolist()}, hi {hi.tolist()}")
        for name in ("max_lin_speed", "max_ang_speed"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"WristMapConfig.{name} must be > 0 (use math.inf for no limit), got {v}")
        if not (self.smoothing_tau >= 0 and math.isfinite(self.smoothing_tau)):
            raise ValueError(f"WristMapConfig.smoothing_tau must be >= 0 s, got {self.smoothing_tau}")


@dataclass
class WristTarget:
    """EE target in the robot world frame."""

    pos: np.ndarray            # (3,) m
    quat: np.ndarray           # (4,) (w, x, y, z)
    engaged: bool
    tracking: bool             # False: the tracker pose was not finite and the target held
    clamped: bool              # the raw target was outside the workspace box
    speed_limited: bool        # the step was cut by the linear or angular speed limit


class WristMapper:
    """Clutched, scaled, bounded and rate-limited wrist -> EE mapping (see the module docstring)."""

    def __init__(self, config: WristMapConfig | None = None):
        self.config = config or WristMapConfig()
        self._q_cal = geo.quat_normalize(_t(self.config.tracker_to_robot_quat))
        self._lo, self._hi = np.asarray(self.config.workspace_lo, float), np.asarray(self.config.workspace_hi, float)
        self.engaged = False
        self._pos: np.ndarray | None = None     # current output
        self._quat: torch.Tensor | None = None
        self._anchor = None                     # (p_h0, p_r0, q_off)
        self._lost = False

    # ---- calibration / clutch ---------------------------------------------------------------------------
    @property
    def tracker_to_robot_quat(self) -> np.ndarray:
        return self._q_cal.numpy().copy()

    def calibrate_aligned(self, tracker_quat, robot_quat) -> np.ndarray:
        """Capture ``R_cal = R_robot R_tracker^T`` while the operator's tracked hand is held aligned with the
        robot hand (EE); returns the new calibration quaternion. Disengages the clutch."""
        _, qt, _ = _check_pose(np.zeros(3), tracker_quat, "tracker")
        _, qr, _ = _check_pose(np.zeros(3), robot_quat, "robot EE")
        self._q_cal = geo.quat_normalize(geo.quat_mul(_t(qr), geo.quat_conjugate(_t(qt))))
        self.disengage()
        return self.tracker_to_robot_quat

    def reset(self, robot_pos, robot_quat) -> None:
        """Disengage and hold the target at the robot's current EE pose (world)."""
        p, q, _ = _check_pose(robot_pos, robot_quat, "robot EE")
        self.engaged = False
        self._anchor = None
        self._pos, self._quat = p.copy(), _t(q)

    def engage(self, tracker_pos, tracker_quat, robot_pos, robot_quat) -> WristTarget:
        """Clutch in: re-anchor so that the target equals the robot's CURRENT EE pose."""
        pt, qt, ok = _check_pose(tracker_pos, tracker_quat, "tracker", allow_nan=True)
        self.reset(robot_pos, robot_quat)
        if not ok:   # cannot anchor without a tracker pose: stay disengaged, holding the robot pose
            return self._result(tracking=False)
        self._anchor_at(pt, qt)
        self.engaged = True
        return self._result(tracking=True)

    def disengage(self) -> None:
        """Clutch out: the target holds where it is."""
        self.engaged = False
        self._anchor = None

    def _anchor_at(self, pt: np.ndarray, qt: np.ndarray) -> None:
        """Anchor so that the tracker pose (pt, qt) maps onto the current output pose."""
        q_h0 = geo.quat_mul(self._q_cal, _t(qt))
        q_off = geo.quat_mul(geo.quat_conjugate(q_h0), self._quat)
        self._anchor = (pt.copy(), self._pos.copy(), q_off)
        self._lost = False

    def raw_target(self, tracker_pos, tracker_quat) -> tuple[np.ndarray, np.ndarray]:
        """The unfiltered mapped pose (p_raw, q_raw) for the current anchor (engaged only)."""
        if self._anchor is None:
            raise RuntimeError("raw_target needs an engaged clutch: call engage(...) first")
        pt, qt, _ = _check_pose(tracker_pos, tracker_quat, "tracker")
        p_h0, p_r0, q_off = self._anchor
        R_cal = geo.quat_to_matrix(self._q_cal).numpy()
        p = p_r0 + self.config.pos_scale * (R_cal @ (pt - p_h0))
        q = geo.quat_mul(geo.quat_mul(self._q_cal, _t(qt)), q_off)
        return p, geo.quat_canonicalize(geo.quat_normalize(q)).numpy()

    # ---- update ---------------------------------------------------------------------------------------------
    def update(self, tracker_pos, tracker_quat, dt: float) -> WristTarget:
        """One control update of ``dt`` s with the tracked wrist pose (tracker frame) -> EE target (world)."""
        if self._pos is None:
            raise RuntimeError("WristMapper has no target yet: call reset(robot_pos, robot_quat) or engage(...)")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite time step in s, got {dt}")
        pt, qt, ok = _check_pose(tracker_pos, tracker_quat, "tracker", allow_nan=True)
        if not self.engaged:
            return self._result(tracking=ok)
        if not ok:
            self._lost = True
            return self._result(tracking=False)
        if self._lost:   # tracking came back: re-anchor at the held target (no jump from re-localisation)
            self._anchor_at(pt, qt)
        p_raw, q_raw = self.raw_target(pt, qt)
        p_box = np.clip(p_raw, self._lo, self._hi)
        clamped = bool(np.any(p_box != p_raw))
        cfg = self.config
        a = 1.0 if cfg.smoothing_tau == 0 else 1.0 - math.exp(-dt / cfg.smoothing_tau)
        # position: smoothing step, then the linear speed limit
        step = a * (p_box - self._pos)
        n = float(np.linalg.norm(step))
        lim_p = cfg.max_lin_speed * dt
        limited = n > lim_p
        if limited:
            step *= lim_p / n
        # rotation: slerp fraction a, then the angular speed limit (shortest arc)
        q_now = self._quat
        delta = geo.quat_to_rotvec(geo.quat_mul(geo.quat_conjugate(q_now), _t(q_raw)))   # body frame, rad
        ang = float(torch.linalg.vector_norm(delta)) * a
        lim_r = cfg.max_ang_speed * dt
        frac = a
        if ang > lim_r:
            frac = a * lim_r / ang
            limited = True
        self._quat = geo.quat_canonicalize(geo.quat_mul(q_now, geo.rotvec_to_quat(frac * delta)))
        self._pos = self._pos + step
        return self._result(tracking=True, clamped=clamped, limited=limited)

    def _result(self, tracking: bool, clamped: bool = False, limited: bool = False) -> WristTarget:
        return WristTarget(pos=self._pos.copy(), quat=self._quat.numpy().copy(), engaged=self.engaged,
                           tracking=tracking, clamped=clamped, speed_limited=limited)

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current output (pos (3,), quat (4,)) or None before reset/engage."""
        if self._pos is None:
            return None
        return self._pos.copy(), self._quat.numpy().copy()

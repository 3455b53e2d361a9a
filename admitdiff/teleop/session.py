"""Device-agnostic teleoperation loop core: device -> wrist mapping -> retargeting -> commands + feedback.

No simulator import: the caller (``admitdiff teleop``) owns the environment and, once per control update,
passes the robot's CURRENT EE pose (world frame) and the measured wrist force (world frame, FORCE SIGN of
:mod:`admitdiff.keys`: exerted BY the environment ON the hand, N), and gets a :class:`TeleopCommand`::

    session = TeleopSession(KeyboardDevice(), haptics=None)
    session.start(ee_pos, ee_quat)                          # hold the robot where it is
    while True:
        cmd = session.step(ee_pos, ee_quat, force_world, dt)
        if cmd.quit: break
        action = cmd.action(force_d=force_world)           # (28,) keys.ACTION_* layout
        ...                                                 # env.step(action); read ee_pos, ee_quat, force

Clutch (button ``clutch``): rising edge engages the wrist mapping anchored at the current robot pose,
falling edge holds the target. With ``fingers_follow_clutch`` the fingers also hold while disengaged.
Calibrate (button ``calibrate``): captures ``R_cal`` with the operator's hand aligned with the robot hand.

Hand scale (``TeleopConfig.calibrate_scale``, on in ``admitdiff teleop``): the first tracked hand landmarks are
not retargeted; for ``scale_calibration.seconds`` of open-hand frames the fingers hold (``info["calibrating"]``)
while :class:`~admitdiff.teleop.calibrate.ScaleCalibrator` measures the retargeting scale alpha from the
operator's open hand, then the retargeter uses it (``info["hand_scale"]``, :attr:`TeleopSession.hand_scale`).
If no open hand is seen within the timeout the previous scale is kept (``info["calibration"]`` says why). A
rising edge of ``calibrate`` starts a new scale calibration too (hold the hand open and flat while pressing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from admitdiff import geometry_np as gnp
from admitdiff import keys
from admitdiff.teleop.devices import (BUTTON_CALIBRATE, BUTTON_CLUTCH, BUTTON_QUIT, DeviceReading,
                                      TeleopDevice, grasp_preset)
from admitdiff.teleop.calibrate import ScaleCalibrationConfig, ScaleCalibrator
from admitdiff.teleop.haptics import ForceToIntensity, HapticsSender
from admitdiff.teleop.wrist import WristMapper

__all__ = ["TeleopConfig", "TeleopCommand", "TeleopSession"]


@dataclass
class TeleopConfig:
    """Loop options; checked on construction."""

    initial_preset: str = "open"          # finger targets before any hand data arrives
    fingers_follow_clutch: bool = True    # hold the fingers too while the clutch is out
    finger_max_speed: float = 8.0         # rad/s per joint on the commanded finger targets (math.inf: none)
    calibrate_scale: bool = False         # measure alpha from the operator's open hand first (admitdiff teleop: on)
    scale_calibration: ScaleCalibrationConfig = field(default_factory=ScaleCalibrationConfig)

    def __post_init__(self):
        grasp_preset(self.initial_preset)   # raises KeyError naming the choices
        if not self.finger_max_speed > 0:
            raise ValueError(f"TeleopConfig.finger_max_speed must be > 0 rad/s, got {self.finger_max_speed}")


@dataclass
class TeleopCommand:
    """What the robot should do after one update (world frame, SI)."""

    ee_pos: np.ndarray              # (3,) m
    ee_quat: np.ndarray             # (4,) (w, x, y, z)
    fingers: np.ndarray             # (16,) rad, keys.FINGER_JOINTS order
    intensity: np.ndarray           # (n_motors,) vibration intensity in [0, 1]
    engaged: bool
    wrist_tracking: bool
    hand_tracking: bool             # False: landmarks lost, fingers held
    quit: bool
    reading: DeviceReading | None = None
    info: dict = field(default_factory=dict)

    @property
    def ee_rot6d(self) -> np.ndarray:
        """(6,) rotation6d of the EE target (first two columns of R, keys convention)."""
        return gnp.quat_to_rotation6d(np.asarray(self.ee_quat, dtype=np.float64))

    def action(self, force_d=None) -> np.ndarray:
        """(28,) action in the keys.ACTION_* layout; ``force_d`` (3,) N world (default 0)."""
        a = np.zeros(keys.ACTION_DIM)
        a[keys.ACTION_POS] = self.ee_pos
        a[keys.ACTION_ROT6D] = self.ee_rot6d
        a[keys.ACTION_FINGERS] = self.fingers
        if force_d is not None:
            f = np.asarray(force_d, dtype=float)
            if f.shape != (keys.FORCE_DIM,) or not np.isfinite(f).all():
                raise ValueError(f"force_d must be a finite (3,) force in N (world), got {f.tolist()}")
            a[keys.ACTION_FORCE] = f
        return a


class TeleopSession:
    """One operator, one robot. ``retargeter`` is created on the first landmarks if not given (it loads the
    LEAP model); ``feedback`` maps force to intensity (default: the paper's 0-20 N linear); ``haptics``
    (optional) sends the intensity to the vibration motors and never raises into the loop."""

    def __init__(self, device: TeleopDevice, wrist: WristMapper | None = None, retargeter=None,
                 feedback: ForceToIntensity | None = None, haptics: HapticsSender | None = None,
                 config: TeleopConfig | None = None):
        self.device = device
        self.wrist = wrist or WristMapper()
        self.retargeter = retargeter
        self.feedback = feedback or ForceToIntensity()
        self.haptics = haptics
        self.config = config or TeleopConfig()
        self.fingers = grasp_preset(self.config.initial_preset)
        self._limits: tuple[np.ndarray, np.ndarray] | None = None
        self._last: TeleopCommand | None = None
        self.steps = 0
        self.hand_scale: float | None = None         # alpha set by the scale calibration (None: not yet)
        self._scale_cal: ScaleCalibrator | None = None
        self._scale_pending = self.config.calibrate_scale
        self._calibrate_held = False

    def _retargeter(self):
        if self.retargeter is None:
            from admitdiff.teleop.retarget import VectorRetargeter
            self.retargeter = VectorRetargeter()
        return self.retargeter

    def _finger_limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self._limits is None and self.retargeter is not None:
            self._limits = (self.retargeter.lower.numpy(), self.retargeter.upper.numpy())
        return self._limits

    def start(self, ee_pos, ee_quat, fingers=None) -> None:
        """Hold the robot at its current EE pose (world) and fingers ((16,) rad, default the initial preset)."""
        self.wrist.reset(ee_pos, ee_quat)
        if fingers is not None:
            f = np.asarray(fingers, dtype=float)
            if f.shape != (len(keys.FINGER_JOINTS),) or not np.isfinite(f).all():
                raise ValueError(f"fingers must be finite (16,) rad in keys.FINGER_JOINTS order, got {f.shape}")
            self.fingers = f.copy()
        if self.retargeter is not None:
            self.retargeter.reset(self.fingers)

    def step(self, ee_pos, ee_quat, force_world, dt: float) -> TeleopCommand:
        """One update: read the device, map the wrist, retarget the fingers, send force feedback."""
        if self.wrist.target is None:
            self.start(ee_pos, ee_quat)
        try:
            r = self.device.read()
        except EOFError:   # a replay ended: hold everything and ask the caller to stop
            return self._hold(quit=True, force_world=force_world)
        b = r.buttons
        if b.get(BUTTON_CALIBRATE) and np.isfinite(r.wrist_quat).all():
            self.wrist.calibrate_aligned(r.wrist_quat, ee_quat)
        want = bool(b.get(BUTTON_CLUTCH, False))
        if want and not self.wrist.engaged:
            self.wrist.engage(r.wrist_pos, r.wrist_quat, ee_pos, ee_quat)
        elif not want and self.wrist.engaged:
            self.wrist.disengage()
        wt = self.wrist.update(r.wrist_pos, r.wrist_quat, dt)

        pressed = bool(b.get(BUTTON_CALIBRATE))
        if pressed and not self._calibrate_held and self.config.calibrate_scale:
            self._scale_pending, self._scale_cal = True, None     # a new scale calibration
        self._calibrate_held = pressed

        hand_tracking = True
        follow = wt.engaged or not self.config.fingers_follow_clutch
        goal = None
        info: dict = {}
        if r.keypoints is not None:
            rt = self._retargeter()
            if self._scale_pending:                   # fingers hold while the open hand is measured
                hand_tracking = bool(np.isfinite(np.asarray(r.keypoints, dtype=float)).all())
                info.update(self._calibrate_scale(rt, r.keypoints, dt))
            else:
                res = rt.retarget(r.keypoints)        # keeps its own state even while the clutch is out
                hand_tracking = bool(res.tracking[0])
                if hand_tracking:
                    goal = res.q.numpy().astype(float)
        elif r.finger_targets is not None:
            goal = r.finger_targets
        if follow and goal is not None:
            lim = self._finger_limits()
            if lim is not None:
                goal = np.clip(goal, *lim)
            step = self.config.finger_max_speed * dt
            self.fingers = self.fingers + np.clip(goal - self.fingers, -step, step)

        intensity = self.feedback(force_world)
        if self.haptics is not None:
            self.haptics.set_intensity(intensity)
        self.steps += 1
        info.update(clamped=wt.clamped, speed_limited=wt.speed_limited, hand_scale=self.hand_scale)
        info.setdefault("calibrating", False)
        cmd = TeleopCommand(wt.pos, wt.quat, self.fingers.copy(), intensity, wt.engaged, wt.tracking,
                            hand_tracking, bool(b.get(BUTTON_QUIT, False)), r, info)
        self._last = cmd
        return cmd

    def _calibrate_scale(self, rt, keypoints, dt: float) -> dict:
        """Feed one landmark frame to the scale calibration; on success set the retargeter's alpha."""
        if self._scale_cal is None:
            from admitdiff.teleop.calibrate import robot_open_reach
            self._scale_cal = ScaleCalibrator(robot_open_reach(rt.kin), self.config.scale_calibration)
        cal = self._scale_cal
        if not cal.add(keypoints, dt):
            return {"calibrating": True}
        self._scale_pending, self._scale_cal = False, None
        if cal.alpha is not None:
            rt.set_alpha(cal.alpha)
            self.hand_scale = cal.alpha
        return {"calibrating": False, "calibration": cal.reason}

    def _hold(self, quit: bool, force_world) -> TeleopCommand:
        pos, quat = self.wrist.target
        intensity = self.feedback(force_world)
        if self.haptics is not None:
            self.haptics.set_intensity(intensity)
        return TeleopCommand(pos, quat, self.fingers.copy(), intensity, self.wrist.engaged, True, True, quit)

    def close(self) -> None:
        """Stop the motors and release the device."""
        if self.haptics is not None:
            self.haptics.close()
        self.device.close()

"""Teleoperation input devices behind one small interface: ``TeleopDevice.read() -> DeviceReading``.

A reading carries the operator's wrist pose in the DEVICE's tracker frame (m, quaternion (w, x, y, z); NaN
when tracking is lost), optionally the 21 hand landmarks (MediaPipe layout, m, see
:mod:`admitdiff.teleop.retarget`) or direct finger joint targets (grasp presets), and buttons.

Adapters
    :class:`KeyboardDevice`     keys move a virtual wrist; presets for the fingers. Keys come from any
                                :class:`KeySource` (terminal, a MuJoCo viewer callback, or :meth:`feed`).
    :class:`SpaceMouseDevice`   3Dconnexion SpaceMouse via ``pyspacemouse`` (imported lazily).
    :class:`ReplayDevice`       a recorded stream (JSON lines, :class:`StreamWriter`; format below).
    :class:`T265Device`         Intel RealSense T265 wrist pose (``pyrealsense2``, lazily).
    :class:`LeapMotionDevice`   Ultraleap hand landmarks (Ultraleap's ``leap`` bindings, lazily).
The paper's rig is T265 (wrist) + Leap Motion (fingers): :class:`CombinedDevice` merges the two.

Recorded stream format (``.jsonl``, UTF-8, one JSON object per line)::

    {"format": "admitdiff-teleop-stream", "version": 1, "units": "m", "quat": "wxyz",
     "keypoints": "mediapipe21", "fingers": ["if_mcp", ...]}                      <- header, first line
    {"t": 0.0, "wrist_pos": [x, y, z], "wrist_quat": [w, x, y, z],
     "keypoints": [[x, y, z] * 21] | null, "finger_targets": [16 rad] | null, "buttons": {"clutch": true}}

``t`` is seconds from the start of the recording; a non-finite number is written as ``null`` and read
back as NaN (tracking lost).
"""

from __future__ import annotations

import json
import math
import os
import select
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Protocol

import numpy as np
import torch

from admitdiff import geometry as geo
from admitdiff import keys
from admitdiff.teleop.retarget import N_LANDMARKS

__all__ = [
    "BUTTON_CLUTCH", "BUTTON_QUIT", "BUTTON_CALIBRATE", "DeviceReading", "TeleopDevice", "DeviceUnavailable",
    "GRASP_PRESETS", "grasp_preset", "KeySource", "QueueKeySource", "TerminalKeySource", "KEYMAP",
    "KeyboardDevice", "SpaceMouseDevice", "StreamWriter", "ReplayDevice", "T265Device", "LeapMotionDevice",
    "CombinedDevice", "T265_FACING_ROBOT_X",
]

BUTTON_CLUTCH = "clutch"        # True while the operator wants the robot to follow (engaged)
BUTTON_QUIT = "quit"
BUTTON_CALIBRATE = "calibrate"  # capture the tracker -> robot calibration (WristMapper.calibrate_aligned)

STREAM_FORMAT = "admitdiff-teleop-stream"
STREAM_VERSION = 1

# T265 pose frame: x right, y up, z backward (out of the lens' back). An operator standing behind the robot
# and looking along robot +x: robot x = tracker -z, y = tracker -x, z = tracker +y. As (w, x, y, z):
T265_FACING_ROBOT_X = (0.5, 0.5, -0.5, -0.5)   # R = [[0, 0, -1], [-1, 0, 0], [0, 1, 0]]


class DeviceUnavailable(RuntimeError):
    """A device's SDK or hardware is missing; the message names the package to install."""


@dataclass
class DeviceReading:
    """One sample of a teleoperation device (frames: the device's tracker frame)."""

    wrist_pos: np.ndarray                       # (3,) m; NaN = tracking lost
    wrist_quat: np.ndarray                      # (4,) (w, x, y, z)
    keypoints: np.ndarray | None = None         # (21, 3) m, MediaPipe layout, or None
    buttons: dict[str, bool] = field(default_factory=dict)
    finger_targets: np.ndarray | None = None    # (16,) rad in keys.FINGER_JOINTS order, or None
    t: float = 0.0                              # s

    def __post_init__(self):
        self.wrist_pos = np.asarray(self.wrist_pos, dtype=float)
        self.wrist_quat = np.asarray(self.wrist_quat, dtype=float)
        if self.wrist_pos.shape != (3,) or self.wrist_quat.shape != (4,):
            raise ValueError(f"DeviceReading needs wrist_pos (3,) m and wrist_quat (4,) (w, x, y, z), got "
                             f"{self.wrist_pos.shape} and {self.wrist_quat.shape}")
        if self.keypoints is not None:
            self.keypoints = np.asarray(self.keypoints, dtype=float)
            if self.keypoints.shape != (N_LANDMARKS, 3):
                raise ValueError(f"DeviceReading.keypoints must be (21, 3) (MediaPipe layout), got {self.keypoints.shape}")
        if self.finger_targets is not None:
            self.finger_targets = np.asarray(self.finger_targets, dtype=float)
            if self.finger_targets.shape != (len(keys.FINGER_JOINTS),):
                raise ValueError(f"DeviceReading.finger_targets must be (16,) rad in keys.FINGER_JOINTS order, "
                                 f"got {self.finger_targets.shape}")


class TeleopDevice(Protocol):
    def read(self) -> DeviceReading: ...

    def close(self) -> None: ...


def _missing(device: str, module: str, install: str) -> DeviceUnavailable:
    return DeviceUnavailable(f"{device} needs the Python module {module!r} (the optional extra "
                             f"`pip install 'admitdiff[hardware]'`), which is not importable here. "
                             f"Install: {install}. Or use the keyboard or replay device.")


# ---- grasp presets --------------------------------------------------------------------------------------
def _preset(**by_finger: tuple[float, float, float, float]) -> dict[str, float]:
    out = {j: 0.0 for j in keys.FINGER_JOINTS}
    for f, vals in by_finger.items():
        names = [j for j in keys.FINGER_JOINTS if j.startswith(f + "_")]
        out.update(dict(zip(names, vals)))
    return out


# Joint targets by name (rad). Fingers: (mcp, rot, pip, dip); thumb: (cmc, axl, mcp, ipl).
GRASP_PRESETS: dict[str, dict[str, float]] = {
    # all joints 0: fingers straight, thumb abducted out along palm +y
    "open": _preset(),
    # caged power grasp (design notes): index/middle/ring curled around a ~9 mm radius tool, thumb open
    "power": _preset(**{f: (1.0, 0.0, 1.3, 1.7) for f in ("if", "mf", "rf")}),
    # two-finger hook (drawer handle): index + middle bent at pip/dip, mcp nearly straight
    "hook": _preset(**{f: (0.3, 0.0, 1.4, 1.2) for f in ("if", "mf")}),
    # three-finger tripod: thumb, index and middle tips 20-25 mm apart below the palm (found by FK fit)
    "tripod": _preset(**{"if": (1.06, 0.16, 0.38, 0.24), "mf": (1.05, -0.17, 0.42, 0.24),
                         "th": (1.40, 0.38, 0.84, -0.21)}),
    # flat palm (pushing, wiping): fingers straight, thumb laid beside the index in the palm plane
    "flat": _preset(th=(0.04, 0.08, 0.63, 1.14)),
}
_FLEX = ("mcp", "pip", "dip")


def grasp_preset(name: str, tighten: float = 0.0) -> np.ndarray:
    """(16,) rad in keys.FINGER_JOINTS order. ``tighten`` (rad) is added to mcp/pip/dip of every finger that
    the preset curls (the design notes tighten the power grasp by +0.15 rad after closing)."""
    if name not in GRASP_PRESETS:
        raise KeyError(f"unknown grasp preset {name!r}; choose from {sorted(GRASP_PRESETS)}")
    p = dict(GRASP_PRESETS[name])
    if tighten:
        for f in ("if", "mf", "rf"):
            if p[f"{f}_mcp"] > 0.2:
                for j in _FLEX:
                    p[f"{f}_{j}"] += tighten
    return np.array([p[j] for j in keys.FINGER_JOINTS])


# ---- keyboard -------------------------------------------------------------------------------------------
class KeySource(Protocol):
    def poll(self) -> list[str]: ...


class QueueKeySource:
    """Keys pushed by code: tests, or a GUI callback (e.g. MuJoCo's viewer ``key_callback``)."""

    def __init__(self):
        self._q: deque[str] = deque()

    def push(self, *keys_: str) -> None:
        self._q.extend(keys_)

    def push_glfw(self, keycode: int) -> None:
        """GLFW key codes (MuJoCo viewer): printable keys are their upper-case ASCII, 256 is Escape."""
        if keycode == 256:
            self._q.append("\x1b")
        elif 32 <= keycode < 127:
            self._q.append(chr(keycode).lower())

    def poll(self) -> list[str]:
        out = list(self._q)
        self._q.clear()
        return out


class TerminalKeySource:
    """Non-blocking single-key reads from a terminal (cbreak mode, restored on close)."""

    def __init__(self, stream=None):
        import termios
        import tty
        self._stream = stream or sys.stdin
        if not self._stream.isatty():
            raise DeviceUnavailable("TerminalKeySource needs an interactive terminal on stdin; feed keys with "
                                    "QueueKeySource (e.g. from the MuJoCo viewer's key_callback) instead")
        self._fd = self._stream.fileno()
        self._old = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        self._termios = termios

    def poll(self) -> list[str]:
        out = []
        while select.select([self._fd], [], [], 0)[0]:
            ch = os.read(self._fd, 1).decode(errors="ignore")
            if not ch:
                break
            out.append(ch.lower())
        return out

    def close(self) -> None:
        self._termios.tcsetattr(self._fd, self._termios.TCSADRAIN, self._old)


# key -> ("pos", axis, sign) | ("rot", axis, sign) | ("clutch",) | ("preset", name) | ("quit",) | ("calibrate",)
KEYMAP: dict[str, tuple] = {
    "w": ("pos", 0, +1), "s": ("pos", 0, -1),    # +-x
    "a": ("pos", 1, +1), "d": ("pos", 1, -1),    # +-y
    "r": ("pos", 2, +1), "f": ("pos", 2, -1),    # +-z
    "u": ("rot", 0, +1), "o": ("rot", 0, -1),    # roll  about x
    "i": ("rot", 1, +1), "k": ("rot", 1, -1),    # pitch about y
    "j": ("rot", 2, +1), "l": ("rot", 2, -1),    # yaw   about z
    " ": ("clutch",), "c": ("calibrate",), "q": ("quit",), "\x1b": ("quit",),
    "1": ("preset", "open"), "2": ("preset", "power"), "3": ("preset", "hook"),
    "4": ("preset", "tripod"), "5": ("preset", "flat"),
}


class KeyboardDevice:
    """A virtual wrist moved by key events: each event steps ``step_pos`` m along, or ``step_rot`` rad about,
    a tracker-frame axis (rotations compose on the left: about fixed axes). Space toggles the clutch, 1-5 pick
    grasp presets (:data:`KEYMAP`). ``calibrate`` is a one-shot button (True in the reading after 'c')."""

    def __init__(self, source: KeySource | None = None, step_pos: float = 0.005, step_rot: float = 0.05,
                 preset: str = "open", clock: Callable[[], float] = time.monotonic):
        if not (step_pos > 0 and step_rot > 0):
            raise ValueError(f"step_pos (m) and step_rot (rad) must be > 0, got {step_pos}, {step_rot}")
        self.source = source or QueueKeySource()
        self.step_pos, self.step_rot = float(step_pos), float(step_rot)
        self.pos = np.zeros(3)
        self.quat = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        self.clutch = False
        self.quit = False
        self.preset = preset
        self._fingers = grasp_preset(preset)
        self._clock = clock
        self._t0 = clock()

    def feed(self, *keys_: str) -> None:
        """Inject key events (applied on the next :meth:`read`)."""
        if not isinstance(self.source, QueueKeySource):
            raise TypeError("feed() needs the default QueueKeySource")
        self.source.push(*keys_)

    def apply(self, key: str) -> bool:
        """Apply one key; returns True if it was a calibrate request. Unknown keys are ignored."""
        act = KEYMAP.get(key)
        if act is None:
            return False
        kind = act[0]
        if kind == "pos":
            self.pos[act[1]] += act[2] * self.step_pos
        elif kind == "rot":
            rv = torch.zeros(3, dtype=torch.float64)
            rv[act[1]] = act[2] * self.step_rot
            self.quat = geo.quat_canonicalize(geo.quat_mul(geo.rotvec_to_quat(rv), self.quat))
        elif kind == "clutch":
            self.clutch = not self.clutch
        elif kind == "preset":
            self.preset, self._fingers = act[1], grasp_preset(act[1])
        elif kind == "quit":
            self.quit = True
        elif kind == "calibrate":
            return True
        return False

    def read(self) -> DeviceReading:
        calibrate = False
        for k in self.source.poll():
            calibrate |= self.apply(k)
        return DeviceReading(self.pos.copy(), self.quat.numpy().copy(), None,
                             {BUTTON_CLUTCH: self.clutch, BUTTON_QUIT: self.quit, BUTTON_CALIBRATE: calibrate},
                             self._fingers.copy(), self._clock() - self._t0)

    def close(self) -> None:
        if hasattr(self.source, "close"):
            self.source.close()


# ---- SpaceMouse -----------------------------------------------------------------------------------------
class SpaceMouseDevice:
    """3Dconnexion SpaceMouse as a velocity device integrated into a virtual wrist pose (tracker frame =
    the mouse's axes). Left button toggles the clutch, right button cycles the grasp presets."""

    def __init__(self, max_lin_speed: float = 0.15, max_ang_speed: float = 1.0, deadzone: float = 0.05,
                 clock: Callable[[], float] = time.monotonic):
        try:
            import pyspacemouse
        except ImportError as e:
            raise _missing("SpaceMouseDevice", "pyspacemouse", "`pip install 'admitdiff[hardware]'` (it also needs the hidapi "
                           "C library, e.g. `apt-get install libhidapi-dev`)") from e
        if not pyspacemouse.open():
            raise DeviceUnavailable("pyspacemouse found no SpaceMouse: check the USB connection and hidraw "
                                    "permissions (udev rule for /dev/hidraw*)")
        self._sm = pyspacemouse
        self.max_lin, self.max_ang, self.deadzone = max_lin_speed, max_ang_speed, deadzone
        self.pos = np.zeros(3)
        self.quat = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        self.clutch, self._presets, self._pi = False, list(GRASP_PRESETS), 0
        self._buttons_prev = (0, 0)
        self._clock = clock
        self._t_last = self._t0 = clock()

    def read(self) -> DeviceReading:
        s = self._sm.read()
        now = self._clock()
        dt, self._t_last = min(now - self._t_last, 0.1), now
        dz = self.deadzone
        lin = np.array([s.x, s.y, s.z], float)
        ang = np.array([s.roll, s.pitch, s.yaw], float)
        lin[np.abs(lin) < dz] = 0.0
        ang[np.abs(ang) < dz] = 0.0
        self.pos += lin * self.max_lin * dt
        rv = torch.as_tensor(ang * self.max_ang * dt, dtype=torch.float64)
        self.quat = geo.quat_canonicalize(geo.quat_mul(geo.rotvec_to_quat(rv), self.quat))
        buttons = getattr(s, "buttons", getattr(s, "button", []))   # field name differs across versions
        b = tuple(int(x) for x in (list(buttons) + [0, 0])[:2])
        if b[0] and not self._buttons_prev[0]:
            self.clutch = not self.clutch
        if b[1] and not self._buttons_prev[1]:
            self._pi = (self._pi + 1) % len(self._presets)
        self._buttons_prev = b
        return DeviceReading(self.pos.copy(), self.quat.numpy().copy(), None, {BUTTON_CLUTCH: self.clutch},
                             grasp_preset(self._presets[self._pi]), now - self._t0)

    def close(self) -> None:
        self._sm.close()


# ---- recorded streams -----------------------------------------------------------------------------------
def _nan_to_none(x) -> list | None:
    """Array -> nested lists with non-finite numbers as None (strict JSON has no NaN)."""
    if x is None:
        return None

    def conv(v):
        return [conv(e) for e in v] if isinstance(v, list) else (float(v) if math.isfinite(v) else None)

    return conv(np.asarray(x, dtype=float).tolist())


def _none_to_nan(x) -> np.ndarray | None:
    if x is None:
        return None
    return np.array(x, dtype=float)   # None entries become NaN in a float array


class StreamWriter:
    """Write :class:`DeviceReading` s as a JSON-lines stream (format in the module docstring)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", encoding="utf-8")
        self._f.write(json.dumps({"format": STREAM_FORMAT, "version": STREAM_VERSION, "units": "m",
                                  "quat": "wxyz", "keypoints": "mediapipe21",
                                  "fingers": list(keys.FINGER_JOINTS)}) + "\n")
        self.count = 0

    def write(self, r: DeviceReading) -> None:
        rec = {"t": float(r.t), "wrist_pos": _nan_to_none(r.wrist_pos), "wrist_quat": _nan_to_none(r.wrist_quat),
               "keypoints": _nan_to_none(r.keypoints), "finger_targets": _nan_to_none(r.finger_targets),
               "buttons": {str(k): bool(v) for k, v in r.buttons.items()}}
        self._f.write(json.dumps(rec, allow_nan=False) + "\n")
        self.count += 1

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_stream(path: str | os.PathLike) -> list[DeviceReading]:
    """All records of a JSON-lines stream; checks the header."""
    path = Path(path)
    with open(path, encoding="utf-8") as f:
        lines = [ln for ln in f if ln.strip()]
    if not lines:
        raise ValueError(f"{path} is empty: expected a '{STREAM_FORMAT}' header line")
    head = json.loads(lines[0])
    if head.get("format") != STREAM_FORMAT or head.get("version") != STREAM_VERSION:
        raise ValueError(f"{path}: header {head} is not {STREAM_FORMAT} version {STREAM_VERSION}")
    if head.get("fingers") != list(keys.FINGER_JOINTS):
        raise ValueError(f"{path}: finger order {head.get('fingers')} differs from keys.FINGER_JOINTS")
    out = []
    for n, ln in enumerate(lines[1:], start=2):
        try:
            r = json.loads(ln)
            out.append(DeviceReading(_none_to_nan(r["wrist_pos"]), _none_to_nan(r["wrist_quat"]),
                                     _none_to_nan(r.get("keypoints")), dict(r.get("buttons", {})),
                                     _none_to_nan(r.get("finger_targets")), float(r["t"])))
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}:{n}: bad record ({e})") from e
    return out


class ReplayDevice:
    """Plays a recorded stream. ``realtime``: each read returns the latest record whose ``t`` has elapsed
    (skipping the others); otherwise one record per read. :attr:`done` turns True after the last record;
    reading past it raises EOFError (or restarts with ``loop``)."""

    def __init__(self, path: str | os.PathLike, realtime: bool = False, loop: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.records = read_stream(path)
        if not self.records:
            raise ValueError(f"{path} holds no records")
        self.realtime, self.loop, self._clock = realtime, loop, clock
        self._i = 0
        self._t0: float | None = None

    @property
    def done(self) -> bool:
        return self._i >= len(self.records)

    def read(self) -> DeviceReading:
        if self.done:
            if not self.loop:
                raise EOFError(f"replay exhausted after {len(self.records)} records")
            self._i, self._t0 = 0, None
        if self.realtime:
            now = self._clock()
            if self._t0 is None:
                self._t0 = now - self.records[self._i].t
            while self._i + 1 < len(self.records) and self.records[self._i + 1].t <= now - self._t0:
                self._i += 1
        r = self.records[self._i]
        self._i += 1
        return r

    def close(self) -> None:
        pass


# ---- hardware: RealSense T265 and Ultraleap Leap Motion -------------------------------------------------
class T265Device:
    """Wrist pose from an Intel RealSense T265 (``pyrealsense2``; the T265 needs librealsense <= 2.53).

    Tracker frame: the T265 odometry frame (x right, y up, z backward at start-up); see
    :data:`T265_FACING_ROBOT_X` for the calibration of an operator behind the robot. Tracking confidence
    below ``min_confidence`` (0 failed .. 3 high) reports NaN (tracking lost)."""

    def __init__(self, min_confidence: int = 1, serial: str | None = None):
        try:
            import pyrealsense2 as rs
        except ImportError as e:
            raise _missing("T265Device", "pyrealsense2", "`pip install 'admitdiff[hardware]'` on Python 3.10 (pyrealsense2 2.53.1, the last "
                           "librealsense release that supports the T265)") from e
        self._rs = rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.pose)
        try:
            self._pipe.start(cfg)
        except RuntimeError as e:
            raise DeviceUnavailable(f"no RealSense T265 could be started: {e}") from e
        self.min_confidence = min_confidence
        self._last = DeviceReading(np.full(3, np.nan), np.array([1.0, 0.0, 0.0, 0.0]))

    def read(self) -> DeviceReading:
        frames = self._pipe.poll_for_frames()
        if frames:
            pose = frames.get_pose_frame()
            if pose:
                d = pose.get_pose_data()
                ok = d.tracker_confidence >= self.min_confidence
                p = np.array([d.translation.x, d.translation.y, d.translation.z]) if ok else np.full(3, np.nan)
                q = np.array([d.rotation.w, d.rotation.x, d.rotation.y, d.rotation.z])
                self._last = DeviceReading(p, q, t=pose.get_timestamp() * 1e-3)
        return self._last

    def close(self) -> None:
        self._pipe.stop()


class LeapMotionDevice:
    """21 hand landmarks from an Ultraleap Leap Motion Controller (Ultraleap's Python bindings, module
    ``leap``, from github.com/ultraleap/leapc-python-bindings; needs the Ultraleap Gemini tracking service).

    Leap joints (mm, device frame: y up from the device) are mapped to the MediaPipe layout: wrist = the arm
    bone's next joint; thumb CMC/MCP/IP/TIP = prev joints of the proximal, intermediate, distal bones and the
    distal next joint; fingers MCP/PIP/DIP/TIP likewise. The wrist pose is the palm position/orientation.
    No right hand in view -> NaN landmarks and pose (tracking lost)."""

    def __init__(self):
        try:
            import leap
        except ImportError as e:
            raise _missing("LeapMotionDevice", "leap", "the Ultraleap Gemini tracking service, then Ultraleap's "
                           "Python bindings: `pip install <checkout>/leapc-python-api` from "
                           "github.com/ultraleap/leapc-python-bindings") from e
        self._leap = leap
        self._latest = None
        dev = self

        class _Listener(leap.Listener):
            def on_tracking_event(self, event):
                for hand in event.hands:
                    if hand.type == leap.HandType.Right:
                        dev._latest = LeapMotionDevice.landmarks_from_hand(hand), hand
                        return
                dev._latest = None

        self._conn = leap.Connection()
        self._conn.add_listener(_Listener())
        self._ctx = self._conn.open()
        self._ctx.__enter__()

    @staticmethod
    def landmarks_from_hand(hand) -> np.ndarray:
        """(21, 3) m from a ``leap`` Hand (positions in mm)."""
        def v(j):
            return [j.x, j.y, j.z]
        pts = [v(hand.arm.next_joint)]
        th = hand.thumb
        pts += [v(th.proximal.prev_joint), v(th.intermediate.prev_joint), v(th.distal.prev_joint), v(th.distal.next_joint)]
        for d in (hand.index, hand.middle, hand.ring, hand.pinky):
            pts += [v(d.proximal.prev_joint), v(d.intermediate.prev_joint), v(d.distal.prev_joint), v(d.distal.next_joint)]
        return np.asarray(pts, dtype=float) * 1e-3

    def read(self) -> DeviceReading:
        latest = self._latest
        if latest is None:
            return DeviceReading(np.full(3, np.nan), np.array([1.0, 0.0, 0.0, 0.0]), np.full((N_LANDMARKS, 3), np.nan))
        lm, hand = latest
        o = hand.palm.orientation
        return DeviceReading(np.array(list(hand.palm.position), float) * 1e-3, np.array([o.w, o.x, o.y, o.z]), lm)

    def close(self) -> None:
        self._ctx.__exit__(None, None, None)


class CombinedDevice:
    """Wrist pose and buttons from one device, fingers (landmarks or targets) from another (paper: T265 +
    Leap Motion). ``buttons`` (optional) supplies the clutch etc., e.g. a foot pedal or the keyboard."""

    def __init__(self, wrist: TeleopDevice, fingers: TeleopDevice, buttons: TeleopDevice | None = None):
        self.wrist, self.fingers, self.buttons = wrist, fingers, buttons

    def read(self) -> DeviceReading:
        w, f = self.wrist.read(), self.fingers.read()
        b = self.buttons.read().buttons if self.buttons is not None else w.buttons
        return DeviceReading(w.wrist_pos, w.wrist_quat, f.keypoints, dict(b), f.finger_targets, w.t)

    def close(self) -> None:
        for d in (self.wrist, self.fingers, self.buttons):
            if d is not None:
                d.close()


def open_device(name: str, **kw) -> TeleopDevice:
    """Factory by name: keyboard, spacemouse, replay (path=...), t265, leap, t265+leap."""
    if name == "keyboard":
        return KeyboardDevice(**kw)
    if name == "spacemouse":
        return SpaceMouseDevice(**kw)
    if name == "replay":
        return ReplayDevice(**kw)
    if name == "t265":
        return T265Device(**kw)
    if name == "leap":
        return LeapMotionDevice()
    if name == "t265+leap":
        return CombinedDevice(T265Device(**kw), LeapMotionDevice())
    raise ValueError(f"unknown device {name!r}; choose keyboard, spacemouse, replay, t265, leap, t265+leap")


def iter_readings(device: TeleopDevice, n: int | None = None) -> Iterable[DeviceReading]:
    """Up to ``n`` readings (all of a replay when None)."""
    k = 0
    while n is None or k < n:
        if isinstance(device, ReplayDevice) and device.done and not device.loop:
            return
        yield device.read()
        k += 1

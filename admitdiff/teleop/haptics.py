"""Force feedback: wrist force -> vibration intensity -> framed PWM duties to the STM32F103 (paper, teleop section).

The paper maps contact force 0-20 N linearly onto ERM vibration intensity; an STM32F103C8T6 drives the
motors (NPN transistor, PWM) from the wrist F/T reading. Here:

* :class:`ForceToIntensity` - force magnitude (N) -> intensity in [0, 1] per motor: 0 below a dead-band,
  linear from ``f_min`` to ``f_max``, saturating at 1 (optionally per-motor directions).
* :func:`encode_frame` / :class:`FrameDecoder` - the serial protocol, specified below and, identically, in
  ``tools/firmware/haptics_protocol.h`` (the firmware's parser compiles natively in the tests and decodes
  frames made here).
* :class:`HapticsSender` - a rate-limited sender on pyserial that merges updates arriving faster than
  ``max_rate_hz``, repeats the last duties as a keep-alive (the firmware stops the motors when frames stop),
  and survives a vanishing port: the error is reported once (warning + :attr:`HapticsSender.last_error`)
  and the sender goes on in a degraded mode, never raising into the teleop loop.

Frame layout (all multi-byte fields little-endian)::

    offset  size  field
    0       1     SOF0   0xAA
    1       1     SOF1   0x55
    2       1     LEN    bytes from TYPE to the last DUTY byte = 3 + 2 * COUNT   (3 .. 19)
    3       1     TYPE   0x01 SET_DUTY, 0x02 STOP (COUNT = 0: all motors off)
    4       1     SEQ    sequence number, +1 per frame, wraps 255 -> 0
    5       1     COUNT  number of motors N (0 .. 8)
    6       2N    DUTY   uint16 per motor, 0 .. 1000 (per mille of the PWM period)
    6+2N    2     CRC    CRC-16/CCITT-FALSE over offsets 2 .. 5+2N (LEN .. last DUTY byte):
                         poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") = 0x29B1

Frames are length-prefixed (no byte stuffing). A receiver drops a frame with a bad LEN, TYPE, COUNT, duty or
CRC and searches for the next SOF0 SOF1 (after a bad LEN from the next byte, otherwise after the frame's CRC).
"""

from __future__ import annotations

import logging
import math
import struct
import time
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "SOF", "TYPE_SET_DUTY", "TYPE_STOP", "MAX_MOTORS", "DUTY_MAX", "crc16_ccitt", "encode_frame", "Frame",
    "FrameDecoder", "ForceFeedbackConfig", "ForceToIntensity", "HapticsConfig", "HapticsSender",
    "intensity_to_duty",
]

log = logging.getLogger(__name__)

SOF = b"\xAA\x55"
TYPE_SET_DUTY = 0x01
TYPE_STOP = 0x02
MAX_MOTORS = 8
DUTY_MAX = 1000            # duty units per full PWM period (per mille)
HEADER_LEN = 3             # TYPE, SEQ, COUNT
FIRMWARE_WATCHDOG_S = 0.2  # the firmware stops the motors this long after the last valid frame
_EPS_S = 1e-6              # s, clock round-off allowance of the rate limiter


# ---- force -> intensity ------------------------------------------------------------------------------------
@dataclass
class ForceFeedbackConfig:
    """Force -> intensity mapping (paper: 0-20 N linear). Checked on construction.

    intensity = 0 if F < deadband, else min_intensity + (1 - min_intensity) * clip((F - f_min) / (f_max - f_min), 0, 1).
    ``min_intensity`` > 0 lifts the first step above an ERM's start-up duty. ``motor_directions`` (N, 3): motor
    i feels the force component along its unit direction (same frame as the force given), else all motors
    feel the magnitude.
    """

    f_min: float = 0.0          # N, start of the linear range
    f_max: float = 20.0         # N, saturation
    deadband: float = 0.0       # N, below it the intensity is 0
    min_intensity: float = 0.0  # intensity at the first force above the dead-band
    n_motors: int = 1
    motor_directions: tuple[tuple[float, float, float], ...] | None = None

    def __post_init__(self):
        if not (math.isfinite(self.f_min) and math.isfinite(self.f_max) and 0 <= self.f_min < self.f_max):
            raise ValueError(f"ForceFeedbackConfig needs 0 <= f_min < f_max (N), got f_min={self.f_min}, f_max={self.f_max}")
        if not (0 <= self.deadband < self.f_max):
            raise ValueError(f"ForceFeedbackConfig.deadband must be in [0, f_max={self.f_max}) N, got {self.deadband}")
        if not 0 <= self.min_intensity < 1:
            raise ValueError(f"ForceFeedbackConfig.min_intensity must be in [0, 1), got {self.min_intensity}")
        if not 1 <= int(self.n_motors) <= MAX_MOTORS:
            raise ValueError(f"ForceFeedbackConfig.n_motors must be 1..{MAX_MOTORS}, got {self.n_motors}")
        if self.motor_directions is not None:
            d = np.asarray(self.motor_directions, dtype=float)
            if d.shape != (self.n_motors, 3) or not np.isfinite(d).all() or (np.linalg.norm(d, axis=1) < 1e-9).any():
                raise ValueError(f"ForceFeedbackConfig.motor_directions must be {self.n_motors} non-zero 3-vectors, "
                                 f"got shape {d.shape}")


class ForceToIntensity:
    """Callable: force (N; scalar magnitude, (3,) force or (6,) wrench [force | torque]) -> (n_motors,) in [0, 1]."""

    def __init__(self, config: ForceFeedbackConfig | None = None):
        self.config = config or ForceFeedbackConfig()
        d = self.config.motor_directions
        self._dirs = None if d is None else np.asarray(d, float) / np.linalg.norm(np.asarray(d, float), axis=1, keepdims=True)

    def scalar(self, f: np.ndarray | float) -> np.ndarray:
        """Elementwise map of force magnitudes (N) to intensity."""
        c = self.config
        f = np.asarray(f, dtype=float)
        lin = np.clip((f - c.f_min) / (c.f_max - c.f_min), 0.0, 1.0)
        out = c.min_intensity + (1.0 - c.min_intensity) * lin
        return np.where((f < c.deadband) | (f <= 0.0), 0.0, out)   # no force, no vibration

    def __call__(self, force) -> np.ndarray:
        f = np.asarray(force, dtype=float)
        if f.shape not in ((), (1,), (3,), (6,)):
            raise ValueError(f"force must be a magnitude (N), a (3,) force or a (6,) wrench [force | torque], got shape {f.shape}")
        if not np.isfinite(f).all():
            raise ValueError(f"force must be finite, got {f.tolist()}")
        n = int(self.config.n_motors)
        if f.shape in ((), (1,)):
            if self._dirs is not None:
                raise ValueError("motor_directions need a (3,) force vector, got a magnitude")
            return np.full(n, float(self.scalar(abs(float(f.reshape(()))))))
        vec = f[:3]
        if self._dirs is None:
            return np.full(n, float(self.scalar(np.linalg.norm(vec))))
        return self.scalar(np.maximum(self._dirs @ vec, 0.0))


def intensity_to_duty(intensity) -> np.ndarray:
    """Intensity in [0, 1] -> uint16 duty 0..DUTY_MAX (rounded); NaN or out-of-range raises."""
    x = np.asarray(intensity, dtype=float).reshape(-1)
    if not np.isfinite(x).all() or (x < 0).any() or (x > 1).any():
        raise ValueError(f"intensity must be finite and in [0, 1], got {x.tolist()}")
    return np.rint(x * DUTY_MAX).astype(np.uint16)


# ---- protocol ---------------------------------------------------------------------------------------------
def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, MSB first, no final xor."""
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def encode_frame(duties, seq: int, msg_type: int = TYPE_SET_DUTY) -> bytes:
    """One frame (see the module docstring). ``duties``: N uint16 in 0..DUTY_MAX (empty for STOP)."""
    d = np.asarray(duties, dtype=np.int64).reshape(-1)
    if msg_type not in (TYPE_SET_DUTY, TYPE_STOP):
        raise ValueError(f"msg_type must be TYPE_SET_DUTY (1) or TYPE_STOP (2), got {msg_type}")
    if msg_type == TYPE_STOP and d.size:
        raise ValueError("a STOP frame carries no duties")
    if d.size > MAX_MOTORS or (d < 0).any() or (d > DUTY_MAX).any():
        raise ValueError(f"duties must be at most {MAX_MOTORS} values in 0..{DUTY_MAX}, got {d.tolist()}")
    if not 0 <= int(seq) <= 255:
        raise ValueError(f"seq must be 0..255, got {seq}")
    body = struct.pack("<BBBB", HEADER_LEN + 2 * d.size, msg_type, int(seq), d.size)
    body += struct.pack(f"<{d.size}H", *d.tolist())
    return SOF + body + struct.pack("<H", crc16_ccitt(body))


@dataclass
class Frame:
    msg_type: int
    seq: int
    duties: tuple[int, ...]


class FrameDecoder:
    """Streaming decoder: a byte-for-byte port of the state machine in ``tools/firmware/haptics_parser.c``.

    After a bad LEN the search for SOF0 SOF1 restarts at the next byte; a frame with a bad CRC, TYPE, COUNT
    or duty is dropped whole and the search restarts after its CRC.
    """

    _SOF0, _SOF1, _LEN, _BODY, _CRC_LO, _CRC_HI = range(6)

    def __init__(self):
        self._state = self._SOF0
        self._body = bytearray()
        self._len = 0
        self._crc = 0
        self.frames_ok = 0
        self.crc_errors = 0
        self.format_errors = 0   # bad LEN, COUNT, TYPE or duty range

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        for byte in data:
            st = self._state
            if st == self._SOF0:
                if byte == SOF[0]:
                    self._state = self._SOF1
            elif st == self._SOF1:
                if byte == SOF[1]:
                    self._state = self._LEN
                elif byte != SOF[0]:
                    self._state = self._SOF0
            elif st == self._LEN:
                if byte < HEADER_LEN or byte > HEADER_LEN + 2 * MAX_MOTORS or (byte - HEADER_LEN) % 2:
                    self.format_errors += 1
                    self._state = self._SOF1 if byte == SOF[0] else self._SOF0
                else:
                    self._len, self._body = byte, bytearray([byte])
                    self._state = self._BODY
            elif st == self._BODY:
                self._body.append(byte)
                if len(self._body) == 1 + self._len:
                    self._state = self._CRC_LO
            elif st == self._CRC_LO:
                self._crc, self._state = byte, self._CRC_HI
            else:
                self._crc |= byte << 8
                self._state = self._SOF0
                frame = self._finish()
                if frame is not None:
                    out.append(frame)
        return out

    def _finish(self) -> Frame | None:
        body = bytes(self._body)
        if crc16_ccitt(body) != self._crc:
            self.crc_errors += 1
            return None
        msg_type, seq, count = body[1], body[2], body[3]
        duties = struct.unpack_from(f"<{(self._len - HEADER_LEN) // 2}H", body, 4)
        if count != len(duties) or msg_type not in (TYPE_SET_DUTY, TYPE_STOP) or (msg_type == TYPE_STOP and count) \
                or any(x > DUTY_MAX for x in duties):
            self.format_errors += 1
            return None
        self.frames_ok += 1
        return Frame(msg_type, seq, tuple(duties))


# ---- sender -----------------------------------------------------------------------------------------------
@dataclass
class HapticsConfig:
    """Serial sender options; checked on construction. ``port`` is a device path or a pyserial URL."""

    port: str = "/dev/ttyUSB0"
    baudrate: int = 115200
    n_motors: int = 1
    max_rate_hz: float = 100.0     # frames per second at most; faster updates are merged (latest wins)
    keepalive_s: float = 0.05      # resend the last duties after this idle time (< firmware watchdog 0.2 s)
    reconnect_s: float | None = 1.0  # while degraded, try to reopen the port this often (None: never)
    write_timeout_s: float = 0.02

    def __post_init__(self):
        if not 1 <= int(self.n_motors) <= MAX_MOTORS:
            raise ValueError(f"HapticsConfig.n_motors must be 1..{MAX_MOTORS}, got {self.n_motors}")
        if not self.max_rate_hz > 0:
            raise ValueError(f"HapticsConfig.max_rate_hz must be > 0, got {self.max_rate_hz}")
        if not 0 < self.keepalive_s < FIRMWARE_WATCHDOG_S:
            raise ValueError(f"HapticsConfig.keepalive_s must be in (0, {FIRMWARE_WATCHDOG_S}) s (the firmware "
                             f"watchdog), got {self.keepalive_s}")
        if self.reconnect_s is not None and not self.reconnect_s > 0:
            raise ValueError(f"HapticsConfig.reconnect_s must be > 0 or None, got {self.reconnect_s}")
        if not self.baudrate > 0 or not self.write_timeout_s >= 0:
            raise ValueError(f"HapticsConfig baudrate/write_timeout_s invalid: {self.baudrate}, {self.write_timeout_s}")


@dataclass
class SenderStats:
    sent: int = 0           # frames written
    merged: int = 0         # updates replaced by a newer one before they were sent
    dropped: int = 0        # updates lost while degraded or on a write timeout
    errors: int = 0         # failed writes / opens
    keepalives: int = 0


class HapticsSender:
    """Rate-limited, fault-tolerant frame sender. Call :meth:`set_intensity` every loop step (or :meth:`poll`).

    ``port``: an open pyserial-like object (``write``, ``close``); if omitted, ``serial.serial_for_url`` opens
    ``config.port``. ``clock``: monotonic seconds (injectable for tests).
    """

    def __init__(self, config: HapticsConfig | None = None, port=None, clock: Callable[[], float] = time.monotonic):
        self.config = config or HapticsConfig()
        self.clock = clock
        self.stats = SenderStats()
        self.degraded = False
        self.last_error: str | None = None
        self._seq = 0
        self._duties = np.zeros(self.config.n_motors, dtype=np.uint16)   # last sent
        self._pending: np.ndarray | None = None
        self._last_send = -math.inf
        self._last_attempt = -math.inf
        self._port = port
        if self._port is None:
            self._open()

    def _open(self) -> bool:
        self._last_attempt = self.clock()
        try:
            import serial
        except ImportError as e:   # pyserial is pinned in requirements.txt
            raise ImportError("HapticsSender needs pyserial (pip install pyserial==3.5)") from e
        try:
            self._port = serial.serial_for_url(self.config.port, baudrate=self.config.baudrate, timeout=0,
                                               write_timeout=self.config.write_timeout_s)
        except (OSError, ValueError, serial.SerialException) as e:
            self._fail(f"cannot open haptics port {self.config.port!r}: {e}")
            return False
        if self.degraded:
            log.warning("haptics port %s reopened; force feedback resumed", self.config.port)
        self.degraded = False
        return True

    def _fail(self, msg: str) -> None:
        self.stats.errors += 1
        self.last_error = msg
        if not self.degraded:
            self.degraded = True
            text = f"{msg}. Force feedback is OFF (degraded mode); teleoperation continues."
            log.warning(text)
            warnings.warn(text, RuntimeWarning, stacklevel=3)
        if self._port is not None:
            try:
                self._port.close()
            except Exception:   # noqa: BLE001 - the port is already broken; closing is best effort
                pass
            self._port = None

    @property
    def seq(self) -> int:
        """Sequence number of the next frame."""
        return self._seq

    def set_intensity(self, intensity) -> bool:
        """Queue intensities ((n_motors,) or a scalar for all, in [0, 1]); returns True if a frame went out now."""
        x = np.asarray(intensity, dtype=float)
        if x.ndim == 0:
            x = np.full(self.config.n_motors, float(x))
        if x.shape != (self.config.n_motors,):
            raise ValueError(f"intensity must be a scalar or shape ({self.config.n_motors},), got {x.shape}")
        if self._pending is not None:
            self.stats.merged += 1
        self._pending = intensity_to_duty(x)
        return self.poll()

    def poll(self) -> bool:
        """Send the pending update if the rate allows, or a keep-alive; returns True if a frame was written."""
        now = self.clock()
        if self.degraded:
            if self._pending is not None:
                self.stats.dropped += 1
                self._pending = None
            if self.config.reconnect_s is None or now - self._last_attempt < self.config.reconnect_s \
                    or not isinstance(self.config.port, str):
                return False
            if not self._open():
                return False
        if self._pending is not None and now - self._last_send >= 1.0 / self.config.max_rate_hz - _EPS_S:
            duties, self._pending = self._pending, None
            return self._write(encode_frame(duties, self._seq), duties, now)
        if self._pending is None and now - self._last_send >= self.config.keepalive_s - _EPS_S:
            self.stats.keepalives += 1
            return self._write(encode_frame(self._duties, self._seq), self._duties, now)
        return False

    def _write(self, frame: bytes, duties: np.ndarray, now: float) -> bool:
        import serial
        try:
            n = self._port.write(frame)
        except serial.SerialTimeoutException as e:   # device not draining: drop this frame, stay connected
            self.stats.dropped += 1
            self.last_error = f"haptics write timeout: {e}"
            return False
        except (OSError, serial.SerialException) as e:   # port vanished (unplugged, closed pty)
            self._fail(f"haptics port {self.config.port!r} write failed: {e}")
            return False
        if n is not None and n != len(frame):
            self.stats.dropped += 1
            self.last_error = f"haptics short write {n} of {len(frame)} bytes"
        self._duties = duties.copy()
        self._seq = (self._seq + 1) & 0xFF
        self._last_send = now
        self.stats.sent += 1
        return True

    def stop(self) -> None:
        """Motors off now (a STOP frame), ignoring the rate limit; silent if degraded."""
        self._pending = None
        if not self.degraded and self._port is not None:
            self._write(encode_frame([], self._seq, TYPE_STOP), np.zeros(self.config.n_motors, np.uint16), self.clock())

    def close(self) -> None:
        """Send STOP and close the port."""
        self.stop()
        if self._port is not None:
            try:
                self._port.close()
            finally:
                self._port = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

"""Force feedback: 0-20 N mapping, the serial protocol (Python <-> C parser), a real pty, a vanishing port."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from admitdiff.teleop.haptics import (DUTY_MAX, TYPE_SET_DUTY, TYPE_STOP, ForceFeedbackConfig, ForceToIntensity,
                                      FrameDecoder, HapticsConfig, HapticsSender, crc16_ccitt, encode_frame,
                                      intensity_to_duty)

FIRMWARE = Path(__file__).resolve().parents[1] / "tools" / "firmware"


# ---- an independent decoder, written from the protocol table in docs/teleop.md ------------------------------
def _crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition: polynomial division of the message (init 0xFFFF)."""
    reg = 0xFFFF
    for byte in data:
        for i in range(7, -1, -1):
            bit = (byte >> i) & 1
            top = (reg >> 15) & 1
            reg = (reg << 1) & 0xFFFF
            if top ^ bit:
                reg ^= 0x1021
    return reg


def doc_decode(stream: bytes) -> tuple[list[tuple[int, int, list[int]]], int]:
    """-> ([(type, seq, duties)], bad frames). Scans for AA 55, LEN, body, CRC16-LE over LEN..body."""
    frames, bad, i = [], 0, 0
    while i + 1 < len(stream):
        if stream[i] != 0xAA or stream[i + 1] != 0x55:
            i += 1
            continue
        if i + 3 > len(stream):
            break
        n = stream[i + 2]
        end = i + 3 + n + 2
        if end > len(stream):
            break
        covered = stream[i + 2:i + 3 + n]
        crc = stream[end - 2] | (stream[end - 1] << 8)
        if _crc_bitwise(covered) != crc:
            bad += 1
            i += 2
            continue
        t, seq, count = stream[i + 3], stream[i + 4], stream[i + 5]
        duties = [stream[i + 6 + 2 * k] | (stream[i + 7 + 2 * k] << 8) for k in range(count)]
        assert n == 3 + 2 * count
        frames.append((t, seq, duties))
        i = end
    return frames, bad


# ---- mapping ---------------------------------------------------------------------------------------------------
def test_paper_mapping_0_10_20_30_newton():
    f2i = ForceToIntensity()
    np.testing.assert_allclose([f2i(f)[0] for f in (0.0, 10.0, 20.0, 30.0)], [0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(f2i(np.array([0.0, 6.0, -8.0]))[0], 0.5)         # |F| = 10 N
    np.testing.assert_allclose(f2i(np.array([0.0, 0.0, 20.0, 1.0, 2.0, 3.0]))[0], 1.0)   # wrench: force part


def test_mapping_deadband_range_and_directions():
    f2i = ForceToIntensity(ForceFeedbackConfig(f_min=2.0, f_max=12.0, deadband=1.0, min_intensity=0.2, n_motors=2))
    np.testing.assert_allclose(f2i(0.5), [0.0, 0.0])                            # below the dead-band
    np.testing.assert_allclose(f2i(1.5), [0.2, 0.2])                            # above it, below f_min
    np.testing.assert_allclose(f2i(7.0), [0.2 + 0.8 * 0.5] * 2)
    np.testing.assert_allclose(f2i(50.0), [1.0, 1.0])
    d = ForceToIntensity(ForceFeedbackConfig(n_motors=2, motor_directions=((0, 0, 1), (1, 0, 0))))
    np.testing.assert_allclose(d(np.array([-10.0, 0.0, 10.0])), [0.5, 0.0])     # only pushes along +dir count
    with pytest.raises(ValueError, match="f_min"):
        ForceFeedbackConfig(f_min=5, f_max=5)
    with pytest.raises(ValueError, match="finite"):
        f2i(np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        f2i(np.zeros(4))
    np.testing.assert_array_equal(intensity_to_duty([0.0, 0.5, 1.0]), [0, 500, DUTY_MAX])


# ---- protocol --------------------------------------------------------------------------------------------------
def test_crc_check_value_and_frame_layout():
    assert crc16_ccitt(b"123456789") == 0x29B1 == _crc_bitwise(b"123456789")
    f = encode_frame([0, 500, 1000], seq=7)
    assert f[:2] == b"\xAA\x55" and f[2] == 3 + 2 * 3 and f[3] == TYPE_SET_DUTY and f[4] == 7 and f[5] == 3
    assert struct.unpack_from("<3H", f, 6) == (0, 500, 1000)
    assert len(f) == 8 + 2 * 3
    assert doc_decode(f) == ([(TYPE_SET_DUTY, 7, [0, 500, 1000])], 0)
    assert doc_decode(encode_frame([], 9, TYPE_STOP)) == ([(TYPE_STOP, 9, [])], 0)
    with pytest.raises(ValueError, match="0..1000"):
        encode_frame([1001], 0)


def test_corrupted_frame_is_detected():
    good = [encode_frame([100 * k, 1000 - 100 * k], seq=k) for k in range(4)]
    bad = bytearray(good[1])
    bad[7] ^= 0x04                                                              # one flipped bit in a duty
    stream = b"\x00\x13" + good[0] + bytes(bad) + good[2] + b"\xAA" + good[3]
    frames, n_bad = doc_decode(stream)
    assert [s for _, s, _ in frames] == [0, 2, 3] and n_bad == 1
    dec = FrameDecoder()
    got = dec.feed(stream[:11]) + dec.feed(stream[11:])                           # split anywhere
    assert [(g.seq, list(g.duties)) for g in got] == [(s, d) for _, s, d in frames]
    assert dec.crc_errors == 1


# ---- the firmware's C parser, compiled natively -----------------------------------------------------------------
@pytest.fixture(scope="module")
def host_decode(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    exe = tmp_path_factory.mktemp("fw") / "host_decode"
    subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe),
                    str(FIRMWARE / "host_decode.c"), str(FIRMWARE / "haptics_parser.c")], check=True)
    return exe


def test_c_parser_decodes_python_frames(host_decode):
    rng = np.random.default_rng(0)
    sent, stream = [], bytearray()
    for seq in range(40):
        n = int(rng.integers(1, 9))
        duties = rng.integers(0, DUTY_MAX + 1, n).tolist()
        frame = bytearray(encode_frame(duties, seq))
        if seq % 10 == 5:
            frame[-1] ^= 0xFF                                                   # corrupt the CRC
        else:
            sent.append((seq, duties))
        stream += bytes(rng.integers(0, 256, int(rng.integers(0, 4)), dtype=np.uint8)) + frame
    stream += encode_frame([], 200, TYPE_STOP)
    out = subprocess.run([str(host_decode)], input=bytes(stream), capture_output=True, check=True).stdout.decode()
    lines = out.strip().splitlines()
    got = []
    for ln in lines:
        if ln.startswith("FRAME"):
            kv = dict(tok.split("=") for tok in ln.split()[1:])
            got.append((int(kv["type"]), int(kv["seq"]), [int(x) for x in kv["duty"].split(",") if x]))
    assert [(s, d) for t, s, d in got if t == TYPE_SET_DUTY] == sent
    assert got[-1] == (TYPE_STOP, 200, [])
    assert "crc=4" in lines[-1]


def test_python_decoder_is_the_c_state_machine(host_decode):
    """Same frames and the same error counts on a stream full of noise, truncations and false SOFs."""
    rng = np.random.default_rng(3)
    stream = bytearray()
    for seq in range(200):
        r = rng.random()
        frame = bytearray(encode_frame(rng.integers(0, DUTY_MAX + 1, int(rng.integers(0, 9))).tolist(), seq % 256))
        if r < 0.1:
            frame = frame[:int(rng.integers(1, len(frame)))]                    # truncated
        elif r < 0.2:
            frame[int(rng.integers(2, len(frame)))] ^= 1 << int(rng.integers(0, 8))   # bit error
        stream += bytes(rng.choice([0xAA, 0x55, 0x00, 0x13], int(rng.integers(0, 3)))) + frame
    out = subprocess.run([str(host_decode)], input=bytes(stream), capture_output=True, check=True).stdout.decode()
    c_frames = [ln for ln in out.splitlines() if ln.startswith("FRAME")]
    dec = FrameDecoder()
    py = dec.feed(bytes(stream))
    assert [f"FRAME type={f.msg_type} seq={f.seq} count={len(f.duties)} duty={','.join(map(str, f.duties))}"
            for f in py] == c_frames
    assert out.splitlines()[-1] == f"STATS ok={dec.frames_ok} crc={dec.crc_errors} format={dec.format_errors}"
    assert len(py) > 120 and dec.crc_errors > 0


def test_c_encoder_matches_python(host_decode):
    c = subprocess.run([str(host_decode), "--encode", "42", "0", "1", "999", "1000"], capture_output=True,
                       check=True).stdout
    assert c == encode_frame([0, 1, 999, 1000], 42)


def test_firmware_sources_are_valid_c():
    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    for src in ("stm32f103_haptics.c", "startup_stm32f103.c"):
        subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-fsyntax-only", str(FIRMWARE / src)],
                       check=True, cwd=FIRMWARE)


# ---- the sender -------------------------------------------------------------------------------------------------
class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _read_all(fd: int, wait: float = 0.3) -> bytes:
    import select
    out = b""
    end = time.monotonic() + wait
    while time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.02)
        if r:
            try:
                out += os.read(fd, 4096)
            except OSError:                                                     # EIO: no slave fd open any more
                break
            end = time.monotonic() + 0.05                                       # drain, then stop soon
    return out


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    name = os.ttyname(slave)
    yield master, slave, name
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def test_end_to_end_through_a_real_pty(pty_pair):
    master, slave, name = pty_pair
    clock = FakeClock()
    s = HapticsSender(HapticsConfig(port=name, n_motors=3, max_rate_hz=50.0), clock=clock)
    # our slave fd stays open: the master would read EIO once pyserial's fd closes with close() below
    f2i = ForceToIntensity(ForceFeedbackConfig(n_motors=3))
    sent = []
    for k, force in enumerate([0.0, 5.0, 10.0, 15.0, 20.0, 25.0]):
        clock.t += 0.02                                                         # exactly the 50 Hz interval
        assert s.set_intensity(f2i(force))
        sent.append(min(force / 20.0, 1.0))
    frames, bad = doc_decode(_read_all(master))
    assert bad == 0
    assert [seq for _, seq, _ in frames] == list(range(6))
    assert [d for _, _, d in frames] == [[round(1000 * i)] * 3 for i in sent]
    s.close()                                                                   # STOP frame on close
    frames, _ = doc_decode(_read_all(master))
    assert frames == [(TYPE_STOP, 6, [])]


def test_rate_limit_merges_and_keepalive_repeats(pty_pair):
    master, slave, name = pty_pair
    clock = FakeClock()
    s = HapticsSender(HapticsConfig(port=name, max_rate_hz=10.0, keepalive_s=0.05), clock=clock)
    assert s.set_intensity(0.1)                                                 # first frame goes out
    for x in (0.2, 0.3, 0.4):                                                   # 10 ms apart: merged
        clock.t += 0.01
        assert not s.set_intensity(x)
    clock.t += 0.07                                                             # 100 ms since the last send
    assert s.poll()                                                             # latest pending one wins
    clock.t += 0.06
    assert s.poll()                                                             # keep-alive of the same duty
    frames, _ = doc_decode(_read_all(master))
    assert [d for _, _, d in frames] == [[100], [400], [400]]
    assert s.stats.merged == 2 and s.stats.keepalives == 1 and s.stats.sent == 3


def test_vanishing_port_is_reported_not_raised(pty_pair):
    master, slave, name = pty_pair
    clock = FakeClock()
    s = HapticsSender(HapticsConfig(port=name, reconnect_s=0.5), clock=clock)
    os.close(slave)
    assert s.set_intensity(0.5)
    assert doc_decode(_read_all(master))[0] == [(TYPE_SET_DUTY, 0, [500])]
    os.close(master)                                                            # the device disappears
    clock.t += 0.1
    with pytest.warns(RuntimeWarning, match="degraded"):
        assert s.set_intensity(0.7) is False
    assert s.degraded and "write failed" in s.last_error
    for _ in range(5):                                                          # the loop keeps calling
        clock.t += 0.2
        assert s.set_intensity(0.9) is False                                    # reconnect attempts fail quietly
    assert s.stats.dropped >= 5 and s.stats.errors >= 2
    s.close()                                                                   # no exception either


def test_unopenable_port_starts_degraded():
    with pytest.warns(RuntimeWarning, match="cannot open"):
        s = HapticsSender(HapticsConfig(port="/dev/does-not-exist-haptics", reconnect_s=None))
    assert s.degraded and s.set_intensity(1.0) is False

"""Pure protocol pieces: unit conversion, reply parsing, Pelco frames, fault specs, errors."""

from __future__ import annotations

import errno
import math
import time

import pytest
from dvs_hw_serial_ptu.common import describe_open_error
from dvs_hw_serial_ptu.emulator import PelcoUnit, parse_faults, pelco_frame
from dvs_hw_serial_ptu.flir import FlirPtu, FlirPtuConfig, first_number, parse_reply
from dvs_hw_serial_ptu.pelco import PelcoD, PelcoDConfig, angle_from_hundredths, parse_frames

from dvs_hw.types import JointRates


def test_one_rad_per_s_is_1114_positions_per_s_at_185_1428_arcsec():
    a = FlirPtu(FlirPtuConfig())
    a.res = (185.1428, 185.1428)
    assert a.speed_to_pos(1.0, 0) == 1114
    assert a.speed_to_pos(-1.0, 1) == -1114
    assert a.speed_to_pos(0.0, 0) == 0
    assert a.speed_to_pos(10.0, 0) == 2902  # clamped to PU
    assert a.counters["clamped"] == 1
    assert math.isclose(a.pos_to_rad(1114, 0), 1.0, rel_tol=1e-3)
    b = FlirPtu(FlirPtuConfig(tilt_sign=-1))
    b.res = (23.142857, 23.142857)  # a D48E
    assert b.speed_to_pos(0.1, 1) == -891


@pytest.mark.parametrize("line, expect", [
    ("*", ("", "*", "")),
    ("* 185.1428 seconds arc per Pan position", ("", "*", "185.1428 seconds arc per Pan position")),
    ("PP * Current Pan position is -12", ("PP", "*", "Current Pan position is -12")),
    ("! Pan speed cannot exceed 2902 positions/sec", ("", "!", "Pan speed cannot exceed 2902 "
                                                      "positions/sec")),
    ("Initializing...", ("Initializing...", "", "")),
])
def test_parse_reply(line, expect):
    assert parse_reply(line) == expect


def test_first_number_handles_terse_verbose_and_fractions():
    assert first_number("185.1428 seconds arc per Pan position") == 185.1428
    assert first_number("Current Tilt position is -907") == -907
    assert first_number("23.142857") == 23.142857
    assert first_number("") is None


def test_pelco_frames_match_the_published_examples():
    assert pelco_frame(1, 0, 0, 0, 0).hex(" ") == "ff 01 00 00 00 00 01"  # stop
    assert pelco_frame(1, 0, 0x02, 0x20, 0).hex(" ") == "ff 01 00 02 20 00 23"  # right 0x20
    assert pelco_frame(1, 0, 0x4B, 0x23, 0x28).hex(" ") == "ff 01 00 4b 23 28 97"  # pan 90.00
    assert pelco_frame(1, 0, 0x51, 0, 0).hex(" ") == "ff 01 00 51 00 00 52"  # query pan
    assert pelco_frame(1, 0, 0x59, 0x30, 0x39).hex(" ") == "ff 01 00 59 30 39 c3"  # 123.45
    assert math.isclose(math.degrees(angle_from_hundredths(0x3039)), 123.45)
    assert math.isclose(math.degrees(angle_from_hundredths(34500)), -15.0)


def test_pelco_resync_skips_noise_and_bad_checksums():
    good = pelco_frame(1, 0, 0x59, 0x30, 0x39)
    bad = bytearray(good)
    bad[6] ^= 0x01
    frames, rest, skipped = parse_frames(b"\x13\x8f" + bytes(bad) + good + good[:3])
    assert frames == [good]
    assert rest == good[:3]
    assert skipped > 0


def test_pelco_speed_bytes_and_direction_bits():
    a = PelcoD(PelcoDConfig(rad_s_per_step=0.02))
    assert a.motion_bytes(JointRates(0.0, 0.0)) == (0, 0, 0)
    assert a.motion_bytes(JointRates(0.5, 0.0)) == (0x04, 25, 0)  # left = +pan
    assert a.motion_bytes(JointRates(-0.5, 0.0)) == (0x02, 25, 0)  # right
    assert a.motion_bytes(JointRates(0.0, 0.1)) == (0x10, 0, 5)  # down = +tilt
    assert a.motion_bytes(JointRates(0.0, -9.0)) == (0x08, 0, 63)  # clamped to 0x3F
    assert a.motion_bytes(JointRates(1e-4, 0.0)) == (0x04, 1, 0)  # at least one step


def test_pelco_unit_is_silent_on_bad_checksum_and_other_address():
    u = PelcoUnit(address=2)
    assert u.feed(pelco_frame(1, 0, 0x51, 0, 0)) == []
    f = bytearray(pelco_frame(2, 0, 0x51, 0, 0))
    f[6] ^= 0xFF
    assert u.feed(bytes(f)) == []
    out = u.feed(pelco_frame(2, 0, 0x51, 0, 0))
    assert [o.data for o in out] == [pelco_frame(2, 0, 0x59, 0, 0)]


def test_fault_specs():
    f = parse_faults("garbage@20,delay@30x2:0.5,silence@100x*,limit@40:T")
    assert [(x.kind, x.start, x.count, x.arg) for x in f] == [
        ("garbage", 20, 1, None), ("delay", 30, 2, "0.5"), ("silence", 100, None, None),
        ("limit", 40, 1, "T")]
    assert f[2].covers(10_000) and not f[2].covers(99)
    with pytest.raises(ValueError, match="KIND@N"):
        parse_faults("explode@3")


@pytest.mark.parametrize("code, words", [
    (errno.ENOENT, "does not exist"), (errno.EACCES, "permission denied"),
    (errno.EBUSY, "busy"), (errno.EAGAIN, "busy"), (errno.ECONNREFUSED, "refused")])
def test_open_errors_say_which_and_what_to_check(code, words):
    e = OSError(code, "x")
    assert words in describe_open_error("/dev/ttyUSB0", e)
    # pyserial's URL handlers put the errno only in the text
    assert words in describe_open_error("socket://h:1", Exception(f"could not: [Errno {code}] x"))


def _say(unit, text: str) -> bytes:
    return b"".join(o.data for o in unit.feed(text.encode()))


def test_flir_emulator_speaks_the_manual_replies():
    from dvs_hw_serial_ptu.emulator import FlirUnit

    u = FlirUnit()
    assert _say(u, "PP ") == b"PP * Current Pan position is 0\r\n"  # echo + verbose
    assert _say(u, "PR ") == b"PR * 185.1428 seconds arc per Pan position\r\n"
    assert _say(u, "ED ") == b"ED *\r\n"  # echoed as it arrived, then echo is off
    assert _say(u, "FT ") == b"*\r\n"
    assert _say(u, "PR TR PN TX ") == b"* 185.1428\r\n* 185.1428\r\n* -3090\r\n* 604\r\n"
    assert _say(u, "PS5000 ") == b"! Pan speed cannot exceed 2902 positions/sec\r\n"
    assert _say(u, "PS10 ") == b"! Pan speed cannot be less than 31 positions/sec\r\n"  # CI
    assert _say(u, "PP4000 ") == b"! Maximum allowable Pan position is 3090\r\n"
    assert _say(u, "XYZ ") == b"! Illegal Command Entered\r\n"
    assert _say(u, "C ") == b"* I\r\n"
    assert _say(u, "CV PS-1114 C ") == b"*\r\n*\r\n* V\r\n"  # signed in CV
    assert _say(u, "PS ") == b"* -1114\r\n"
    assert _say(u, "pp\r") == b"* 0\r\n"  # case-insensitive, CR delimits too


def test_flir_emulator_position_moves_and_await():
    from dvs_hw_serial_ptu.emulator import FlirUnit

    u = FlirUnit(echo=False, verbose=False)
    _say(u, "PS2000 PA20000 PP100 ")
    assert _say(u, "A ") == b""  # answered when the move ends
    deadline = time.monotonic() + 5.0
    out = b""
    while b"*" not in out and time.monotonic() < deadline:
        time.sleep(0.01)
        out += u.tick()
    assert out == b"*\r\n"
    assert _say(u, "PP ") == b"* 100\r\n"

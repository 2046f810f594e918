"""Pelco-D actuator against the emulator over real pseudo-terminals."""

from __future__ import annotations

import math
import time

import pytest
from dvs_hw_serial_ptu.pelco import PelcoD, PelcoDConfig

from dvs_hw.interfaces import DeviceError
from dvs_hw.types import JointRates

STEP = 1.0 / 63.0  # the emulator's rate_max 1 rad/s over 63 steps


def make(srv, ctx, closing, **kw):
    kw.setdefault("baud", srv.baud)
    kw.setdefault("timeout_s", 0.15)
    kw.setdefault("rad_s_per_step", STEP)
    return closing(PelcoD(PelcoDConfig(port=srv.url, **kw), ctx))


def rate(unit, axis, span=0.3):
    t0, *q0 = unit.sample()
    time.sleep(span)
    t1, *q1 = unit.sample()
    return (q1[axis] - q0[axis]) / (t1 - t0)


@pytest.mark.parametrize("ack", [False, True])
def test_velocity_and_position_feedback(wait_until, serve, ctx, closing, ack):
    unit, srv = serve("pelco", baud=9600, ack=ack)
    a = make(srv, ctx, closing, ack=ack, poll_hz=50)
    a.configure()
    assert a.info["feedback"] == "query"
    a.activate()
    a.command(JointRates(0.5, -0.25))  # bytes 32 (left) and 16 (up)
    assert wait_until(lambda: "ff 01 00 0c 20 10 3d" in unit.log)
    time.sleep(0.15)  # acceleration 20 rad/s^2
    assert math.isclose(rate(unit, 0), 32 * STEP, rel_tol=0.02)
    assert math.isclose(rate(unit, 1), -16 * STEP, rel_tol=0.02)
    assert wait_until(lambda: a.state().pan > 0.1 and a.state().tilt < -0.05)
    _, p, t = unit.sample()
    assert abs(a.state().pan - p) < 0.05 and abs(a.state().tilt - t) < 0.05
    a.deactivate()
    assert a.history[-1] == "STOP"
    assert wait_until(lambda: unit.log[-1] == "ff 01 00 00 00 00 01")
    assert a.stats()["faults"] == 0


def test_negative_tilt_wraps_and_unwraps(serve, ctx, closing):
    unit, srv = serve("pelco", baud=115200)
    unit.q = [math.radians(-20.0), math.radians(-15.0)]
    a = make(srv, ctx, closing)
    a.configure()
    st = a.state()
    assert math.isclose(math.degrees(st.pan), -20.0, abs_tol=0.01)
    assert math.isclose(math.degrees(st.tilt), -15.0, abs_tol=0.01)


def test_speed_frames_only_when_they_change(wait_until, serve, ctx, closing):
    unit, srv = serve("pelco", baud=115200)
    a = make(srv, ctx, closing, io="sync", query_position=False)
    a.activate()
    for _ in range(10):
        a.command(JointRates(0.2, 0.0))
    def moves():
        return [f for f in unit.log if f.split()[3] not in ("51", "53")]

    assert wait_until(lambda: len(moves()) >= 2)
    time.sleep(0.05)
    assert moves() == ["ff 01 00 00 00 00 01", "ff 01 00 04 0d 00 12"]


def test_dead_reckoning_without_queries(serve, ctx, closing, events):
    _, srv = serve("pelco", baud=115200, queries=False)
    a = make(srv, ctx, closing, io="sync", query_position=False, poll_hz=1000)
    a.activate()
    assert "ptu_blind" in events.kinds()
    a.command(JointRates(0.3, 0.0))
    time.sleep(0.2)
    a.command(JointRates(0.3, 0.0))
    assert a.state().pan > 0.0


def test_dead_reckoning_follows_the_loops_clock(serve, closing, events):
    """Lockstep runs: a blind unit's position integrates the commanded (quantised) rate over
    the simulated clock's time, not over however long the wall clock took."""
    from dvs_hw.clock import SimClock
    from dvs_hw.context import BuildContext

    clock = SimClock()
    _, srv = serve("pelco", baud=115200, queries=False)
    a = make(srv, BuildContext(clock=clock, emit=events), closing, io="sync",
             query_position=False, poll_hz=1000)
    a.activate()
    a.command(JointRates(0.3, -0.2))
    rate = a._cmd_rate  # what the speed bytes carry: 0.3 and -0.2 rad/s quantised
    assert rate[0] == pytest.approx(0.3, rel=0.05) and rate[1] == pytest.approx(-0.2, rel=0.05)
    time.sleep(0.2)  # wall time passes, simulated time does not
    clock.advance(1.5)
    a.command(JointRates(0.3, -0.2))
    st = a.state()
    assert st.pan == pytest.approx(1.5 * rate[0], abs=1e-9)
    assert st.tilt == pytest.approx(1.5 * rate[1], abs=1e-9)


def test_ack_for_another_frame_is_not_taken(serve, ctx, closing):
    """An ACK repeats the checksum of the frame it answers; one that does not is garbled."""
    _, srv = serve("pelco", baud=115200, ack=True)
    a = make(srv, ctx, closing, io="sync", ack=True, query_position=False, retries=0)
    a.activate()
    a.send(a.frame(0, 0, 0, 0), "STOP")  # a right ACK passes
    a._rx = b""
    from dvs_hw_serial_ptu.common import Transient

    class Wrong:  # the line delivers an ACK for some other frame
        def __init__(self, port):
            self.port = port

        def write(self, data):
            return self.port.write(data)

        def flush(self):
            self.port.flush()

        @property
        def in_waiting(self):
            return 4

        ack = bytes((0xFF, 1, 0x00, 0x55))

        def read(self, n):
            self.port.read(self.port.in_waiting or 1)
            return self.ack

    a.port = wrong = Wrong(a.port)
    move = a.frame(0, 0x04, 0x20, 0)
    with pytest.raises(Transient, match="not for this frame"):
        a.send(move, "MOVE")
    # an alarm: the checksum is the frame's plus the alarm byte, and the alarm is reported
    wrong.ack = bytes((0xFF, 1, 0x01, (move[6] + 0x01) & 0xFF))
    with pytest.raises(Transient, match="reports alarm 0x01") as e:
        a.send(move, "MOVE")
    assert e.value.kind == "unit_errors"


def test_wrong_address_does_not_answer(serve, ctx, closing):
    _, srv = serve("pelco", baud=115200, address=2)
    a = make(srv, ctx, closing, address=1, retries=1)
    with pytest.raises(DeviceError, match=r"does not answer.*address"):
        a.configure()


@pytest.mark.parametrize("kind, counter", [("garbage", "garbled"), ("silence", "timeouts")])
def test_transient_faults_retried(wait_until, serve, ctx, closing, kind, counter):
    unit, srv = serve("pelco", baud=115200)
    a = make(srv, ctx, closing, poll_hz=50)
    a.activate()
    assert wait_until(lambda: a.counters["polls"] > 2)
    unit.inject(kind)
    assert wait_until(lambda: a.counters[counter] >= 1 and a.counters["retries"] >= 1)
    n = a.counters["polls"]
    assert wait_until(lambda: a.counters["polls"] > n + 3)
    assert a.counters["faults"] == 0


def test_unplug_ends_in_a_stop_attempt(wait_until, serve, ctx, closing, events):
    unit, srv = serve("pelco", baud=115200)
    a = make(srv, ctx, closing, poll_hz=50)
    a.activate()
    a.command(JointRates(0.2, 0.0))
    unit.inject("disconnect", after=2)
    assert wait_until(lambda: a.counters["faults"] == 1)
    with pytest.raises(DeviceError):
        a.command(JointRates(0.2, 0.0))
    assert a.history[-1].startswith("STOP")
    assert "ptu_fault" in events.kinds()

"""FLIR PTU actuator against the emulator over real pseudo-terminals (pyserial on one end)."""

from __future__ import annotations

import math
import os
import tempfile
import time

import pytest
import serial
from dvs_hw_serial_ptu.emulator import ARCSEC
from dvs_hw_serial_ptu.flir import FlirPtu, FlirPtuConfig

from dvs_hw.interfaces import DeviceError, LifecycleError
from dvs_hw.types import JointRates

RES = 185.1428


def make(srv, ctx, closing, **kw):
    kw.setdefault("baud", srv.baud)
    kw.setdefault("timeout_s", 0.15)
    kw.setdefault("sync_quiet_s", 0.1)
    return closing(FlirPtu(FlirPtuConfig(port=srv.url, **kw), ctx))


def speed(unit, axis, span=0.3):
    """Positions/s measured by the emulator's own integration (exact under any load)."""
    t0, *p0 = unit.sample()
    time.sleep(span)
    t1, *p1 = unit.sample()
    return (p1[axis] - p0[axis]) / (t1 - t0)


def test_init_against_a_unit_with_banner_echo_and_verbose_on(serve, ctx, closing, events):
    unit, srv = serve("flir", baud=9600)  # power-up defaults: banner, reset, echo, verbose
    assert unit.echo and unit.verbose and unit.banner
    a = make(srv, ctx, closing, sync_quiet_s=0.25, loop_hz=30)
    a.configure()
    assert "Initializing" in a.info["power_up_text"]
    assert not unit.echo and not unit.verbose  # ED FT took
    assert unit.mode == "V"  # CV
    assert a.res == (RES, RES)  # the fraction, not 185
    assert a.pos_limits == (-3090, 3090, -907, 604)
    assert a.speed_bounds == (31, 2902, 31, 2902)
    assert math.isclose(a.limits.pan_max, 3090 * RES * ARCSEC)
    assert math.isclose(a.limits.tilt_min, -907 * RES * ARCSEC)
    assert math.isclose(a.limits.pan_rate_max, 2902 * RES * ARCSEC)
    assert unit.log[:2] == ["ED", "FT"]
    assert {"PR", "TR", "PN", "PX", "TN", "TX", "PL", "PU", "TL", "TU", "CV"} <= set(unit.log)
    assert "ptu_ready" in events.kinds()
    # 9600 baud (960 bytes/s) cannot carry 30 Hz updates (22 bytes) + 30 Hz polls (24): warned
    assert "ptu_rate_budget" in events.kinds()
    assert (a.budget["update_bytes"], a.budget["poll_bytes"]) == (22, 24)
    assert a.budget["utilisation"] > 1.0 and a.budget["max_rate_hz"] < 30


def test_banner_arriving_during_the_handshake_is_survived(serve, ctx, closing):
    unit, srv = serve("flir", baud=9600, reset_s=0.25)
    a = make(srv, ctx, closing, sync_quiet_s=0.02)  # too short: the banner comes later
    a.configure()
    assert a.res == (RES, RES) and a.pos_limits == (-3090, 3090, -907, 604)
    assert unit.mode == "V"


def test_commands_refused_until_active(serve, ctx, closing, events):
    _, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, loop_hz=100)
    a.configure()
    assert "ptu_rate_budget" not in events.kinds()  # 115200 baud carries 100 Hz
    with pytest.raises(LifecycleError):
        a.command(JointRates(0.1, 0.0))


@pytest.mark.parametrize("io", ["thread", "sync"])
def test_velocity_commands_move_the_joints_the_right_way_at_the_right_speed(wait_until,
        serve, ctx, closing, io):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io=io)
    a.activate()
    a.command(JointRates(0.3, -0.2))
    n_pan, n_tilt = round(0.3 / (RES * ARCSEC)), round(-0.2 / (RES * ARCSEC))
    assert (n_pan, n_tilt) == (334, -223)
    assert wait_until(lambda: f"PS{n_pan}" in unit.log and f"TS{n_tilt}" in unit.log)
    time.sleep(0.4)  # past the acceleration ramp (PA 2000 pos/s^2)
    assert math.isclose(speed(unit, 0), n_pan, rel_tol=0.02)
    assert math.isclose(speed(unit, 1), n_tilt, rel_tol=0.02)
    # the actuator's state follows the unit
    if io == "sync":
        a.command(JointRates(0.3, -0.2))
    assert wait_until(lambda: a.state().pan > 0.05 and a.state().tilt < -0.03)
    _, p, t = unit.sample()
    st = a.state()
    assert abs(st.pan - p * RES * ARCSEC) < 0.05 and abs(st.tilt - t * RES * ARCSEC) < 0.05
    a.deactivate()
    assert a.history[-1] == "H"
    assert wait_until(lambda: unit.log[-1] == "H")
    assert wait_until(lambda: abs(speed(unit, 0, 0.05)) < 1.0)


def test_speed_sent_only_when_it_changes(serve, ctx, closing):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", poll_hz=1000)
    a.activate()
    for _ in range(20):
        a.command(JointRates(0.1, 0.0))
    a.command(JointRates(0.2, 0.0))
    ps = [c for c in unit.log if c.startswith("PS")]
    assert ps == ["PS0", "PS111", "PS223"]  # PS0 from activation
    assert not [c for c in unit.log if c.startswith("TS") and c != "TS0"]
    assert unit.log.count("PP") >= 21  # polled every command at 1000 Hz


def test_limits_are_respected_and_stray_limit_events_reported(wait_until, serve, ctx, closing,
                                                              events):
    unit, srv = serve("flir", banner=False, pan_limits=(-300, 300))
    a = make(srv, ctx, closing)
    a.configure()
    assert math.isclose(a.limits.pan_max, 300 * RES * ARCSEC)
    a.activate()
    a.command(JointRates(1.0, 0.0))  # 1114 pos/s: at the limit in ~0.4 s
    assert wait_until(lambda: a.counters["limit_events"] >= 1)
    assert "ptu_limit" in events.kinds()
    _, p, _ = unit.sample()
    assert p == 300
    assert a.lifecycle.value == "active"  # a limit is not a fault
    # the next command is sent again although it is the same as before the limit
    a.command(JointRates(-1.0, 0.0))
    assert wait_until(lambda: unit.sample()[1] < 250)


@pytest.mark.parametrize("kind, arg, counter", [
    ("garbage", None, "garbled"), ("silence", None, "timeouts"),
    ("error", None, "unit_errors"), ("delay", "0.4", "timeouts"),
])
def test_transient_faults_are_retried_without_stopping(wait_until, serve, ctx, closing, events,
                                                        kind, arg, counter):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="thread", poll_hz=50)
    a.activate()
    a.command(JointRates(0.1, 0.0))
    assert wait_until(lambda: a.counters["polls"] > 3)
    unit.inject(kind, count=1, arg=arg)
    assert wait_until(lambda: a.counters[counter] >= 1 and a.counters["retries"] >= 1)
    polls = a.counters["polls"]
    assert wait_until(lambda: a.counters["polls"] > polls + 5)  # still running
    a.command(JointRates(0.2, 0.0))  # and still commanded
    assert wait_until(lambda: "PS223" in unit.log)
    assert a.counters["faults"] == 0
    assert "ptu_retry" in events.kinds()
    assert a.stats()[counter] >= 1


def test_short_delay_is_just_latency(serve, ctx, closing):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", timeout_s=0.5)
    a.activate()
    unit.inject("delay", count=3, arg="0.05")
    for _ in range(3):
        a.command(JointRates(0.0, 0.0))
    assert a.counters["timeouts"] == 0 and a.counters["retries"] == 0


def test_echo_mode_matches_replies_to_commands_after_a_late_reply(serve, ctx, closing):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", echo=True, poll_hz=1000, timeout_s=0.1)
    a.activate()
    assert unit.echo
    a.command(JointRates(0.1, 0.0))
    unit.inject("delay", count=1, arg="0.2")  # arrives after the retry started
    a.command(JointRates(0.2, 0.0))
    for _ in range(5):
        a.command(JointRates(0.2, 0.0))
    assert a.counters["timeouts"] >= 1 and a.counters["faults"] == 0
    _, p, _ = unit.sample()
    assert abs(a.state().pan - p * RES * ARCSEC) < 0.05


def test_stray_limit_event_is_not_a_reply(serve, ctx, closing, events):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", poll_hz=1000)
    a.activate()
    unit.inject("limit", count=1, arg="T")
    a.command(JointRates(0.1, 0.0))
    a.command(JointRates(0.1, 0.0))
    assert a.counters["limit_events"] == 1 and a.counters["garbled"] == 0
    assert any("tilt" in m for m in events.messages("ptu_limit"))


def test_persistent_silence_is_a_fault_that_ends_in_a_halt(wait_until, serve, ctx, closing,
                                                           events):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="thread", poll_hz=50, retries=2)
    a.activate()
    a.command(JointRates(0.3, 0.0))
    assert wait_until(lambda: a.counters["polls"] > 2)
    unit.inject("silence", count=None)
    assert wait_until(lambda: a.counters["faults"] == 1)
    with pytest.raises(DeviceError, match="does not answer"):
        a.command(JointRates(0.3, 0.0))
    with pytest.raises(DeviceError):
        a.state()
    assert a.history[-1] == "H"
    assert wait_until(lambda: unit.log[-1] == "H")  # the unit heard the halt
    assert wait_until(lambda: abs(speed(unit, 0, 0.05)) < 1.0)  # and stopped
    assert a.counters["timeouts"] >= 3 and a.counters["retries"] >= 2
    assert "ptu_fault" in events.kinds() and "ptu_halt" in events.kinds()
    a.stop()  # a zero rate after the fault halts again, never raises
    a.close()
    assert a.lifecycle.value == "closed"


def test_unplug_mid_run_ends_in_a_halt(wait_until, serve, ctx, closing, events):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="thread", poll_hz=50)
    a.activate()
    a.command(JointRates(0.2, 0.1))
    assert wait_until(lambda: a.counters["polls"] > 2)
    unit.inject("disconnect")
    assert wait_until(lambda: a.counters["faults"] == 1)
    with pytest.raises(DeviceError, match="unplugged"):
        a.command(JointRates(0.2, 0.1))
    assert a.history[-1].startswith("H")  # the last thing attempted is the halt
    assert {"ptu_fault", "ptu_halt_failed"} <= set(events.kinds())
    a.close()


def test_cable_disconnect_report_is_a_fault(serve, ctx, closing):
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", poll_hz=1000)
    a.activate()
    unit.inject("limit", arg="D")
    with pytest.raises(DeviceError, match="cable"):
        a.command(JointRates(0.1, 0.0))
    assert a.history[-1] == "H"


def test_missing_port():
    a = FlirPtu(FlirPtuConfig(port="/dev/ttyDOESNOTEXIST9"))
    with pytest.raises(DeviceError, match="does not exist"):
        a.configure()


def test_busy_port(serve, ctx, closing):
    _, srv = serve("flir", banner=False)
    other = serial.Serial(srv.url, 115200, exclusive=True)
    try:
        a = make(srv, ctx, closing)
        with pytest.raises(DeviceError, match="busy"):
            a.configure()
    finally:
        other.close()


@pytest.mark.skipif(os.geteuid() == 0, reason="root opens any device")
def test_not_permitted_port():
    with tempfile.NamedTemporaryFile() as f:
        os.chmod(f.name, 0)
        with pytest.raises(DeviceError, match="permission denied"):
            FlirPtu(FlirPtuConfig(port=f.name)).configure()


def test_unit_that_does_not_answer(serve, ctx, closing):
    unit, srv = serve("flir", banner=False, faults=None)
    unit.inject("silence", count=None)
    a = make(srv, ctx, closing, retries=1)
    with pytest.raises(DeviceError, match=r"does not answer.*baud"):
        a.configure()
    assert a.port is None  # released


def test_wrong_baud_rate_is_named(serve, ctx, closing):
    _, srv = serve("flir", baud=9600, banner=False)
    a = make(srv, ctx, closing, baud=19200, retries=1)
    with pytest.raises(DeviceError, match="wrong baud rate"):
        a.configure()


def test_tcp_socket_url(serve, ctx, closing):
    unit, srv = serve("flir", tcp=True)
    assert srv.url.startswith("socket://127.0.0.1:")
    a = make(srv, ctx, closing, io="sync", poll_hz=1000)
    a.activate()
    a.command(JointRates(0.0, 0.2))
    assert "TS223" in unit.log
    a.close()


@pytest.mark.parametrize("delay", [0.25, 0.35, 0.6, 0.7])
def test_a_late_reply_without_echo_does_not_leave_the_replies_one_behind(serve, ctx, closing,
                                                                         delay):
    """FLIR replies do not name what they answer: after a timed-out try (timeout 0.15 s), its
    late ``* pos`` lines must not be read as the next poll's (that stayed one poll behind for
    good). Depending on when the late replies come they are drained while the line must stay
    quiet before a retry, or they land in a retry's read, where its marker pair sorts them
    out; at 0.7 s and more, the first retry's own marker arrives in the second retry's read,
    which is why each retry's marker is another query pair."""
    unit, srv = serve("flir", banner=False)
    a = make(srv, ctx, closing, io="sync", poll_hz=1000)
    a.activate()
    assert not unit.echo
    a.command(JointRates(0.5, 0.0))
    time.sleep(0.1)
    unit.inject("delay", count=1, arg=str(delay))
    a.command(JointRates(0.5, 0.0))
    assert a.counters["timeouts"] >= 1 and a.counters["faults"] == 0
    # (which path caught the late pair depends on scheduling; the positions below must hold)
    for _ in range(6):
        time.sleep(0.1)  # 0.05 rad per poll interval at 0.5 rad/s: a lag would show
        a.command(JointRates(0.5, 0.0))
        _, p, _ = unit.sample()
        assert abs(a.state().pan - p * RES * ARCSEC) < 0.01

import math

import numpy as np
import pytest

from dvs_hw.safety import Safety, SafetyConfig
from dvs_hw.types import JointLimits, JointRates, JointState

LIM = JointLimits(-1.0, 1.0, -0.5, 0.5, 1.0, 2.0)
DT = 0.01


def make(**kw):
    s = Safety(SafetyConfig(accel_max=(1e6, 1e6), limit_margin_deg=0.0, **kw), LIM)
    s.saw_frame(0)
    return s


def test_rate_limit_preserves_direction():
    s = make()
    r = s.filter(JointRates(2.0, 1.0), JointState(0, 0), 0, DT, True)
    assert r.rates.pan == pytest.approx(1.0) and r.rates.tilt == pytest.approx(0.5)
    assert "rate_limit" in r.active
    assert s.counts["rate_limit"] == 1
    assert s.drain_events()[0].kind == "safety.rate_limit"


def test_accel_limit_scales_the_change():
    s = Safety(SafetyConfig(accel_max=(10.0, 10.0), limit_margin_deg=0.0), LIM)
    s.saw_frame(0)
    r = s.filter(JointRates(1.0, 0.5), JointState(0, 0), 0, DT, True)
    # max change per tick is 0.1 rad/s on the worst axis; the change keeps its direction
    assert r.rates.pan == pytest.approx(0.1) and r.rates.tilt == pytest.approx(0.05)
    assert "accel_limit" in r.active


def test_position_bound_never_crosses_a_limit_within_one_period():
    s = make()
    r = s.filter(JointRates(1.0, 0.0), JointState(0.995, 0.0), 0, DT, True)
    assert 0.995 + r.rates.pan * DT <= 1.0 + 1e-12
    assert r.rates.pan == pytest.approx(0.5)
    assert "position_limit" in r.active
    # moving away from the limit is untouched
    r = s.filter(JointRates(-1.0, 0.0), JointState(0.995, 0.0), 1, DT, True)
    assert r.rates.pan == pytest.approx(-1.0)


def test_soft_limits_within_device_limits():
    s = Safety(SafetyConfig(soft_limits_deg=(-10, 10, -5, 5), limit_margin_deg=0,
                            accel_max=(1e6, 1e6)), LIM)
    s.saw_frame(0)
    q = math.radians(10)
    r = s.filter(JointRates(0.5, 0.0), JointState(q, 0.0), 0, DT, True)
    assert r.rates.pan == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="each min must be below its max"):
        SafetyConfig(soft_limits_deg=(10, -10, -5, 5))


def test_watchdog_on_stale_frame():
    s = make(frame_timeout_s=0.1)
    r = s.filter(JointRates(0.2, 0.1), JointState(0, 0), int(0.05e9), DT, True)
    assert not r.rates.is_zero()
    r = s.filter(JointRates(0.2, 0.1), JointState(0, 0), int(0.2e9), DT, True)
    assert r.rates.is_zero() and "watchdog" in r.active
    s.saw_frame(int(0.2e9))
    r = s.filter(JointRates(0.2, 0.1), JointState(0, 0), int(0.21e9), DT, True)
    assert not r.rates.is_zero()
    kinds = [e.kind for e in s.drain_events()]
    assert kinds == ["safety.watchdog", "safety.watchdog.end"]


def test_hold_is_an_immediate_zero_whatever_the_acceleration_limit():
    s = Safety(SafetyConfig(accel_max=(5.0, 5.0), limit_margin_deg=0.0), LIM)
    s.saw_frame(0)
    for i in range(100):  # ramp up to 0.9 rad/s under the acceleration limit
        r = s.filter(JointRates(0.9, 0.0), JointState(0, 0), i, DT, True)
    assert r.rates.pan == pytest.approx(0.9)
    r = s.filter(None, JointState(0, 0), 101, DT, False)
    assert r.rates.is_zero() and r.active == ("target_lost",)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_desired_rate_holds(bad):
    s = make()
    r = s.filter(JointRates(bad, 0.1), JointState(0, 0), 0, DT, True)
    assert r.rates.is_zero() and "nonfinite" in r.active
    assert s.drain_events()[0].kind == "safety.nonfinite"


@pytest.mark.parametrize("kw", [{"rate_max": (-1.0, 1.0)}, {"rate_max": (0.0, 1.0)},
                                {"accel_max": (-1.0, 1.0)}, {"accel_max": (0.0, 0.0)}])
def test_non_positive_limits_rejected(kw):
    with pytest.raises(ValueError, match="greater than 0"):
        SafetyConfig(**kw)


def test_empty_limit_range_rejected():
    # soft limits that do not overlap the device's: nowhere to go
    with pytest.raises(ValueError, match="no room for the pan joint"):
        Safety(SafetyConfig(soft_limits_deg=(100, 120, -5, 5)), LIM)
    # a margin wider than half the range
    with pytest.raises(ValueError, match="no room for the tilt joint"):
        Safety(SafetyConfig(soft_limits_deg=(-10, 10, -0.2, 0.2), limit_margin_deg=0.5), LIM)


def test_target_lost_holds_and_watchdog_after_track_timeout():
    s = make(track_timeout_s=0.1, frame_timeout_s=10)
    s.filter(JointRates(0.2, 0.1), JointState(0, 0), 0, DT, True)
    r = s.filter(None, JointState(0, 0), int(0.05e9), DT, False)
    assert r.rates.is_zero() and "target_lost" in r.active and "watchdog" not in r.active
    r = s.filter(None, JointState(0, 0), int(0.2e9), DT, False)
    assert "watchdog" in r.active
    # re-acquired: commands flow again
    r = s.filter(JointRates(0.2, 0.1), JointState(0, 0), int(0.3e9), DT, True)
    assert not r.rates.is_zero()


def test_lost_abort_policy():
    s = make(on_lost="abort", lost_abort_s=0.5, track_timeout_s=10, frame_timeout_s=10)
    assert s.filter(None, JointState(0, 0), 0, DT, False).abort is None
    r = s.filter(None, JointState(0, 0), int(0.6e9), DT, False)
    assert r.abort and "lost" in r.abort


def test_rules_applied_in_order_rate_then_position():
    s = make()
    # rate limit first scales (4, 0) to (1, 0); position bound then clips to the limit distance
    r = s.filter(JointRates(4.0, 0.0), JointState(0.999, 0.0), 0, DT, True)
    assert r.rates.pan == pytest.approx(0.1)
    assert r.active[:2] == ("rate_limit", "position_limit")
    assert np.isfinite(r.rates.tilt)

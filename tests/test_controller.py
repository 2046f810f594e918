import math

import pytest

from dvs_hw.controller import Controller, ControllerConfig, k0_for_error_bound
from dvs_hw.types import Intrinsics, Track

INTR = Intrinsics(320, 240, 400.0, 400.0, 159.5, 119.5)


def track(x, y, alpha=1.0, rect=None, ok=True):
    return Track(ok=ok, stamp_ns=0, centroid=(x, y), alpha_raw=alpha, alpha_rectified=rect)


def test_depth_invariant_signs_and_magnitudes_by_hand():
    c = Controller(ControllerConfig(k0=2.0))
    # target right of and below centre, at a quarter of the template area (twice as far)
    r = c.step(track(40.0, 20.0, alpha=0.25), INTR)
    k = 2.0 * math.sqrt(0.25)  # = 1.0
    assert r.gain == pytest.approx(k)
    assert r.omega_2 == pytest.approx(k * 40.0 / 400.0)  # pan toward +x: positive
    assert r.omega_1 == pytest.approx(-k * 20.0 / 400.0)  # target below: tilt down (negative)
    assert r.omega_2 > 0 and r.omega_1 < 0


def test_constant_gain_ignores_alpha():
    c = Controller(ControllerConfig(k0=2.0, law="constant"))
    r = c.step(track(-40.0, -20.0, alpha=9.0), INTR)
    assert r.gain == 2.0
    assert r.omega_2 == pytest.approx(-0.2)
    assert r.omega_1 == pytest.approx(0.1)


def test_rectified_preferred_raw_fallback_and_source_choice():
    c = Controller(ControllerConfig(k0=1.0))
    assert c.step(track(1, 1, alpha=0.25, rect=4.0), INTR).gain == pytest.approx(2.0)
    assert c.step(track(1, 1, alpha=0.25, rect=None), INTR).gain == pytest.approx(0.5)
    raw = Controller(ControllerConfig(k0=1.0, alpha_source="raw"))
    assert raw.step(track(1, 1, alpha=0.25, rect=4.0), INTR).gain == pytest.approx(0.5)


def test_gain_bounds_and_alpha_clamp():
    c = Controller(ControllerConfig(k0=2.0, k_max=5.0, k_min=0.5, alpha_min=0.01))
    assert c.gain(100.0) == 5.0  # 2*10 capped
    assert c.gain(1e-6) == pytest.approx(0.5)  # clamp alpha then k_min
    assert c.gain(float("nan")) == 2.0  # no measurement: nominal gain


def test_lost_track_gives_no_command():
    assert Controller().step(track(10, 10, ok=False), INTR) is None


def test_bounds_validation():
    with pytest.raises(ValueError, match="alpha_min"):
        ControllerConfig(alpha_min=2.0, alpha_max=1.0)
    with pytest.raises(ValueError, match="k_min"):
        ControllerConfig(k_min=3.0, k_max=1.0)


def test_k0_helper_matches_eq19():
    d = k0_for_error_bound(error_px=20.0, v_lateral=0.5, z0=3.0, f=400.0)
    assert d.k0 == pytest.approx(400 * 0.5 / (3 * 20))
    # with the constant gain the radius scales with 1/z: 3x larger at 1 m than at 3 m
    assert d.constant_gain_error_px[1.0] == pytest.approx(60.0)
    assert d.constant_gain_error_px[3.0] == pytest.approx(20.0)
    assert "K0 =" in d.explain()
    dz = k0_for_error_bound(20.0, 0.5, 3.0, 400.0, v_depth=0.6)
    assert dz.k0 == pytest.approx((400 * 0.5 / 20 + 0.6) / 3)
    with pytest.raises(ValueError, match="error_px"):
        k0_for_error_bound(0.0, 0.5, 3.0, 400.0)

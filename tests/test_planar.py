import math

import cv2
import numpy as np
import pytest

from dvs_hw.geometry import apply_h
from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trajectory import Static
from dvs_hw.types import JointRates


def rig(**kw):
    r = PlanarRig(PlanarConfig(**kw))
    r.configure()
    r.camera().activate()
    r.actuator().activate()
    r.advance_to(0.0)
    return r


def test_render_matches_ground_truth_corners():
    r = rig(trajectory=Static(position=(2.0, 0.3, -0.2), yaw_deg=30, pitch_deg=-20),
            background="uniform", texture="plain:0,128,255")
    f = r.camera().read()
    mask = cv2.inRange(f.image, (0, 100, 200), (40, 160, 255))
    area = cv2.countNonZero(mask)
    from dvs_hw.geometry import polygon_area

    assert area == pytest.approx(polygon_area(f.truth.corners), rel=0.02)
    m = cv2.moments(mask, binaryImage=True)
    u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
    cx, cy = r.intr.cx, r.intr.cy
    assert u - cx == pytest.approx(f.truth.centroid[0], abs=0.5)
    assert v - cy == pytest.approx(f.truth.centroid[1], abs=0.5)
    # the homography maps template corners onto the current ones
    tv = r.template_view()
    assert np.allclose(apply_h(f.truth.H, tv.corners), f.truth.corners, atol=1e-6)


def test_alpha_truth_is_depth_ratio():
    r = rig(z0=3.0, trajectory=Static(position=(1.5, 0.0, 0.0)))
    f = r.camera().read()
    assert f.truth.alpha == pytest.approx(4.0)
    assert f.truth.alpha_raw == pytest.approx(4.0, rel=1e-6)  # fronto-parallel, on axis


def test_focal_px_overrides_fov_and_sets_the_target_size_in_pixels():
    r = rig(width=320, height=240, focal_px=400.0, z0=2.0,
            trajectory=Static(position=(2.0, 0.0, 0.0)), target_size=(0.5, 0.5))
    f = r.camera().read()
    assert (f.intrinsics.fx, f.intrinsics.fy) == (400.0, 400.0)
    assert (f.intrinsics.cx, f.intrinsics.cy) == (159.5, 119.5)
    side = 400.0 * 0.5 / 2.0  # f * size / depth
    from dvs_hw.geometry import polygon_area

    assert polygon_area(f.truth.corners) == pytest.approx(side * side, rel=1e-6)
    assert f.seq == 1 and r.camera().read().seq == 2


def test_positive_pan_moves_image_right_positive_tilt_moves_it_up():
    r = rig(trajectory=Static(position=(3.0, 0.0, 0.0)), joints={"lag_s": 0.0})
    r.actuator().command(JointRates(0.2, 0.0))
    r.advance_to(0.5)
    x, y = r.camera().read().truth.centroid
    assert x > 5 and abs(y) < 0.5  # camera turned left, target appears right
    r.actuator().command(JointRates(-0.2, 0.2))
    r.advance_to(1.0)
    x, y = r.camera().read().truth.centroid
    assert y < -5  # camera turned down, target appears higher


def test_joint_limits_hold():
    r = rig(joints={"pan_min_deg": -10, "pan_max_deg": 10, "lag_s": 0.0})
    r.actuator().command(JointRates(2.0, 0.0))
    r.advance_to(2.0)
    st = r.actuator().state()
    assert st.pan == pytest.approx(math.radians(10))
    assert st.pan_rate == 0.0


def test_acceleration_bound():
    r = rig(joints={"lag_s": 0.0, "accel_max": 10.0})
    r.actuator().command(JointRates(1.0, 0.0))
    r.advance_to(0.01)
    assert r.actuator().state().pan_rate == pytest.approx(10.0 * 0.01)


def test_first_order_lag():
    r = rig(joints={"lag_s": 0.05, "accel_max": 1e6})
    r.actuator().command(JointRates(1.0, 0.0))
    r.advance_to(0.05)  # one time constant: 1 - 1/e of the step, within discretisation
    assert r.actuator().state().pan_rate == pytest.approx(1 - math.exp(-1), abs=0.01)
    r.advance_to(0.5)
    assert r.actuator().state().pan_rate == pytest.approx(1.0, abs=1e-3)


def test_degradations_are_deterministic():
    a = rig(noise_std=5.0, blur_sigma=1.0, brightness=0.8).camera().read().image
    b = rig(noise_std=5.0, blur_sigma=1.0, brightness=0.8).camera().read().image
    assert np.array_equal(a, b)


def test_bad_texture_path_is_a_clear_error(tmp_path):
    r = PlanarRig(PlanarConfig(texture=str(tmp_path / "missing.png")))
    with pytest.raises(FileNotFoundError, match="cannot read an image"):
        r.configure()
    with pytest.raises(ValueError, match="plain:B,G,R"):
        PlanarRig(PlanarConfig(texture="plain:1,2")).configure()

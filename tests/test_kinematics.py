import math

import numpy as np
import pytest

from dvs_hw.kinematics import KinematicsConfig, PanTiltKinematics
from dvs_hw.types import CameraRates, JointState


def test_default_mount_axes():
    k = PanTiltKinematics()
    R = k.camera_rotation(0.0, 0.0)
    assert np.allclose(R[:, 2], [1, 0, 0])  # optical axis forward
    assert np.allclose(R[:, 0], [0, -1, 0])  # image right = base right (-y)
    # positive pan turns the optical axis left (+y), positive tilt turns it down (-z)
    assert k.camera_rotation(0.1, 0.0)[1, 2] > 0
    assert k.camera_rotation(0.0, 0.1)[2, 2] < 0


def test_mapping_at_zero_tilt_is_sign_flip():
    k = PanTiltKinematics()
    q = k.to_joint(CameraRates(0.1, 0.2), JointState(0.0, 0.0))
    assert q.tilt == pytest.approx(-0.1)  # omega_1 > 0 (look up) = negative tilt
    assert q.pan == pytest.approx(-0.2)  # omega_2 > 0 (look right) = negative pan


@pytest.mark.parametrize("tilt_deg", [0, 30, 60, 75])
def test_jacobian_mode_realises_the_requested_rates(tilt_deg):
    k = PanTiltKinematics()
    st = JointState(0.3, math.radians(tilt_deg))
    want = CameraRates(0.05, 0.2)
    w = k.to_camera(k.to_joint(want, st), st)
    assert w[0] == pytest.approx(0.05)
    assert w[1] == pytest.approx(0.2)
    # pan rate grows as 1/cos(tilt)
    assert abs(k.to_joint(want, st).pan) == pytest.approx(0.2 / math.cos(st.tilt))


def test_ideal_mode_falls_short_near_large_tilt():
    ideal = PanTiltKinematics(KinematicsConfig(mode="ideal"))
    st = JointState(0.0, math.radians(60))
    w = ideal.to_camera(ideal.to_joint(CameraRates(0.0, 0.2), st), st)
    assert w[1] == pytest.approx(0.2 * 0.5)  # only cos(60 deg) of the pan rate reaches the camera


def test_singularity_bound():
    k = PanTiltKinematics(KinematicsConfig(min_singular=0.2))
    st = JointState(0.0, math.radians(89.9))
    q = k.to_joint(CameraRates(0.0, 0.1), st)
    assert abs(q.pan) == pytest.approx(0.1 / 0.2)


def test_invalid_mount_rejected():
    with pytest.raises(ValueError, match="rotation"):
        KinematicsConfig(camera_rotation=((1, 0, 0), (0, 1, 0), (0, 0, -1)))
    with pytest.raises(ValueError, match="non-zero"):
        KinematicsConfig(pan_axis=(0, 0, 0))


UPSIDE_DOWN = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # camera rolled 180 deg


def test_upside_down_mount_maps_through_its_own_axes():
    k = PanTiltKinematics(KinematicsConfig(camera_rotation=UPSIDE_DOWN))
    assert np.allclose(k.camera_rotation(0.0, 0.0)[:, 2], [1, 0, 0])  # still looks forward
    q = k.to_joint(CameraRates(0.1, 0.2), JointState(0.0, 0.0))
    assert q.tilt == pytest.approx(0.1) and q.pan == pytest.approx(0.2)  # both flipped


@pytest.mark.parametrize("model", ["matched", "default"])
def test_closed_loop_with_a_configured_mount(base_cfg, model):
    """The rig's camera hangs upside down (rig.kinematics): the controller's kinematics must
    say so too. Matched, the loop centres the target; with the default mount it drives the
    camera away and loses it."""
    from dvs_hw.app import run_loop
    from dvs_hw.config import parse_config

    mount = {"camera_rotation": [list(r) for r in UPSIDE_DOWN]}
    base_cfg["rig"].update(kinematics=mount, trajectory={"type": "static",
                                                         "position": [3.0, 0.4, 0.25]})
    if model == "matched":
        base_cfg["kinematics"] = mount
    base_cfg["safety"] = {"on_lost": "abort", "lost_abort_s": 0.5}
    s = run_loop(parse_config(base_cfg), duration_s=3.0)
    err = s["tracking"]["centroid_error_px"]
    if model == "matched":
        assert s["exit"]["code"] == 0 and s["tracking"]["lost"] == 0
        assert err["max"] > 15.0  # it started 22 px off-centre ...
        assert err["rms"] < 8.0  # ... and was centred within the first second
    else:
        assert s["exit"]["code"] != 0 or s["tracking"]["lost"] > 0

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

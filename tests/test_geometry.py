import math

import numpy as np
import pytest

from dvs_hw.geometry import (
    apply_h,
    jacobian_det,
    plane_homography,
    polygon_area,
    polygon_centroid,
    rectified_alpha_from_pose,
    warped_area,
)
from dvs_hw.kinematics import rotation

K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])
SQ = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])


def test_polygon_area_and_centroid():
    sq = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
    assert polygon_area(sq) == 2.0
    assert polygon_centroid(sq) == pytest.approx((1.0, 0.5))


def test_jacobian_det_integrates_to_warped_area():
    R = rotation(np.array([0.0, 1.0, 0.0]), 0.7)
    H = plane_homography(K, R, np.array([0.1, 0.0, 2.0]))
    # numeric integral of det(DH) over the plane square equals the image area
    xs = np.linspace(-0.25, 0.25, 401)
    X, Y = np.meshgrid(0.5 * (xs[1:] + xs[:-1]), 0.5 * (xs[1:] + xs[:-1]))
    pts = np.column_stack([X.ravel(), Y.ravel()])
    integral = jacobian_det(H, pts).sum() * (xs[1] - xs[0]) ** 2
    assert integral == pytest.approx(warped_area(H, SQ), rel=1e-4)


@pytest.mark.parametrize("angle_deg", [0, 20, 40, 60])
def test_rectified_alpha_both_ways_is_rotation_free(angle_deg):
    z0, z = 3.0, 2.0
    H0 = plane_homography(K, np.eye(3), np.array([0, 0, z0]))
    tmpl = apply_h(H0, SQ)
    R = rotation(np.array([0.0, 1.0, 0.0]), math.radians(angle_deg))
    t = np.array([0.0, 0.0, z])
    area = warped_area(plane_homography(K, R, t), SQ)
    raw = area / polygon_area(tmpl)
    truth = (z0 / z) ** 2
    # eq. 27 is exact for a known pose; eq. 26 measures the rotated template at z0, whose
    # perspective foreshortening differs slightly from that at z (1.3% at 60 deg, z0/z = 1.5)
    a = rectified_alpha_from_pose(R, t, z0, K, tmpl, area, "translation")
    assert a == pytest.approx(truth, rel=1e-9)
    a = rectified_alpha_from_pose(R, t, z0, K, tmpl, area, "rotation")
    assert a == pytest.approx(truth, rel=0.02)
    if angle_deg:
        assert raw < truth * 0.99  # the raw ratio falls as the target turns away
    with pytest.raises(ValueError, match="method"):
        rectified_alpha_from_pose(R, t, z0, K, tmpl, area, "both")

"""ArUco tracker and the rectification math (eq. 26/27, decomposition choice)."""

from __future__ import annotations

import math
from itertools import pairwise

import cv2
import numpy as np
import pytest

from dvs_hw import registry
from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trackers.aruco import ArucoConfig, ArucoTracker
from dvs_hw.trackers.rectify import HomographyDecomposer, quad_centre, rectify
from dvs_hw.trajectory import target_rotation
from dvs_hw.types import Frame


def _rig(**kw):
    rig = PlanarRig(PlanarConfig(**kw))
    rig.configure()
    return rig, rig.template_view(), rig.kin.camera_rotation(0.0, 0.0)


@pytest.mark.parametrize(("yaw", "pitch", "pos"), [
    (0, 0, (3, 0, 0)), (60, 0, (3, 0, 0)), (0, -60, (3, 0, 0)), (-45, 20, (2, 0.2, -0.1)),
    (30, 30, (6, -0.5, 0.3)), (0, 0, (1.5, 0, 0))])
def test_exact_homography_gives_true_alpha(yaw, pitch, pos):
    rig, tv, R_wc = _rig()
    dec = HomographyDecomposer(tv.intrinsics.K, tv.intrinsics.K, tv.corners, tv.z0)
    _, gt = rig.render(R_wc, np.array(pos, float),
                       target_rotation(math.radians(yaw), math.radians(pitch)), noise=False)
    r = rectify(dec, gt.H)
    assert r.alpha_raw == pytest.approx(gt.alpha_raw, rel=1e-9)
    assert r.alpha_translation == pytest.approx(gt.alpha, rel=1e-6)  # eq. 27 is exact
    assert r.alpha_rotation == pytest.approx(gt.alpha, rel=0.015)  # eq. 26: perspective
    assert np.allclose(r.pose.matrix(), gt.target_pose_cam, atol=1e-6)
    assert r.pose.n @ np.array([0, 0, 1.0]) > 0.999  # the template's own normal


def test_decomposition_continuous_through_a_rotation_sweep():
    rig, tv, R_wc = _rig()
    dec = HomographyDecomposer(tv.intrinsics.K, tv.intrinsics.K, tv.corners, tv.z0)
    normals = []
    for yaw in np.linspace(-60, 60, 25):
        _, gt = rig.render(R_wc, np.array([3.0, 0.1, 0.0]),
                           target_rotation(math.radians(yaw), 0.0), noise=False)
        p = dec.decompose(gt.H)
        normals.append(p.n)
        assert np.allclose(p.R_ct, gt.target_pose_cam[:3, :3], atol=1e-6)
    assert min(float(a @ b) for a, b in pairwise(normals)) > 0.999


def test_quad_centre_is_the_projected_centre():
    rig, _, R_wc = _rig()
    _, gt = rig.render(R_wc, np.array([2.5, 0.3, 0.1]), target_rotation(0.7, -0.4), noise=False)
    T = gt.target_pose_cam
    c = rig.K @ T[:3, 3]
    assert np.allclose(quad_centre(gt.corners), c[:2] / c[2], atol=1e-9)


def _marker_texture(path, marker_id=7):
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    m = cv2.aruco.generateImageMarker(d, marker_id, 240)
    board = cv2.copyMakeBorder(m, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    cv2.imwrite(str(path), cv2.cvtColor(board, cv2.COLOR_GRAY2BGR))
    return str(path)


def test_aruco_tracks_marker_board(tmp_path):
    assert registry.load("tracker", "aruco") is ArucoTracker
    tex = _marker_texture(tmp_path / "marker.png")
    rig, tv, R_wc = _rig(texture=tex, target_size=(0.8, 0.8), noise_std=1.0)
    t = ArucoTracker(ArucoConfig())
    t.initialize(tv)
    t.activate()
    assert t.marker_id == 7
    for k, (yaw, pos) in enumerate([(0, (3, 0, 0)), (40, (2.5, 0.2, 0)), (-55, (3.5, -0.3, 0.1)),
                                    (20, (1.8, 0, -0.1))]):
        img, gt = rig.render(R_wc, np.array(pos, float), target_rotation(math.radians(yaw), 0.1))
        tr = t.update(Frame(img, k, k, rig.intr, gt))
        assert tr.ok, tr.reason
        assert np.sqrt(np.mean(np.sum((tr.corners - gt.corners) ** 2, 1))) < 1.0
        assert tr.alpha_rectified == pytest.approx(gt.alpha, rel=0.05)  # 4 corners only
    img, gt = rig.render(R_wc, np.array([3.0, 6.0, 0.0]), target_rotation(0, 0))
    assert not t.update(Frame(img, 9, 9, rig.intr, gt)).ok


def test_aruco_needs_a_marker_in_the_template():
    _, tv, _ = _rig()
    with pytest.raises(ValueError, match="no marker"):
        ArucoTracker(ArucoConfig()).initialize(tv)

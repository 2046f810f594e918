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
    assert r.pose is not None
    assert np.allclose(r.pose.matrix(), gt.target_pose_cam, atol=1e-6)
    assert r.pose.n @ np.array([0, 0, 1.0]) > 0.999  # the template's own normal


@pytest.mark.parametrize("normal", ["head_on", "estimate"])
def test_decomposition_continuous_through_a_rotation_sweep(normal):
    rig, tv, R_wc = _rig()
    dec = HomographyDecomposer(tv.intrinsics.K, tv.intrinsics.K, tv.corners, tv.z0,
                               normal=normal)
    normals = []
    for yaw in np.linspace(-60, 60, 25):
        _, gt = rig.render(R_wc, np.array([3.0, 0.1, 0.0]),
                           target_rotation(math.radians(yaw), 0.0), noise=False)
        p = dec.decompose(gt.H)
        assert p is not None
        normals.append(p.n)
        assert np.allclose(p.R_ct, gt.target_pose_cam[:3, :3], atol=1e-6)
    assert min(float(a @ b) for a, b in pairwise(normals)) > 0.999


def test_head_on_prior_picks_the_right_branch_whatever_came_before():
    """OpenCV returns two valid solutions for a tilted target at another depth; continuity
    alone keeps whichever branch it was led into, the head-on template's normal does not."""
    rig, tv, R_wc = _rig()
    _, gt = rig.render(R_wc, np.array([5.0, 0.2, 0.1]),
                       target_rotation(math.radians(25), math.radians(35)), noise=False)
    K = tv.intrinsics.K
    dec = HomographyDecomposer(K, K, tv.corners, tv.z0, normal="estimate")
    cands = dec.candidates(gt.H)
    assert len(cands) >= 2
    wrong = min(cands, key=lambda c: float(c[2][2]))[2]  # the normal farther from e3
    assert wrong[2] < 0.99
    dec.n_prev = wrong.copy()  # as if a noisy warp had tipped it over earlier
    p_est = dec.decompose(gt.H)
    assert p_est is not None and not np.allclose(p_est.R_ct, gt.target_pose_cam[:3, :3],
                                                 atol=1e-3)
    head = HomographyDecomposer(K, K, tv.corners, tv.z0)  # normal="head_on"
    head.n_prev = wrong.copy()
    p = head.decompose(gt.H)
    assert p is not None and np.allclose(p.matrix(), gt.target_pose_cam, atol=1e-6)
    r = rectify(head, gt.H)
    assert r.alpha_translation == pytest.approx(gt.alpha, rel=1e-6)
    with pytest.raises(ValueError, match="normal"):
        HomographyDecomposer(K, K, tv.corners, tv.z0, normal="sideways").decompose(gt.H)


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


def test_aruco_refinement_under_over_exposure():
    """A brighter exposure (x1.3) clips the white board: the clipped samples fit no gain/bias
    model and are left out (with them the refinement was 0.6-1.2 px off)."""
    from pathlib import Path

    tex = Path(__file__).resolve().parents[2] / "configs" / "textures" / "aruco-4x4_50-id0.png"
    rig, tv, R_wc = _rig(texture=str(tex), target_size=(1.08, 1.08), noise_std=2.0, seed=1)
    t = ArucoTracker(ArucoConfig())
    t.initialize(tv)
    t.activate()
    rig.cfg.brightness = 1.3
    errs = []
    poses = [(10, -20, (2.4, 0.05, 0.07)), (-15, 30, (2.0, -0.1, 0.06)),
             (5, 35, (2.8, 0.1, 0.08)), (20, -10, (3.5, 0.0, 0.1))]
    for k, (yaw, pitch, pos) in enumerate(poses):
        img, gt = rig.render(R_wc, np.array(pos, float),
                             target_rotation(math.radians(yaw), math.radians(pitch)))
        tr = t.update(Frame(img, k, k, rig.intr, gt))
        assert tr.ok and tr.iterations > 0, tr.reason  # refined
        assert 0.8 <= tr.quality <= 1.0
        errs.append(float(np.sqrt(np.mean(np.sum((tr.corners - gt.corners) ** 2, 1)))))
    assert max(errs) < 0.3, errs


@pytest.mark.parametrize("refine", [True, False])
def test_aruco_mixed_motion_scale_5x_blur_noise_brightness(tk, tmp_path, refine):
    """The trackers' common sequence (depth 1.5 -> 7.5 m, yaw/pitch up to 60/45 deg, blur,
    noise, a brightness step) on a 0.8 m marker board at 640 px: each frame a fresh detection."""
    tex = _marker_texture(tmp_path / "marker.png")
    _rig, tv, frames = tk.sequence(tk.mixed_poses(60), width=640, size=0.8, noise=2.0,
                                   blur=0.7, brightness_step=1.3, texture=tex)
    t = ArucoTracker(ArucoConfig(refine=refine))
    t.initialize(tv)
    t.activate()
    res = [(t.update(f), f.truth) for f in frames]
    assert all(tr.ok for tr, _ in res), [tr.reason for tr, _ in res if not tr.ok]
    err = np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res])
    a_err = np.array([abs(tr.alpha_rectified / gt.alpha - 1) for tr, gt in res])
    its = np.array([tr.iterations for tr, _ in res])
    q = np.array([tr.quality for tr, _ in res])
    assert np.all((q > 0.5) & (q <= 1.0)), q  # the template's correlation under the warp
    if refine:
        assert np.all(its > 0)
        assert np.median(err) < 0.35 and err.max() < 0.7, err  # 0.26 / 0.50 measured
        assert np.median(a_err) < 0.01 and a_err.max() < 0.04, a_err
    else:
        assert np.all(its == 0)
        assert np.median(err) < 0.5 and err.max() < 1.5, err  # 0.39 / 1.13 measured
        assert np.median(a_err) < 0.02 and a_err.max() < 0.07, a_err

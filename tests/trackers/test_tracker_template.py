"""Template tracker accuracy on the planar rig's ground truth (deterministic sequences)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dvs_hw import registry
from dvs_hw.trackers.template import TemplateConfig, TemplateTracker


def _run(tracker, tv, frames):
    tracker.initialize(tv)
    tracker.activate()
    out = []
    for f in frames:
        out.append((tracker.update(f), f.truth))
    return out


def test_registered_by_name():
    assert registry.load("tracker", "template") is TemplateTracker


@pytest.mark.parametrize("method", ["ic", "esm"])
def test_mixed_motion_scale_5x_blur_noise_brightness(tk, method):
    _rig, tv, frames = tk.sequence(tk.mixed_poses(60), noise=2.0, blur=0.7, brightness_step=1.3)
    res = _run(TemplateTracker(TemplateConfig(method=method)), tv, frames)
    assert all(tr.ok for tr, _ in res), [tr.reason for tr, _ in res if not tr.ok]
    err = np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res])
    # corner error (px, RMS over the four corners) on targets from 22 px (far) to 110 px (near)
    assert np.median(err) < 0.25, err
    assert err.max() < 1.0, err
    a_err = np.array([abs(tr.alpha_rectified / gt.alpha - 1) for tr, gt in res])
    assert np.median(a_err) < 0.02 and a_err.max() < 0.08, a_err
    for tr, gt in res:
        assert tr.centroid == pytest.approx(gt.centroid, abs=1.0)
        assert 0.0 <= tr.quality <= 1.0 and tr.quality > 0.5
        assert tr.pose is not None
        assert tr.pose[2, 3] == pytest.approx(gt.depth, rel=0.05)


def test_rotation_in_place_rectified_alpha_within_3_percent(tk):
    _rig, tv, frames = tk.sequence(tk.rotation_poses(40, 60.0), size=1.0, noise=1.0)
    res = _run(TemplateTracker(TemplateConfig()), tv, frames)
    assert all(tr.ok for tr, _ in res)
    raw = np.array([tr.alpha_raw for tr, _ in res])
    rect = np.array([tr.alpha_rectified for tr, _ in res])
    truth_raw = np.array([gt.alpha_raw for _, gt in res])
    assert np.all(np.abs(rect - 1.0) < 0.03), rect
    # the raw ratio falls with the cosine of the angle (perspective adds a little)
    assert raw.min() < 0.55
    assert np.allclose(raw, truth_raw, rtol=0.01)
    for (tr, _gt), (_, yaw, pitch) in zip(res, tk.rotation_poses(40, 60.0), strict=True):
        ang = max(abs(yaw), abs(pitch))
        assert tr.alpha_raw == pytest.approx(math.cos(ang), abs=0.05)


@pytest.mark.parametrize("method", ["ecc", "se3"])
def test_other_methods_track(tk, method):
    poses = tk.mixed_poses(60)[:20]
    _rig, tv, frames = tk.sequence(poses, noise=1.0)
    res = _run(TemplateTracker(TemplateConfig(method=method)), tv, frames)
    assert all(tr.ok for tr, _ in res)
    err = np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res])
    assert np.median(err) < 0.2 and err.max() < 0.6, err


def test_se3_pose_matches_truth(tk):
    _rig, tv, frames = tk.sequence(tk.rotation_poses(20, 45.0)[:10], size=1.0)
    res = _run(TemplateTracker(TemplateConfig(method="se3")), tv, frames)
    for tr, gt in res:
        assert tr.ok
        assert np.allclose(tr.pose[:3, :3], gt.target_pose_cam[:3, :3], atol=0.02)
        assert np.allclose(tr.pose[:3, 3], gt.target_pose_cam[:3, 3], atol=0.03)


def test_lost_then_redetected(tk):
    near = (np.array([3.0, 0.0, 0.0]), 0.0, 0.0)
    gone = (np.array([3.0, 5.0, 0.0]), 0.0, 0.0)  # far outside the field of view
    jump = (np.array([3.2, -0.5, 0.2]), 0.3, 0.0)  # back, somewhere else: no warm start
    _rig, tv, frames = tk.sequence([near, near, gone, gone, jump, jump], size=0.8)
    res = _run(TemplateTracker(TemplateConfig()), tv, frames)
    ok = [tr.ok for tr, _ in res]
    assert ok[:2] == [True, True] and ok[2:4] == [False, False]
    assert res[2][0].reason
    assert ok[4] and ok[5]
    assert tk.corner_rms(res[4][0].corners, res[4][1].corners) < 0.5


def test_reset_keeps_template(tk):
    _rig, tv, frames = tk.sequence(tk.mixed_poses(60)[:3])
    t = TemplateTracker(TemplateConfig())
    res = _run(t, tv, frames[:2])
    t.reset()
    tr = t.update(frames[2])  # no warm start: re-detection finds it
    assert res[0][0].ok and tr.ok


def test_acquires_at_another_scale_and_position(tk):
    """The first frame: the only guess is the template's own pose (3 m), the target is at 5 m
    and off-centre; the multi-scale search finds it (from identity alone IC converges to a
    wrong optimum with ZNCC ~0.7, which the old tracker accepted and then lost)."""
    far = (np.array([5.0, 0.3, -0.2]), 0.1, 0.0)
    _rig, tv, frames = tk.sequence([far, far], size=0.5)
    t = TemplateTracker(TemplateConfig())
    res = _run(t, tv, frames)
    for tr, gt in res:
        assert tr.ok, tr.reason
        assert tk.corner_rms(tr.corners, gt.corners) < 0.3
        assert tr.quality > 0.9
    cands = t.search(frames[0].gray())
    assert cands, "the search found nothing"
    from dvs_hw.geometry import apply_h
    assert np.abs(apply_h(cands[0], tv.corners) - frames[0].truth.corners).max() < 3.0


def test_adaptive_levels_keep_accuracy(tk):
    """Starting at the level the last correction calls for changes nothing but the cost (at
    the loop's frame-to-frame motion: the corrections after a constant-velocity prediction
    stay below a pixel)."""
    poses = tk.mixed_poses(240)[:30]
    _rig, tv, frames = tk.sequence(poses, noise=1.0)
    out = {}
    for adaptive in (True, False):
        res = _run(TemplateTracker(TemplateConfig(adaptive_levels=adaptive)), tv, frames)
        assert all(tr.ok for tr, _ in res)
        out[adaptive] = (np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res]),
                         sum(tr.iterations for tr, _ in res[1:]))
    assert out[True][0].max() < 0.5 and np.median(out[True][0]) < 1.1 * np.median(out[False][0])
    assert out[True][1] < 0.5 * out[False][1]  # fewer iterations (measured: 154 vs 519)


def test_orb_redetection_finds_a_target_rolled_in_the_image_plane(tk):
    """The multi-scale search matches translation and scale only; a target turned 45 deg in
    the image (camera roll) is found by the ORB + RANSAC path, then tracked."""
    import cv2

    from dvs_hw.geometry import apply_h
    from dvs_hw.types import Frame

    _rig, tv, frames = tk.sequence([(np.array([2.5, 0.1, 0.0]), 0.2, 0.0)], width=640, size=0.6)
    f = frames[0]
    h, w = f.image.shape[:2]
    A = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), 45.0, 1.0)
    rolled = cv2.warpAffine(f.image, A, (w, h), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
    truth = f.truth.corners @ A[:, :2].T + A[:, 2]
    t = TemplateTracker(TemplateConfig())
    t.initialize(tv)
    t.activate()
    gray = cv2.cvtColor(rolled, cv2.COLOR_BGR2GRAY)
    # what the search proposes is not the target's pose ...
    assert all(tk.corner_rms(apply_h(H, tv.corners), truth) > 5.0 for H in t.search(gray))
    # ... ORB finds it ...
    Hr = t.redetect(gray)
    assert Hr is not None and tk.corner_rms(apply_h(Hr, tv.corners), truth) < 3.0
    # ... and the tracker, whose first frame runs the global search, locks on to it
    tr = t.update(Frame(rolled, 0, 0, f.intrinsics))
    assert tr.ok and tk.corner_rms(tr.corners, truth) < 0.5


def test_target_half_out_of_view_is_lost_by_min_visible(tk):
    """Sliding out of the image: tracked while enough of the template is in view, declared
    lost once less than min_visible is."""
    xs = np.linspace(1.2, 2.2, 21)  # lateral position (m) at 3 m: leaves the 60 deg view
    _rig, tv, frames = tk.sequence([(np.array([3.0, -y, 0.0]), 0.0, 0.0) for y in xs],
                                   size=0.8)
    res = _run(TemplateTracker(TemplateConfig(min_visible=0.5)), tv, frames)
    w = frames[0].image.shape[1]

    def share(c: np.ndarray) -> float:  # the target's width inside the image
        return float(np.clip((w - 0.5 - c[:, 0].min()) / np.ptp(c[:, 0]), 0.0, 1.0))

    for tr, gt in res:
        s = share(gt.corners)
        if s > 0.55:
            assert tr.ok, (s, tr.reason)
            assert tk.corner_rms(tr.corners, gt.corners) < 1.0
            assert tr.quality == pytest.approx(s, abs=0.05)  # correlation x share in view
        elif s < 0.45:
            assert not tr.ok, s
    assert any(not tr.ok and "view" in tr.reason for tr, _ in res)

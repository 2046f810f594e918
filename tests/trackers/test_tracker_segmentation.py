"""Segmentation tracker (eq. 28) accuracy on the planar rig's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from dvs_hw import registry
from dvs_hw.trackers.segmentation import SegmentationConfig, SegmentationTracker


def _run(tracker, tv, frames):
    tracker.initialize(tv)
    tracker.activate()
    return [(tracker.update(f), f.truth) for f in frames]


def test_registered_by_name():
    assert registry.load("tracker", "segmentation") is SegmentationTracker


@pytest.mark.parametrize("alpha_method", ["rotation", "translation"])
def test_mixed_motion_scale_5x_blur_noise_brightness(tk, alpha_method):
    _rig, tv, frames = tk.sequence(tk.mixed_poses(60), noise=2.0, blur=0.7, brightness_step=1.3)
    res = _run(SegmentationTracker(SegmentationConfig(alpha_method=alpha_method)), tv, frames)
    assert all(tr.ok for tr, _ in res), [tr.reason for tr, _ in res if not tr.ok]
    err = np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res])
    assert np.median(err) < 0.6 and err.max() < 2.0, err
    a_err = np.array([abs(tr.alpha_rectified / gt.alpha - 1) for tr, gt in res])
    assert np.median(a_err) < 0.03 and a_err.max() < 0.15, a_err


def test_rotation_in_place_rectified_alpha(tk):
    _rig, tv, frames = tk.sequence(tk.rotation_poses(40, 60.0), size=1.0, noise=1.0)
    res = _run(SegmentationTracker(SegmentationConfig(alpha_method="translation")), tv, frames)
    assert all(tr.ok for tr, _ in res)
    rect = np.array([tr.alpha_rectified for tr, _ in res])
    raw = np.array([tr.alpha_raw for tr, _ in res])
    assert np.all(np.abs(rect - 1.0) < 0.03), rect
    assert raw.min() < 0.55


def test_ecc_on_indicators(tk):
    _rig, tv, frames = tk.sequence(tk.mixed_poses(60)[:15], noise=1.0)
    res = _run(SegmentationTracker(SegmentationConfig(method="ecc")), tv, frames)
    assert all(tr.ok for tr, _ in res)
    err = np.array([tk.corner_rms(tr.corners, gt.corners) for tr, gt in res])
    assert np.median(err) < 1.0, err


def test_lost_and_found(tk):
    near = (np.array([3.0, 0.0, 0.0]), 0.0, 0.0)
    gone = (np.array([3.0, 5.0, 0.0]), 0.0, 0.0)
    back = (np.array([3.3, -0.4, 0.2]), 0.0, 0.0)
    _rig, tv, frames = tk.sequence([near, gone, back, back], size=0.8)
    res = _run(SegmentationTracker(SegmentationConfig()), tv, frames)
    assert [tr.ok for tr, _ in res] == [True, False, True, True]
    assert tk.corner_rms(res[3][0].corners, res[3][1].corners) < 1.0
    # without the blob search only the alignment is left, from identity once the target was
    # lost: the target back 0.4 m to the side is too far from there to be found ...
    res = _run(SegmentationTracker(SegmentationConfig(search=False)), tv, frames)
    assert [tr.ok for tr, _ in res] == [True, False, False, False]
    # ... but back near the template's place it is
    near2 = (np.array([3.1, -0.05, 0.03]), 0.0, 0.0)
    _rig, tv, frames = tk.sequence([near, gone, near2], size=0.8)
    res = _run(SegmentationTracker(SegmentationConfig(search=False)), tv, frames)
    assert [tr.ok for tr, _ in res] == [True, False, True]
    assert tk.corner_rms(res[2][0].corners, res[2][1].corners) < 1.0


def _aa_sequence(positions, supersample=4):
    """Frames with anti-aliased target edges, as a camera's pixels integrate them: rendered at
    4x and area-averaged (the planar renderer alone draws the outline at whole pixels)."""
    import cv2

    from dvs_hw.planar import PlanarConfig, PlanarRig
    from dvs_hw.trajectory import target_rotation
    from dvs_hw.types import Frame, TemplateView

    big = PlanarRig(PlanarConfig(width=320 * supersample, height=240 * supersample))
    rig = PlanarRig(PlanarConfig())
    big.configure()
    rig.configure()
    R_wc = rig.kin.camera_rotation(0.0, 0.0)

    def render(p, yaw=0.0):
        img, _ = big.render(R_wc, np.asarray(p, float), target_rotation(yaw, 0.0), noise=False)
        _, gt = rig.render(R_wc, np.asarray(p, float), target_rotation(yaw, 0.0), noise=False)
        return cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA), gt

    tv = TemplateView(render([3.0, 0.0, 0.0])[0], rig.template_corners, rig.intr, 3.0)
    frames = []
    for k, (p, yaw) in enumerate(positions):
        img, gt = render(p, yaw)
        frames.append(Frame(img, k, k, rig.intr, gt))
    return tv, frames


def test_soft_indicator_is_subpixel_on_antialiased_frames():
    """Sub-pixel steps of a 28-46 px target: the soft indicator follows them; a binary mask
    moves by whole pixels (measured max centroid error 0.15 vs 0.5 px)."""
    pos = [([z, 0.001 * k * z, 0.0005 * k * z], 0.01 * k) for z in (5.0, 3.0) for k in range(8)]
    tv, frames = _aa_sequence(pos)
    errs = {}
    for ind in ("soft", "binary"):
        t = SegmentationTracker(SegmentationConfig(indicator=ind))
        res = _run(t, tv, frames)
        assert all(tr.ok for tr, _ in res)
        errs[ind] = max(float(np.hypot(*(np.subtract(tr.centroid, gt.centroid))))
                        for tr, gt in res)
    assert errs["soft"] < 0.25, errs
    assert errs["soft"] < 0.7 * errs["binary"], errs


def test_rectified_alpha_keeps_the_head_on_branch(tk):
    """A 60 px target turning (yaw 20, pitch 40 deg) from 0.6x scale: a noisy warp tipped the
    decomposition's continuity into the other branch (alpha 2.6x the truth for 20 frames); the
    head-on template's normal keeps the right one."""
    import math

    poses = []
    for k in range(24):
        s = k / 119
        z = 3.0 / (1.1 - 0.5 * math.cos(2 * math.pi * s))
        poses.append((np.array([z, 0.05 * z * math.sin(6 * math.pi * s), 0.03 * z]),
                      math.radians(20 * math.sin(2 * math.pi * s)),
                      math.radians(40 * math.sin(4 * math.pi * s))))
    _rig, tv, frames = tk.sequence(poses, size=1.08, noise=2.0, seed=1)
    res = _run(SegmentationTracker(SegmentationConfig()), tv, frames)
    assert all(tr.ok for tr, _ in res)
    a_err = [abs(tr.alpha_rectified / gt.alpha - 1) for tr, gt in res]
    assert max(a_err) < 0.05, a_err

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

"""Each warp tracker servoing in the closed loop on the planar rig (the shipped configs, the
depth-invariant law): the approach half of the paper's run, 5 m -> 1 m in 10 s at 30 Hz,
including acquisition at 5 m where the template (taken at 3 m) is 0.6x the target's size."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dvs_hw.app import run_loop
from dvs_hw.config import parse_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _run(name: str, duration_s: float = 10.0) -> dict:
    path = CONFIGS / f"planar-{name}.yaml"
    data = yaml.safe_load(path.read_text())
    data["record"] = {"path": None, "summary": None}
    data["loop"] = {**data["loop"], "duration_s": duration_s, "progress": False}
    cfg = parse_config(data, source=str(path))
    assert cfg.controller.law == "depth_invariant"
    return run_loop(cfg)


# Bounds (px, centroid vs ground truth), about 1.5x what the runs measure. The segmentation
# tracker's is larger: the renderer draws the target's outline without anti-aliasing, so a
# silhouette moves by whole pixels (0.5 px of quantisation on each edge); with an anti-aliased
# image its soft indicator reaches about 0.15 px.
@pytest.mark.parametrize(("tracker", "rms_px", "max_px"), [
    ("template", 0.15, 0.35), ("segmentation", 0.35, 0.75), ("aruco", 0.15, 0.4)])
def test_tracker_in_the_loop(tracker, rms_px, max_px):
    s = _run(tracker)
    tr = s["tracking"]
    assert s["exit"]["code"] == 0, s["exit"]
    assert s["plugins"]["tracker"] == tracker
    assert tr["frames"] == 300 and tr["lost"] == 0, tr
    assert tr["reference"] == "ground truth"
    err = tr["tracker_error_px"]
    assert err["rms"] < rms_px and err["max"] < max_px, err
    # the target came from 5 m to 1 m: alpha (rectified, z0 = 3 m) spans 0.36 .. 9
    assert s["alpha"]["min"] == pytest.approx(0.36, abs=0.03)
    assert s["alpha"]["max"] == pytest.approx(9.0, rel=0.08)
    # and the loop kept it near the image centre (the servo error is the law's, not the tracker's)
    assert tr["centroid_error_px"]["max"] < 25.0

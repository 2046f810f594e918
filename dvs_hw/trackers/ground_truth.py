"""A tracker that reads the simulator's ground truth off each frame: it isolates the
controller and loop from vision in tests and benchmarks (the "trivial tracker")."""

from __future__ import annotations

import time
from typing import Literal

from ..interfaces import PluginConfig, Tracker
from ..types import Frame, TemplateView, Track


class GroundTruthConfig(PluginConfig):
    plugin: Literal["ground_truth"] = "ground_truth"


class GroundTruthTracker(Tracker):
    Config = GroundTruthConfig

    def initialize(self, template: TemplateView) -> None:
        self._intr = template.intrinsics

    def on_update(self, frame: Frame) -> Track:
        t0 = time.perf_counter()
        gt = frame.truth
        if gt is None:
            raise ValueError("ground_truth tracker: this camera's frames carry no ground truth "
                             "(use a simulated rig, or another tracker)")
        if not gt.visible:
            return Track.lost(frame.stamp_ns, "target not in view")
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=gt.centroid,
                     alpha_raw=gt.alpha_raw, alpha_rectified=gt.alpha, H=gt.H,
                     corners=gt.corners, pose=gt.target_pose_cam, quality=1.0, iterations=0,
                     time_ms=(time.perf_counter() - t0) * 1e3)

"""ArUco marker tracker (OpenCV's ``aruco``): a printed marker is the planar target.

The marker's four corners (ArUco's order: top-left, top-right, bottom-right, bottom-left, as
the template's) in the template view and in the current frame give the homography directly
(four points, exact), refined to sub-pixel by OpenCV; from it the rectified ratio (eq. 26/27).
The reported corners are the template's target corners mapped through that homography, so the
target may be a board larger than the marker. No motion model: each frame is a fresh detection.
"""

from __future__ import annotations

import time
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from ..geometry import apply_h, polygon_centroid
from ..interfaces import PluginConfig, Tracker
from ..types import FloatArray, Frame, Intrinsics, TemplateView, Track
from .rectify import HomographyDecomposer, rectify


class ArucoConfig(PluginConfig):
    plugin: Literal["aruco"] = "aruco"
    dictionary: str = Field("DICT_4X4_50", description="an OpenCV predefined dictionary name")
    marker_id: int | None = Field(None, ge=0, description="None: the one seen in the template")
    subpix: bool = Field(True, description="sub-pixel corner refinement")
    alpha_method: Literal["translation", "rotation"] = "translation"


def _dictionary(name: str) -> cv2.aruco.Dictionary:
    code = getattr(cv2.aruco, name, None)
    if not isinstance(code, int):
        known = ", ".join(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ValueError(f"aruco: unknown dictionary {name!r}; one of: {known}")
    return cv2.aruco.getPredefinedDictionary(code)


class ArucoTracker(Tracker):
    """Marker tracker; see the module doc."""

    Config = ArucoConfig

    def __init__(self, config: ArucoConfig | None = None, context: object = None) -> None:
        super().__init__(config or ArucoConfig(), context)
        self.cfg: ArucoConfig = self.config  # type: ignore[assignment]
        params = cv2.aruco.DetectorParameters()
        if self.cfg.subpix:
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(_dictionary(self.cfg.dictionary), params)
        self._decomposers: dict[Intrinsics, HomographyDecomposer] = {}

    def detect(self, image: NDArray[np.uint8]) -> dict[int, FloatArray]:
        """Marker id -> its 4x2 corners (u, v) in ``image``."""
        g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(g)
        if ids is None:
            return {}
        return {int(i): np.asarray(c, float).reshape(4, 2)
                for i, c in zip(ids.ravel(), corners, strict=True)}

    def initialize(self, template: TemplateView) -> None:
        self.template = template
        self.K0 = template.intrinsics.K
        found = self.detect(template.image)
        mid = self.cfg.marker_id
        if mid is None:
            if not found:
                raise ValueError("aruco tracker: no marker of dictionary "
                                 f"{self.cfg.dictionary} in the template view")
            mid = min(found)
        if mid not in found:
            raise ValueError(f"aruco tracker: marker {mid} not in the template view (seen: "
                             f"{sorted(found) or 'none'})")
        self.marker_id = mid
        self.marker0 = found[mid]
        self._decomposers = {}

    def reset(self) -> None:
        for d in self._decomposers.values():
            d.reset()

    def on_update(self, frame: Frame) -> Track:
        t0 = time.perf_counter()
        if not hasattr(self, "marker0"):
            raise RuntimeError("aruco tracker: initialize(template) before update()")
        found = self.detect(frame.image)
        m = found.get(self.marker_id)
        if m is None:
            return Track.lost(frame.stamp_ns, f"marker {self.marker_id} not detected",
                              (time.perf_counter() - t0) * 1e3)
        H = cv2.getPerspectiveTransform(self.marker0.astype(np.float32), m.astype(np.float32))
        H = np.asarray(H, float) / H[2, 2]
        intr = frame.intrinsics
        dec = self._decomposers.get(intr)
        if dec is None:
            dec = HomographyDecomposer(self.K0, intr.K, self.template.corners, self.template.z0)
            self._decomposers[intr] = dec
        corners = apply_h(H, self.template.corners)
        cu, cv_ = polygon_centroid(corners)
        rect = rectify(dec, H, self.cfg.alpha_method)
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=(cu - intr.cx, cv_ - intr.cy),
                     alpha_raw=rect.alpha_raw, alpha_rectified=rect.alpha_rectified,
                     area_px=rect.area, H=H, corners=corners,
                     pose=rect.pose.matrix() if rect.pose is not None else None, quality=1.0,
                     iterations=1, time_ms=(time.perf_counter() - t0) * 1e3)

"""ArUco marker tracker (OpenCV's ``aruco``): a printed marker is the planar target.

The marker's four corners (ArUco's order: top-left, top-right, bottom-right, bottom-left, as
the template's) in the template view and in the current frame give the homography directly
(four points, exact), refined to sub-pixel by OpenCV; from it the rectified ratio (eq. 26/27).
The reported corners are the template's target corners mapped through that homography, so the
target may be a board larger than the marker. No motion model: each frame is a fresh detection.

``refine: true`` (default) then aligns the template view's intensities to the frame from that
homography (the template tracker's ZNCC inverse-compositional solver, a few iterations): the
whole board's edges inform the warp, not four corners, which takes the error from 0.2-0.5 px
to about a tenth of that on small markers (samples that an over-exposure clips are left
out). A refinement that does not converge near the
detection (ZNCC below ``min_zncc`` or a corner moved more than ``max_refine_px``) is dropped
and the detection's homography kept. ``Track.quality`` is the template's ZNCC under the
homography reported (refined or not), ``Track.iterations`` the alignment's (0: detection only).
"""

from __future__ import annotations

import time
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from ..geometry import apply_h
from ..interfaces import PluginConfig, Tracker
from ..types import FloatArray, Frame, TemplateView, Track
from .rectify import Decomposers, polygon_stats, rectify
from .template import Aligner, clipped, levels_for, roi_pyramid


class ArucoConfig(PluginConfig):
    plugin: Literal["aruco"] = "aruco"
    dictionary: str = Field("DICT_4X4_50", description="an OpenCV predefined dictionary name")
    marker_id: int | None = Field(None, ge=0, description="None: the one seen in the template")
    subpix: bool = Field(True, description="sub-pixel corner refinement")
    alpha_method: Literal["translation", "rotation"] = "translation"
    refine: bool = Field(True, description="refine the detection's homography by intensity "
                         "alignment of the template view")
    max_refine_px: float = Field(3.0, gt=0, description="largest corner correction accepted")
    min_zncc: float = Field(0.8, ge=-1, le=1, description="refinement kept above this ZNCC")
    max_iterations: int = Field(10, ge=1)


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
        self._decomposers = Decomposers(template)
        g = template.image if template.image.ndim == 2 else cv2.cvtColor(
            template.image, cv2.COLOR_BGR2GRAY)
        side = min(np.ptp(template.corners[:, 0]), np.ptp(template.corners[:, 1]))
        # two levels at most: the detection is within a pixel or two
        self._aligner = Aligner(g.astype(np.float32), template.region_mask(),
                                template.corners, self.K0, levels_for(float(side), 24.0, 2))

    def _refine(self, image: NDArray[np.uint8], H: FloatArray) -> tuple[FloatArray, float, int]:
        """(H, ZNCC of the template under it, alignment iterations): the detection's
        homography refined by intensity alignment, or kept (0 iterations) when refinement is
        off or does not converge near it. The ZNCC is the quality either way (0 when the
        target's crop leaves the image or the warp is degenerate)."""
        al = self._aligner
        q0 = apply_h(H, self.template.corners)
        cr = roi_pyramid(image, q0, 0.1, 4, al.n_levels)
        if cr is None:
            return H, 0.0, 0
        sat = clipped(cr[0])
        if self.cfg.refine:
            try:
                Hr, score, its = al.align_ic(cr[0], cr[1], H, self.cfg.max_iterations, 0.01,
                                             saturated=sat)
                moved = float(np.abs(apply_h(Hr, self.template.corners) - q0).max())
                if score >= self.cfg.min_zncc and moved <= self.cfg.max_refine_px:
                    return Hr, score, its
            except (FloatingPointError, np.linalg.LinAlgError, cv2.error):
                pass
        try:  # no iteration: the correlation at the detection's own warp
            _, score, _ = al.align_ic(cr[0], cr[1], H, 0, 0.01, saturated=sat)
        except (FloatingPointError, np.linalg.LinAlgError, cv2.error):
            score = 0.0
        return H, score, 0

    def reset(self) -> None:
        if hasattr(self, "_decomposers"):
            self._decomposers.reset()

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
        H, quality, its = self._refine(frame.image, H)
        intr = frame.intrinsics
        dec = self._decomposers(intr)
        corners = apply_h(H, self.template.corners)
        _, cu, cv_ = polygon_stats(corners)
        rect = rectify(dec, H, self.cfg.alpha_method)
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=(cu - intr.cx, cv_ - intr.cy),
                     alpha_raw=rect.alpha_raw, alpha_rectified=rect.alpha_rectified,
                     area_px=rect.area, H=H, corners=corners,
                     pose=rect.pose.matrix() if rect.pose is not None else None,
                     quality=float(max(0.0, min(1.0, quality))),
                     iterations=its, time_ms=(time.perf_counter() - t0) * 1e3)

"""Segmentation by colour or intensity threshold: the first, simplest tracker.

The target's pixels are those inside an HSV range (learnt from the template or given) or above
/below an Otsu threshold, inside a region of interest around the last position. The largest
connected blob's outer contour (holes filled, so interior texture does not bias it) gives the
centroid and area by image moments; ``alpha_raw = area / template area``. No warp, so no
rectified ratio. Lost when the blob vanishes, is too small, or touches the image border
(it is leaving the image and its moments no longer measure the target).
"""

from __future__ import annotations

import time
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from ..interfaces import PluginConfig, Tracker
from ..types import Frame, Image, TemplateView, Track


class ThresholdConfig(PluginConfig):
    plugin: Literal["threshold"] = "threshold"
    mode: Literal["hsv", "otsu"] = "hsv"
    hsv_low: tuple[int, int, int] | None = Field(
        None, description="lower HSV bound (OpenCV scale H 0-180); None: learnt from template")
    hsv_high: tuple[int, int, int] | None = None
    hue_margin: int = Field(8, ge=0, le=89, description="hue margin around the template's")
    min_saturation: int = Field(80, ge=0, le=255)
    min_value: int = Field(30, ge=0, le=255)
    otsu_polarity: Literal["bright", "dark"] = "bright"
    roi_scale: float = Field(2.0, ge=0.0, description="search window around the last blob, in"
                             " blob sizes (>= 1); 0: always search the whole image")
    min_area_ratio: float = Field(0.05, gt=0, description="lost below this fraction of A0")
    border_px: int = Field(1, ge=0, description="a blob this close to the border is leaving")
    morph_px: int = Field(3, ge=0, description="opening kernel to drop speckle")

    @model_validator(mode="after")
    def _check(self) -> ThresholdConfig:
        if (self.hsv_low is None) != (self.hsv_high is None):
            raise ValueError("give both hsv_low and hsv_high, or neither (learnt from the "
                             "template)")
        if 0 < self.roi_scale < 1:
            raise ValueError(f"roi_scale {self.roi_scale}: use 0 (whole image) or >= 1")
        return self


def hsv_mask(bgr: Image, low: Image, high: Image
             ) -> Image:
    """Pixels within [low, high] in HSV; a low hue above the high one wraps around red."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    if low[0] <= high[0]:
        return cv2.inRange(hsv, low, high)
    a = cv2.inRange(hsv, low, np.array([180, high[1], high[2]], np.uint8))
    b = cv2.inRange(hsv, np.array([0, low[1], low[2]], np.uint8), high)
    return cv2.bitwise_or(a, b)


def colour_mask(image: Image, mode: str, low: Image, high: Image, polarity: str,
                otsu_level: float | None, who: str) -> Image:
    """The target's pixels (255) by ``mode``: ``hsv`` within [low, high], or ``otsu``: grey
    levels above (``polarity`` bright) or below (dark) ``otsu_level``, or Otsu's own level of
    this image when None."""
    if mode == "hsv":
        if image.ndim == 2:
            raise ValueError(f"{who} in hsv mode needs colour frames; use mode: otsu for grey "
                             "images")
        return hsv_mask(image, low, high)
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flag = cv2.THRESH_BINARY if polarity == "bright" else cv2.THRESH_BINARY_INV
    if otsu_level is None:
        return cv2.threshold(g, 0, 255, flag | cv2.THRESH_OTSU)[1]
    return cv2.threshold(g, otsu_level, 255, flag)[1]


def learn_hsv_range(template: TemplateView, margin: int, min_saturation: int,
                    min_value: int, who: str) -> tuple[Image, Image]:
    """HSV bounds around the template region's circular mean hue (OpenCV hue is 0-180)."""
    hsv = cv2.cvtColor(template.image, cv2.COLOR_BGR2HSV)
    inside = hsv[template.region_mask() > 0]
    if len(inside) == 0:
        raise ValueError(f"{who}: the template region is empty")
    ang = inside[:, 0].astype(np.float64) * (2 * np.pi / 180)
    h = (np.degrees(np.arctan2(np.sin(ang).mean(), np.cos(ang).mean())) / 2) % 180
    lo, hi = (h - margin) % 180, (h + margin) % 180
    return (np.array([lo, min_saturation, min_value], np.uint8),
            np.array([hi, 255, 255], np.uint8))


def largest_blob(mask: Image, offset: tuple[int, int] = (0, 0)) -> tuple[Image | None, float]:
    """Outer contour of the largest connected region and its enclosed area (px^2); contour
    points are shifted by ``offset`` (a window's origin in the full image)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE,
                                   offset=offset)
    if not contours:
        return None, 0.0
    areas = [cv2.contourArea(c) for c in contours]
    i = int(np.argmax(areas))
    return contours[i], float(areas[i])


def filled_moments(contour: Image, rect: tuple[int, int, int, int]
                   ) -> tuple[float, float, float]:
    """Pixel count and centroid (u, v) of the region inside ``contour``, holes filled.

    Moments of the contour polygon itself run through the boundary pixels' centres and so
    under-count the area by about half the perimeter, which biases the area ratio toward the
    smaller blob; filling the contour in its bounding box costs little and counts pixels."""
    bx, by, bw, bh = rect
    patch = np.zeros((bh, bw), np.uint8)
    cv2.drawContours(patch, [contour], 0, 1, -1, offset=(-bx, -by))
    m = cv2.moments(patch, binaryImage=True)
    return float(m["m00"]), bx + m["m10"] / m["m00"], by + m["m01"] / m["m00"]


def _rect(contour: Image) -> tuple[int, int, int, int]:
    x, y, w, h = cv2.boundingRect(contour)
    return int(x), int(y), int(w), int(h)


def _touches(rect: tuple[int, int, int, int], roi: tuple[int, int, int, int], w: int, h: int
             ) -> bool:
    """Whether a blob's bounding box reaches a window edge that is not the image edge."""
    bx, by, bw, bh = rect
    x0, y0, x1, y1 = roi
    return ((bx <= x0 and x0 > 0) or (by <= y0 and y0 > 0) or (bx + bw >= x1 and x1 < w)
            or (by + bh >= y1 and y1 < h))


class ThresholdTracker(Tracker):
    Config = ThresholdConfig

    def __init__(self, config: ThresholdConfig | None = None, context: object = None) -> None:
        super().__init__(config or ThresholdConfig(), context)
        self.cfg: ThresholdConfig = self.config  # type: ignore[assignment]
        self.A0 = 0.0
        self._low = np.zeros(3, np.uint8)
        self._high = np.full(3, 255, np.uint8)
        self._otsu_level: float | None = None
        self._roi: tuple[int, int, int, int] | None = None
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.cfg.morph_px,) * 2)
                        if self.cfg.morph_px > 1 else None)

    def initialize(self, template: TemplateView) -> None:
        c = self.cfg
        region = template.region_mask()
        if c.mode == "hsv":
            if c.hsv_low is not None and c.hsv_high is not None:
                self._low = np.array(c.hsv_low, np.uint8)
                self._high = np.array(c.hsv_high, np.uint8)
            else:
                self._low, self._high = learn_hsv_range(
                    template, c.hue_margin, c.min_saturation, c.min_value, "threshold tracker")
        mask, _ = self._segment(template.image, None)
        # only what lies in the target's region counts: other objects of the same colour
        # in the template view must not set the reference area
        contour, area = largest_blob(cv2.bitwise_and(mask, region))
        if contour is None or area <= 0:
            raise ValueError("threshold tracker: no target found in the template view; check the "
                             "HSV range or the template corners")
        x, y, w_, h_ = cv2.boundingRect(contour)
        self.A0, _, _ = filled_moments(contour, (x, y, w_, h_))
        self._roi = None

    def _segment(self, image: Image, roi: tuple[int, int, int, int] | None
                 ) -> tuple[Image, tuple[int, int]]:
        """The mask of the window ``roi`` (whole image if None) and the window's origin."""
        c = self.cfg
        x0, y0, x1, y1 = roi if roi is not None else (0, 0, image.shape[1], image.shape[0])
        m = colour_mask(image[y0:y1, x0:x1], c.mode, self._low, self._high, c.otsu_polarity,
                        None, "threshold tracker")
        if self._kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
        return m, (x0, y0)

    def on_update(self, frame: Frame) -> Track:
        t0 = time.perf_counter()
        c = self.cfg
        img = frame.image
        h, w = img.shape[:2]
        contour, area = largest_blob(*self._segment(img, self._roi))
        if self._roi is not None and (contour is None or area < c.min_area_ratio * self.A0
                                      or _touches(_rect(contour), self._roi, w, h)):
            # lost in, or cut by, the window: search everything
            contour, area = largest_blob(*self._segment(img, None))
        ms = (time.perf_counter() - t0) * 1e3
        if contour is None or area < c.min_area_ratio * self.A0:
            self._roi = None
            return Track.lost(frame.stamp_ns, "blob vanished", ms)
        bx, by, bw, bh = (int(x) for x in cv2.boundingRect(contour))
        if (bx <= c.border_px or by <= c.border_px or bx + bw >= w - c.border_px
                or by + bh >= h - c.border_px):
            self._roi = None
            return Track.lost(frame.stamp_ns, "target leaving the image", ms)
        area, u, v = filled_moments(contour, (bx, by, bw, bh))
        if c.roi_scale > 0:
            mx, my = int(bw * (c.roi_scale - 1) / 2) + 8, int(bh * (c.roi_scale - 1) / 2) + 8
            self._roi = (max(0, bx - mx), max(0, by - my), min(w, bx + bw + mx),
                         min(h, by + bh + my))
        intr = frame.intrinsics
        solidity = area / max(cv2.contourArea(cv2.convexHull(contour)), 1e-9)
        ms = (time.perf_counter() - t0) * 1e3
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=(u - intr.cx, v - intr.cy),
                     alpha_raw=area / self.A0, area_px=area, quality=float(min(1.0, solidity)),
                     iterations=1, time_ms=ms)

    def reset(self) -> None:
        self._roi = None

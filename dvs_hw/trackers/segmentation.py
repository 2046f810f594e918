"""Segmentation-based tracker (paper eq. 28): align the template's indicator function to the
current one under a homography, and from the warp the rectified area ratio.

The indicator source is learnt from the template, computed in a window around the prediction
only. ``indicator: soft`` (default): a per-pixel feature (hsv mode: the Fisher discriminant of
the target's colours against the template's surroundings; otsu mode: the grey level) mapped
linearly to [0, 1] between the surroundings' and the target's extremes, so a boundary pixel
that mixes both gets a fractional value: the indicator moves continuously with the target and
its area counts fractional pixels (a binary mask flickers by whole pixels, 0.2-0.6 px of
centroid error on a 30 px target). ``indicator: binary``: the threshold tracker's segmentation
(an HSV range, or Otsu), holes filled. Both indicators are smoothed (a Gaussian of ``sigma_px``
template pixels, scaled to the current view: the residual of eq. 28 then has a basin a
few pixels wide, and its gradient lives in the band around the boundary, where the samples go),
and Gauss-Newton (inverse compositional, plain SSD) minimises
``sum (phi_1(P(x)) - phi_0(x))^2`` over the template's band; from identity on the first frame,
then from the previous warp. ``method: ecc`` runs OpenCV's ECC on the same indicator images.
Eq. 26 uses the segmented area (the paper's pairing for this tracker), eq. 27 the translation.
A lost target is found again from the largest blob in the whole frame (centre and scale).
"""

from __future__ import annotations

import math
import time
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from ..geometry import apply_h, polygon_area, polygon_centroid
from ..interfaces import PluginConfig, Tracker
from ..types import FloatArray, Frame, TemplateView, Track
from .rectify import Decomposers, polygon_stats, rectify
from .template import Aligner, _convex, levels_for, pyramid
from .threshold import colour_mask, largest_blob, learn_hsv_range


class SegmentationConfig(PluginConfig):
    plugin: Literal["segmentation"] = "segmentation"
    mode: Literal["hsv", "otsu"] = "hsv"
    hue_margin: int = Field(8, ge=0, le=90)
    min_saturation: int = Field(80, ge=0, le=255)
    min_value: int = Field(30, ge=0, le=255)
    otsu_polarity: Literal["bright", "dark"] = "bright"
    indicator: Literal["soft", "binary"] = Field(
        "soft", description="soft: fractional membership from a feature learnt from the "
        "template (sub-pixel); binary: threshold mask")
    method: Literal["gn", "ecc"] = Field("gn", description="gn: Gauss-Newton on eq. 28; ecc: "
                                         "OpenCV ECC on the indicator images")
    sigma_px: float = Field(1.5, gt=0, description="indicator smoothing (full-res px)")
    coarse_px: float = Field(24.0, gt=4)
    max_levels: int = Field(3, ge=1, le=6)
    max_points: int = Field(1500, ge=50)
    max_iterations: int = Field(15, ge=1)
    eps_px: float = Field(0.02, gt=0)
    margin: float = Field(0.25, ge=0, description="search window, in target sizes")
    margin_px: int = Field(10, ge=0)
    min_score: float = Field(0.7, ge=-1, le=1, description="lost below this indicator ZNCC")
    confident_score: float = Field(
        0.95, ge=-1, le=1, description="below this, the blob search runs too (the warp may be "
        "a wrong local optimum) and the better match wins")
    min_visible: float = Field(0.3, ge=0, le=1, description="lost below this share in view")
    search: bool = Field(True, description="the whole-image blob search that (re-)acquires "
                         "the target; off: the alignment alone, from the previous warp (or "
                         "identity at the start), as the paper's eq. 28 from identity")
    alpha_method: Literal["rotation", "translation"] = Field(
        "rotation", description="eq. 26 (segmented area over rotated template) or eq. 27")


class SegmentationTracker(Tracker):
    """Segmentation tracker; see the module doc."""

    Config = SegmentationConfig

    def __init__(self, config: SegmentationConfig | None = None, context: object = None) -> None:
        super().__init__(config or SegmentationConfig(), context)
        self.cfg: SegmentationConfig = self.config  # type: ignore[assignment]
        self.H: FloatArray | None = None
        self._low = np.zeros(3, np.uint8)
        self._high = np.full(3, 255, np.uint8)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))

    def _feature(self, img: NDArray[np.uint8]) -> NDArray[Any]:
        """The scalar the soft indicator ramps over: larger on the target."""
        if self.cfg.mode == "hsv":
            if img.ndim == 2:
                raise ValueError("segmentation tracker in hsv mode needs colour frames; use "
                                 "mode: otsu for grey images")
            return cv2.transform(img.astype(np.float32), self._w_feat).reshape(img.shape[:2])
        g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        f = g.astype(np.float32)
        return f if self.cfg.otsu_polarity == "bright" else -f

    def _soft(self, img: NDArray[np.uint8]) -> NDArray[Any]:
        """Membership in [0, 1]: 0 at the surroundings' extreme, 1 at the target's."""
        f = self._feature(img)
        return np.clip((f - self._lo) * self._inv_span, 0.0, 1.0)

    def _segment(self, img: NDArray[np.uint8]) -> NDArray[Any]:
        c = self.cfg
        if c.indicator == "soft":
            m: NDArray[Any] = ((self._soft(img) >= 0.5) * 255).astype(np.uint8)
        else:
            m = colour_mask(img, c.mode, self._low, self._high, c.otsu_polarity, self._otsu,
                            "segmentation tracker")
        return cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)

    def _indicator(self, mask: NDArray[Any], scale: float = 1.0) -> NDArray[Any]:
        """Smoothed indicator: a 0/255 mask, or a soft membership (float) as it is. ``scale``:
        the target's size relative to the template: the blur is ``sigma_px`` in template
        pixels, so the warped template indicator and the current one match (a fixed blur in
        image pixels biases the scale and slows convergence when the size changes 2x)."""
        f = mask.astype(np.float32) * (1.0 / 255.0) if mask.dtype == np.uint8 else mask
        return cv2.GaussianBlur(f, (0, 0), max(0.5, self.cfg.sigma_px * scale))

    def _learn_soft(self, image: NDArray[np.uint8], region: NDArray[Any]) -> None:
        """Feature and ramp from the template: the target's pixels (region, eroded) against a
        ring of surroundings; the ramp spans from the surroundings' 99th to the target's 1st
        percentile, centred between their medians (or the middle half between the medians where the
        two overlap)."""
        inner = cv2.erode(region, np.ones((5, 5), np.uint8)) > 0
        side = int(max(8, 0.25 * math.sqrt(max(cv2.countNonZero(region), 1))))
        ring = (cv2.dilate(region, np.ones((2 * side + 1,) * 2, np.uint8)) > 0) & ~(
            cv2.dilate(region, np.ones((7, 7), np.uint8)) > 0)
        if inner.sum() < 16 or ring.sum() < 16:
            raise ValueError("segmentation tracker: template region too small to learn from")
        if self.cfg.mode == "hsv":
            if image.ndim == 2:
                raise ValueError("segmentation tracker in hsv mode needs colour frames; use "
                                 "mode: otsu for grey images")
            x = image.reshape(-1, 3).astype(np.float64)
            t, b = x[inner.ravel()], x[ring.ravel()]
            cov = np.cov(t.T) + np.cov(b.T) + np.eye(3)
            w = np.linalg.solve(cov, t.mean(axis=0) - b.mean(axis=0))
            w /= np.linalg.norm(w)
            self._w_feat = w.reshape(1, 3).astype(np.float32)
        f = self._feature(image)
        ft, fb = f[inner], f[ring]
        mt, mb = float(np.median(ft)), float(np.median(fb))
        if mt - mb < 1e-3:
            raise ValueError("segmentation tracker: the target does not stand out from its "
                             "surroundings in the template")
        # centred between the two: a mixed pixel at half coverage maps to 1/2, so blur (or
        # the camera's own pixel integration) does not move the boundary
        mid = 0.5 * (mt + mb)
        half = min(mid - float(np.percentile(fb, 99)), float(np.percentile(ft, 1)) - mid)
        if half < 0.1 * (mt - mb):  # the classes overlap: the middle half between the medians
            half = 0.25 * (mt - mb)
        lo, hi = mid - half, mid + half
        self._lo, self._inv_span = lo, 1.0 / (hi - lo)

    def initialize(self, template: TemplateView) -> None:
        c = self.cfg
        self.template = template
        self.K0 = template.intrinsics.K
        region = template.region_mask()
        self._otsu: float | None = None
        if c.mode == "hsv":
            self._low, self._high = learn_hsv_range(
                template, c.hue_margin, c.min_saturation, c.min_value, "segmentation tracker")
        else:
            g = template.image if template.image.ndim == 2 else cv2.cvtColor(
                template.image, cv2.COLOR_BGR2GRAY)
            flag = cv2.THRESH_BINARY if c.otsu_polarity == "bright" else cv2.THRESH_BINARY_INV
            self._otsu, _ = cv2.threshold(g, 0, 255, flag | cv2.THRESH_OTSU)
        if c.indicator == "soft":
            self._learn_soft(template.image, region)
        seg = self._segment(template.image)
        contour, area = largest_blob(seg)
        if contour is None or area <= 0:
            raise ValueError("segmentation tracker: no target found in the template view")
        phi0 = np.zeros_like(seg)
        cv2.drawContours(phi0, [contour], 0, 255, -1)
        band = cv2.dilate(phi0, np.ones((9, 9), np.uint8))
        if c.indicator == "soft":
            soft0 = self._soft(template.image)
            self.A0_seg = float(soft0[band > 0].sum())
            phi0 = soft0 * (band > 0)  # the target only: nothing else of the template view
            band = cv2.dilate(band, np.ones((5, 5), np.uint8))
        else:
            self.A0_seg = float(cv2.countNonZero(phi0))
        side = min(np.ptp(template.corners[:, 0]), np.ptp(template.corners[:, 1]))
        levels = levels_for(float(side), c.coarse_px, c.max_levels)
        self.aligner = Aligner(self._indicator(phi0), band, template.corners, self.K0, levels,
                               c.max_points, zncc=False, erode_px=0)
        self.A0 = polygon_area(template.corners)
        self._decomposers = Decomposers(template)
        self.H = np.eye(3)
        self._acquired = False

    def reset(self) -> None:
        self.H = None
        self._acquired = False
        if hasattr(self, "_decomposers"):
            self._decomposers.reset()

    def _find(self, img: NDArray[np.uint8]) -> FloatArray | None:
        """Coarse warp from the largest blob of the whole frame: shift and scale."""
        contour, area = largest_blob(self._segment(img))
        if contour is None or area < 0.01 * self.A0_seg:
            return None
        m = cv2.moments(contour)
        if m["m00"] <= 0:
            return None
        u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
        s = math.sqrt(area / self.A0_seg)
        cu, cv_ = polygon_centroid(self.template.corners)
        return np.array([[s, 0, u - s * cu], [0, s, v - s * cv_], [0, 0, 1.0]])

    def _align(self, img: NDArray[np.uint8], H0: FloatArray
               ) -> tuple[FloatArray, float, int, float] | None:
        c = self.cfg
        h, w = img.shape[:2]
        q = apply_h(H0, self.template.corners)
        if not np.all(np.isfinite(q)):
            return None
        lo, hi = q.min(axis=0), q.max(axis=0)
        mg = c.margin * float(np.max(hi - lo)) + c.margin_px
        x0, y0 = int(lo[0] - mg), int(lo[1] - mg)
        x1, y1 = int(hi[0] + mg) + 2, int(hi[1] + mg) + 2
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        if cx1 - cx0 < 8 or cy1 - cy0 < 8:
            return None
        if c.indicator == "soft":
            seg = self._soft(img[cy0:cy1, cx0:cx1])
            area = float(seg.sum())
        else:
            seg = self._segment(img[cy0:cy1, cx0:cx1])
            area = float(cv2.countNonZero(seg))
        if (cx0, cy0, cx1, cy1) != (x0, y0, x1, y1):
            # the target runs past the image edge: continue its indicator there (replicate),
            # or the edge would look like the target's boundary
            seg = cv2.copyMakeBorder(seg, cy0 - y0, y1 - cy1, cx0 - x0, x1 - cx1,
                                     cv2.BORDER_REPLICATE)
        scale = math.sqrt(max(polygon_stats(q)[0], 1e-9) / self.A0)
        crops = pyramid(self._indicator(seg, scale), self.aligner.n_levels)
        try:
            if c.method == "gn":
                b = 2.0 * c.sigma_px * scale  # the indicator is blurred across the image edge
                box = (b if x0 < 0 else -1e9, b if y0 < 0 else -1e9,
                       w - 1 - b if x1 > w else 1e9, h - 1 - b if y1 > h else 1e9)
                H, score, its = self.aligner.align_ic(crops, (float(x0), float(y0)), H0,
                                                      c.max_iterations, c.eps_px, box)
            else:
                H, score, its = self.aligner.align_ecc(crops, (float(x0), float(y0)), H0,
                                                       c.max_iterations, 1e-4)
        except (FloatingPointError, np.linalg.LinAlgError, cv2.error):
            return None
        return H, score, its, area

    def _reject(self, H: FloatArray, score: float, w: int, h: int) -> str:
        """Why a converged warp is not the target ("" when it is)."""
        q = apply_h(H, self.template.corners)
        if not np.all(np.isfinite(q)):
            return "degenerate warp"
        ratio = polygon_stats(q)[0] / self.A0
        if not 1e-3 < ratio < 1e3 or not _convex(q):
            return "degenerate warp"
        vis = self.aligner.visible_share(H, w, h)
        if vis < self.cfg.min_visible:
            return f"target out of view ({vis:.0%} visible)"
        if score < self.cfg.min_score:
            return f"indicator match {score:.2f} too low"
        return ""

    def on_update(self, frame: Frame) -> Track:
        t0 = time.perf_counter()
        if not hasattr(self, "aligner"):
            raise RuntimeError("segmentation tracker: initialize(template) before update()")
        img = frame.image
        h, w = img.shape[:2]
        its = 0
        best: tuple[FloatArray, float, int, float] | None = None
        why = "target not found"

        def attempt(H0: FloatArray | None) -> None:
            nonlocal best, its, why
            r = self._align(img, H0) if H0 is not None else None
            if r is None:
                return
            its += r[2]
            bad = self._reject(r[0], r[1], w, h)
            if bad:
                why = bad
            elif best is None or r[1] > best[1]:
                best = r

        # without the search, a lost or reset tracker starts again from identity (the
        # template's own place), as at the start
        attempt(self.H if self.H is not None or self.cfg.search else np.eye(3))
        if self.cfg.search and (best is None or best[1] < self.cfg.confident_score
                                or not self._acquired):
            attempt(self._find(img))
        if best is None:
            self.H = None
            return Track.lost(frame.stamp_ns, why, (time.perf_counter() - t0) * 1e3)
        self._acquired = True
        r = best
        H, score, _its, area = r
        corners = apply_h(H, self.template.corners)
        self.H = H
        intr = frame.intrinsics
        _, cu, cv_ = polygon_stats(corners)
        # the segmented area, in units of the template's quadrilateral area
        seg_area = area * self.A0 / self.A0_seg
        rect = rectify(self._decomposers(intr), H, self.cfg.alpha_method, measured_area=seg_area)
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=(cu - intr.cx, cv_ - intr.cy),
                     alpha_raw=rect.alpha_raw, alpha_rectified=rect.alpha_rectified,
                     area_px=area, H=H, corners=corners,
                     pose=rect.pose.matrix() if rect.pose is not None else None,
                     quality=float(max(0.0, min(1.0, score))), iterations=its,
                     time_ms=(time.perf_counter() - t0) * 1e3)

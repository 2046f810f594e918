"""Template-based tracker (paper eq. 29): align the template's intensities to the current image
under a plane-induced warp, and from the warp the rectified area ratio (eq. 26/27).

Methods (``method``):
- ``ic``: inverse-compositional Gauss-Newton over an 8-DOF homography (Baker-Matthews), with
  ZNCC normalisation (the warped patch is normalised to zero mean and unit variance each
  iteration, so a gain/bias change of the scene costs nothing), coarse to fine on a pyramid of
  the region of interest only. The steepest-descent images and the inverse Hessian are
  precomputed per level (``Hinv J^T``, 8 x N), so an iteration is one ``perspectiveTransform``
  of the samples, one ``remap`` of them, one ``meanStdDev`` and one matrix-vector product;
  the coarse levels are skipped when the previous frame's correction was small
  (``adaptive_levels``). The fastest and, with ESM, the most robust here (0.4-0.7 ms a frame
  at 320x240 with a 100 px template, ECC 2.8-3.9 ms in the same run; median corner error
  0.07 px against ECC's 0.03: ``tools/bench_trackers.py``).
- ``esm``: second-order (Benhimane-Malis), 3-4x the cost of ``ic`` at the same accuracy.
- ``se3``: the paper's parameterisation: rotation ``exp(omega^)`` and translation ``T`` of a
  fronto-parallel template at ``z0`` with known intrinsics (6 DOF), Gauss-Newton with the
  perturbation on the current camera's side (the only side on which the family is closed), so
  it needs the current image's gradients: slower than ``ic``, but the pose is its output.
- ``ecc``: OpenCV's ``findTransformECC`` (MOTION_HOMOGRAPHY) on the same pyramids: the baseline.
  Facts measured here (DESIGN.md section 8): no internal blur (``gaussFiltSize=1``) so the
  template and image are smoothed alike, ``H[2, 2]`` normalised before each call, ``cv2.error``
  means divergence.

Each frame starts from the previous warp (optionally a constant-velocity prediction, falling back
to the previous warp when the prediction does not converge). The quality score is the final
ZNCC times the share of template pixels still in view; below ``min_zncc`` or ``min_visible``
the target is lost. Acquisition (the first frame, where the only guess is the template's own
pose, possibly at another scale), re-detection of a lost target, and a doubtful match (ZNCC
below ``confident_zncc``: possibly a wrong local optimum) run a global search: ZNCC template
matching over scales (``cv2.matchTemplate`` on an image pyramid, translation and scale),
the best few matches refined by the aligner, then ORB features + RANSAC homography against the
template (in-plane rotation); the best refined match by ZNCC wins.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from ..geometry import apply_h, polygon_area
from ..interfaces import PluginConfig, Tracker
from ..types import FloatArray, Frame, TemplateView, Track
from .rectify import E3, Decomposers, PlanePose, _fit_rt_given_n, polygon_stats, rectify

F32 = NDArray[Any]  # float32 images and sample vectors (OpenCV's stubs type them loosely)


def level_matrix(level: int, origin: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Full-resolution pixel -> pixel of pyramid ``level`` of a crop at ``origin``.

    ``cv2.pyrDown`` puts level-l pixel centres at ``(x + 0.5) / 2^l - 0.5``."""
    s = 0.5**level
    return np.array([[s, 0.0, (0.5 - origin[0]) * s - 0.5],
                     [0.0, s, (0.5 - origin[1]) * s - 0.5], [0.0, 0.0, 1.0]])


def clipped(crops: list[F32], high: float = 254.5) -> bool:
    """Whether the finest crop has clipped (over-exposed) pixels: one ``minMaxLoc``."""
    return bool(cv2.minMaxLoc(crops[0])[1] >= high)


def level_matrix_inv(C: FloatArray) -> FloatArray:
    """Inverse of a :func:`level_matrix` (a scaling and a shift), in closed form."""
    s, tx, ty = C[0, 0], C[0, 2], C[1, 2]
    return np.array([[1.0 / s, 0.0, -tx / s], [0.0, 1.0 / s, -ty / s], [0.0, 0.0, 1.0]])


def pyramid(img: F32, levels: int) -> list[F32]:
    out = [img]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def levels_for(size_px: float, coarse_px: float, max_levels: int = 5) -> int:
    """Pyramid depth that brings the template's smaller side down to about ``coarse_px``."""
    n = 1 + max(0, math.floor(math.log2(max(size_px, 1.0) / coarse_px)))
    return int(min(max_levels, n))


def roi_pyramid(image: NDArray[np.uint8], corners: FloatArray, margin: float, margin_px: float,
                levels: int) -> tuple[list[F32], tuple[float, float]] | None:
    """Grey float32 pyramid of the region around ``corners`` (``margin`` target sizes plus
    ``margin_px``) and its origin; None when nothing of it is in the image. Only the region is
    converted: a full-frame conversion costs more than the alignment's first level."""
    h, w = image.shape[:2]
    if not np.all(np.isfinite(corners)):
        return None
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    m = margin * float(np.max(hi - lo)) + margin_px
    x0, y0 = max(0, int(lo[0] - m)), max(0, int(lo[1] - m))
    x1, y1 = min(w, int(hi[0] + m) + 2), min(h, int(hi[1] + m) + 2)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    roi: NDArray[Any] = image[y0:y1, x0:x1]
    if roi.ndim == 3:
        roi = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY)
    return pyramid(roi.astype(np.float32), levels), (float(x0), float(y0))


@dataclass
class _Level:
    """Sample points of one template level, with the precomputed IC Jacobian and Hessian."""

    xn: F32  # normalised template coordinates of the samples
    yn: F32
    m: NDArray[Any]  # 3xN rays K0^-1 [u v 1] of the samples (for se3)
    t: F32  # template values (normalised if zncc)
    gx: F32  # template gradient in normalised coordinates (normalised if zncc)
    gy: F32
    J: F32  # N x 8 steepest-descent images
    Hinv: NDArray[Any]
    scale: float  # template-level px per normalised unit
    image: F32  # the template level image (for ECC)
    mask: NDArray[Any]
    to_level: FloatArray  # template full-res px -> this level's crop px
    pts: F32  # 1 x N x 2 float32 (xn, yn): the samples as cv2.perspectiveTransform wants them
    G: F32  # 8 x N float32: Hinv @ J^T, so an IC step is one matrix-vector product
    Gt: NDArray[Any]  # G @ t (float64)
    hull: tuple[float, float, float, float]  # xn min, xn max, yn min, yn max of the samples
    tz: F32  # template values at zero mean and unit variance (for the ZNCC score)
    raw: F32  # the template samples' grey levels


class Aligner:
    """Coarse-to-fine alignment of a template (given as pyramid levels) to image crops.

    Template points live in normalised coordinates ``x_n = (x - c) / s`` of the template's
    full-resolution pixels. ``zncc=True`` normalises both sides to zero mean and unit variance
    over the samples (gain/bias invariant); ``zncc=False`` is plain SSD (indicator images).
    """

    def __init__(self, gray: F32, sample_mask: NDArray[Any], corners: FloatArray,
                 K0: FloatArray, levels: int, max_points: int = 2000, zncc: bool = True,
                 erode_px: int = 1) -> None:
        self.zncc = zncc
        self.K0 = K0
        self.corners = np.asarray(corners, float).reshape(4, 2)
        self.centre = self.corners.mean(axis=0)
        self.s = max(0.5 * math.sqrt(polygon_area(self.corners)), 1.0)
        self.N = np.array([[1 / self.s, 0, -self.centre[0] / self.s],
                           [0, 1 / self.s, -self.centre[1] / self.s], [0, 0, 1.0]])
        self.Ninv = np.linalg.inv(self.N)
        self.n_levels = levels
        pad = 2**levels + 2
        h, w = gray.shape
        ys, xs = np.nonzero(sample_mask)
        if len(xs) == 0:
            raise ValueError("template region is empty")
        x0, y0 = max(0, int(xs.min()) - pad), max(0, int(ys.min()) - pad)
        x1, y1 = min(w, int(xs.max()) + pad + 1), min(h, int(ys.max()) + pad + 1)
        self.origin = (float(x0), float(y0))
        crop = pyramid(np.ascontiguousarray(gray[y0:y1, x0:x1]), levels)
        mcrop = sample_mask[y0:y1, x0:x1]
        K0inv = np.linalg.inv(K0)
        self.levels: list[_Level] = []
        for lev, img in enumerate(crop):
            Lm = level_matrix(lev, self.origin)
            hh, ww = img.shape
            mk = cv2.resize(mcrop, (ww, hh), interpolation=cv2.INTER_AREA)
            mk = (mk >= 128).astype(np.uint8) * 255
            if erode_px > 0:
                mk = cv2.erode(mk, np.ones((2 * erode_px + 1,) * 2, np.uint8))
            gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
            gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
            sel = mk > 0
            sel[:1, :] = sel[-1:, :] = False
            sel[:, :1] = sel[:, -1:] = False
            if not zncc:  # indicator images: only the band where the indicator changes informs
                sel &= (np.abs(gx) + np.abs(gy)) > 1e-3
            n_all = int(sel.sum())
            if n_all < 16:
                break
            ys_l, xs_l = np.nonzero(sel)
            if n_all > max_points:
                # a random subset: a regular grid aliases the texture and biases the optimum
                # (0.1-0.2 px measured); random samples are unbiased
                keep = np.sort(np.random.default_rng(lev).choice(n_all, max_points, False))
                ys_l, xs_l = ys_l[keep], xs_l[keep]
            xf = (xs_l + 0.5) * 2**lev - 0.5 + x0  # template full-res coordinates
            yf = (ys_l + 0.5) * 2**lev - 0.5 + y0
            xn = ((xf - self.centre[0]) / self.s).astype(np.float32)
            yn = ((yf - self.centre[1]) / self.s).astype(np.float32)
            tv = img[ys_l, xs_l].astype(np.float32)
            scale = self.s / 2**lev
            gxs = gx[ys_l, xs_l] * scale
            gys = gy[ys_l, xs_l] * scale
            raw = tv.astype(np.float32)
            if zncc:
                sd = float(tv.std()) or 1.0
                tv = (tv - tv.mean()) / sd
                gxs, gys = gxs / sd, gys / sd
            r = gxs * xn + gys * yn
            J = np.stack([gxs * xn, gxs * yn, gxs, gys * xn, gys * yn, gys, -r * xn, -r * yn],
                         axis=1).astype(np.float32)
            Hs = J.T.astype(np.float64) @ J
            m = K0inv @ np.vstack([xf, yf, np.ones_like(xf)])
            Hinv = np.linalg.inv(Hs)
            G = (Hinv @ J.T.astype(np.float64)).astype(np.float32)
            tv = tv.astype(np.float32)
            tz = ((tv - tv.mean()) / (float(tv.std()) or 1.0)).astype(np.float32)
            pts = np.ascontiguousarray(np.stack([xn, yn], axis=1)[None], np.float32)
            hull = (float(xn.min()), float(xn.max()), float(yn.min()), float(yn.max()))
            self.levels.append(_Level(xn, yn, m, tv, gxs.astype(np.float32),
                                      gys.astype(np.float32), J, Hinv, scale, img, mk, Lm,
                                      pts, G, G.astype(np.float64) @ tv, hull, tz, raw))
        if not self.levels:
            raise ValueError("template too small or textureless to track")
        self.n_levels = len(self.levels)
        fine = self.levels[0]
        self.fine_pts = (self.Ninv @ np.vstack([fine.xn, fine.yn, np.ones_like(fine.xn)]))

    # -- common ----------------------------------------------------------------------------
    def visible_share(self, H: FloatArray, width: int, height: int) -> float:
        P = H @ self.Ninv
        if _hull_inside(P, self.levels[0].hull, 0.0, 0.0, width - 1.0, height - 1.0):
            return 1.0  # every sample lies in the hull's image, a convex set inside the frame
        q = H @ self.fine_pts
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = q[0] / q[2], q[1] / q[2]
        ok = (q[2] > 0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        return float(ok.mean())

    def _sample(self, img: F32, P: FloatArray, lv: _Level,
                box: tuple[float, float, float, float] | None = None
                ) -> tuple[F32, NDArray[np.bool_]]:
        xn, yn = lv.xn, lv.yn
        w = P[2, 0] * xn + P[2, 1] * yn + P[2, 2]
        u = ((P[0, 0] * xn + P[0, 1] * yn + P[0, 2]) / w).astype(np.float32)
        v = ((P[1, 0] * xn + P[1, 1] * yn + P[1, 2]) / w).astype(np.float32)
        hh, ww = img.shape[:2]
        bx0, by0, bx1, by1 = box if box is not None else (0.0, 0.0, ww - 1.0, hh - 1.0)
        valid = (w > 0) & (u >= bx0) & (u <= bx1) & (v >= by0) & (v <= by1)
        vals = cv2.remap(img, u.reshape(1, -1), v.reshape(1, -1), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        return vals.reshape(-1) if vals.ndim == 2 else vals.reshape(-1, vals.shape[-1]), valid

    # -- inverse compositional, 8 DOF -----------------------------------------------------
    def align_ic(self, crops: list[F32], origin: tuple[float, float], H: FloatArray,
                 max_iter: int, eps: float,
                 valid_box: tuple[float, float, float, float] | None = None,
                 first_level: int | None = None, saturated: bool = False
                 ) -> tuple[FloatArray, float, int]:
        """Returns (H, zncc at the finest level, iterations); raises FloatingPointError on a
        degenerate warp. ``valid_box`` (full-res x0, y0, x1, y1): samples that land outside it
        do not count (the part of a padded crop that lies beyond the image). ``first_level``:
        start there instead of at the coarsest level (a good warm start needs no coarse pass).
        ``saturated``: the crop has clipped pixels (:func:`clipped`); where more than 1% of
        the samples are clipped although the template is not white there, the exposure went
        up and the clipped samples do not count (they fit no gain/bias model: a gain of 1.3
        on a black-and-white marker biased the alignment by 0.6-1.2 px). At an unchanged
        exposure and the true warp, none are, and all samples count.

        While every sample lands inside the crop (checked on the hull of the samples: a
        homography with ``w > 0`` maps a convex set to a convex set), an iteration is one
        ``perspectiveTransform``, one ``remap``, one ``meanStdDev`` and one matrix-vector product
        with the precomputed ``Hinv J^T``; otherwise the masked path below solves with the
        samples still in view."""
        its = 0
        score = 0.0
        top = min(self.n_levels, len(crops)) - 1
        if first_level is not None:
            top = max(0, min(top, first_level))
        for lev in range(top, -1, -1):
            lv = self.levels[lev]
            C = level_matrix(lev, origin)
            P = C @ H @ self.Ninv
            P /= P[2, 2]
            img = crops[lev]
            hh, ww = img.shape[:2]
            box = None
            if valid_box is not None:
                box = (C[0, 0] * valid_box[0] + C[0, 2], C[1, 1] * valid_box[1] + C[1, 2],
                       C[0, 0] * valid_box[2] + C[0, 2], C[1, 1] * valid_box[3] + C[1, 2])
            fx0, fy0 = (max(0.0, box[0]), max(0.0, box[1])) if box else (0.0, 0.0)
            fx1 = min(ww - 1.0, box[2]) if box else ww - 1.0
            fy1 = min(hh - 1.0, box[3]) if box else hh - 1.0
            last: F32 | None = None
            for _ in range(max_iter):
                its += 1
                keep = None
                if _hull_inside(P, lv.hull, fx0, fy0, fx1, fy1):
                    uv = cv2.perspectiveTransform(lv.pts, P)
                    vals = cv2.remap(img, uv, None, cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE).reshape(-1)
                    if self.zncc:
                        mu_a, sd_a = cv2.meanStdDev(vals)
                        mu, sd = float(mu_a[0, 0]), float(sd_a[0, 0])
                        if not sd > 1e-6:
                            raise FloatingPointError("flat image under the template")
                        if saturated:
                            clip = vals >= 250.0
                            # clipped here where the template is not white: the exposure went
                            # up, and no clipped sample fits the gain/bias model any more
                            if float((clip & (lv.raw < 245.0)).mean()) > 0.01:
                                keep = ~clip
                        if keep is None:
                            dp = (lv.G @ (vals - np.float32(mu))) * (1.0 / sd) - lv.Gt
                            last = vals
                    else:
                        dp = lv.G @ vals - lv.Gt
                        last = vals
                else:
                    vals = None
                if vals is None or keep is not None:
                    last = None
                    dp = self._ic_step_masked(img, P, lv, box, keep)
                p0, p1, p2, p3, p4, p5, p6, p7 = dp.tolist()
                # P <- P D^-1 with D = I + [dp]: the adjugate suffices (P is normalised after)
                a, e = 1.0 + p0, 1.0 + p4
                P = P @ np.array([[e - p5 * p7, p2 * p7 - p1, p1 * p5 - p2 * e],
                                  [p5 * p6 - p3, a - p2 * p6, p2 * p3 - a * p5],
                                  [p3 * p7 - e * p6, p1 * p6 - a * p7, a * e - p1 * p3]])
                P /= P[2, 2]
                # largest corner motion of the update, in this level's pixels
                step = lv.scale * (abs(p0) + abs(p1) + abs(p2) + abs(p3) + abs(p4) + abs(p5)
                                   + 2.0 * (abs(p6) + abs(p7)))
                if not math.isfinite(step):
                    raise FloatingPointError("warp diverged")
                if step < eps:
                    break
            H = level_matrix_inv(C) @ P @ self.N
            if lev == 0:
                if last is not None:  # ZNCC of the last sampled warp (tz: zero mean, unit var)
                    mu_a, sd_a = cv2.meanStdDev(last)
                    sd = float(sd_a[0, 0])
                    score = float((last - np.float32(mu_a[0, 0])) @ lv.tz) / (
                        len(lv.tz) * sd) if sd > 1e-9 else 0.0
                else:
                    vals, valid = self._sample(img, P, lv, box)
                    score = self._zncc(vals, valid, lv.t)
        return H / H[2, 2], score, its

    def _ic_step_masked(self, img: F32, P: FloatArray, lv: _Level,
                        box: tuple[float, float, float, float] | None,
                        keep: NDArray[np.bool_] | None = None) -> NDArray[Any]:
        """One IC step with the samples that land in view (or in ``box``), and in ``keep``,
        only."""
        vals, valid = self._sample(img, P, lv, box)
        if keep is not None:
            valid &= keep
        nv = int(valid.sum())
        if nv < 16:
            raise FloatingPointError("template left the search window")
        allv = nv == len(valid)
        i = vals if allv else vals[valid]
        t = lv.t if allv else lv.t[valid]
        J = lv.J if allv else lv.J[valid]
        if self.zncc:
            sd = float(i.std())
            if sd < 1e-6:
                raise FloatingPointError("flat image under the template")
            i = (i - i.mean()) / sd
            if not allv:
                # normalise the template over the same samples as the image, or the residual
                # is not zero at the true warp (a bias of a pixel where half the samples go)
                st = float(t.std())
                if st < 1e-6:
                    raise FloatingPointError("flat template where the samples are")
                t = (t - t.mean()) / st
                J = J / np.float32(st)
        e = i - t
        if allv:
            return np.asarray(lv.Hinv @ (lv.J.T @ e).astype(np.float64))
        return np.linalg.solve((J.T @ J).astype(np.float64), (J.T @ e).astype(np.float64))

    def _zncc(self, vals: F32, valid: NDArray[np.bool_], t: F32) -> float:
        if valid.sum() < 16:
            return 0.0
        i, tt = vals[valid].astype(np.float64), t[valid].astype(np.float64)
        i = i - i.mean()
        tt = tt - tt.mean()
        den = math.sqrt(float(i @ i) * float(tt @ tt))
        return float(i @ tt / den) if den > 0 else 0.0

    # -- ESM (efficient second-order minimisation), 8 DOF ---------------------------------
    def align_esm(self, crops: list[F32], origin: tuple[float, float], H: FloatArray,
                  max_iter: int, eps: float) -> tuple[FloatArray, float, int]:
        """Forward-compositional Gauss-Newton with the mean of the template's and the warped
        image's gradients (Benhimane-Malis): second-order convergence, and no bias where the
        current view resamples the template (foreshortening, scale), which IC's fixed template
        Jacobian suffers from."""
        its = 0
        score = 0.0
        for lev in range(min(self.n_levels, len(crops)) - 1, -1, -1):
            lv = self.levels[lev]
            C = level_matrix(lev, origin)
            P = C @ H @ self.Ninv
            P /= P[2, 2]
            img = crops[lev]
            gxi = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
            gyi = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
            stack = cv2.merge([img, gxi, gyi])
            xn, yn = lv.xn, lv.yn
            for _ in range(max_iter):
                its += 1
                w = P[2, 0] * xn + P[2, 1] * yn + P[2, 2]
                u = (P[0, 0] * xn + P[0, 1] * yn + P[0, 2]) / w
                v = (P[1, 0] * xn + P[1, 1] * yn + P[1, 2]) / w
                hh, ww = img.shape
                valid = (w > 0) & (u >= 0) & (u <= ww - 1) & (v >= 0) & (v <= hh - 1)
                if int(valid.sum()) < 16:
                    raise FloatingPointError("template left the search window")
                smp = cv2.remap(stack, u.astype(np.float32).reshape(1, -1),
                                v.astype(np.float32).reshape(1, -1), cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)
                allv = bool(valid.all())
                if not allv:
                    smp, u, v, w = smp[valid], u[valid], v[valid], w[valid]
                i, gu, gv = smp[:, 0], smp[:, 1], smp[:, 2]
                t = lv.t if allv else lv.t[valid]
                x = xn if allv else xn[valid]
                y = yn if allv else yn[valid]
                sd = 1.0
                if self.zncc:
                    sd = float(i.std())
                    if sd < 1e-6:
                        raise FloatingPointError("flat image under the template")
                    i = (i - i.mean()) / sd
                # gradient of the warped image in normalised template coordinates
                iw = 1.0 / (w * sd)
                a = gu * iw
                b = gv * iw
                wgx = a * (P[0, 0] - u * P[2, 0]) + b * (P[1, 0] - v * P[2, 0])
                wgy = a * (P[0, 1] - u * P[2, 1]) + b * (P[1, 1] - v * P[2, 1])
                gx = 0.5 * (wgx + (lv.gx if allv else lv.gx[valid]))
                gy = 0.5 * (wgy + (lv.gy if allv else lv.gy[valid]))
                r = gx * x + gy * y
                J = np.stack([gx * x, gx * y, gx, gy * x, gy * y, gy, -r * x, -r * y], axis=1)
                e = t - i
                dp = np.linalg.solve((J.T @ J).astype(np.float64), (J.T @ e).astype(np.float64))
                D = np.array([[1 + dp[0], dp[1], dp[2]], [dp[3], 1 + dp[4], dp[5]],
                              [dp[6], dp[7], 1.0]])
                P = P @ D
                P /= P[2, 2]
                if not np.all(np.isfinite(P)):
                    raise FloatingPointError("warp diverged")
                step = lv.scale * (abs(dp[:6]).sum() + 2 * abs(dp[6:]).sum())
                if step < eps:
                    break
            H = level_matrix_inv(C) @ P @ self.N
            if lev == 0:
                vals, valid = self._sample(img, P, lv)
                score = self._zncc(vals, valid, lv.t)
        return H / H[2, 2], score, its

    # -- the paper's 6 DOF: R = exp(omega^), T --------------------------------------------
    def align_se3(self, crops: list[F32], origin: tuple[float, float], K1: FloatArray,
                  R: FloatArray, T: FloatArray, z0: float, max_iter: int, eps: float
                  ) -> tuple[FloatArray, FloatArray, float, int]:
        """Gauss-Newton on (omega, T) of ``X_cur/z0 = R m + T/z0`` (fronto-parallel template at
        ``z0``), perturbed on the current side: ``R <- exp(dw^) R, T <- exp(dw^) T + dT``."""
        its = 0
        score = 0.0
        fx, fy, cx, cy = K1[0, 0], K1[1, 1], K1[0, 2], K1[1, 2]
        for lev in range(min(self.n_levels, len(crops)) - 1, -1, -1):
            lv = self.levels[lev]
            s = 0.5**lev
            C = level_matrix(lev, origin)
            img = crops[lev]
            gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
            gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
            stack = cv2.merge([img, gx, gy])
            hh, ww = img.shape
            for _ in range(max_iter):
                its += 1
                X = R @ lv.m + (T / z0)[:, None]
                if np.any(X[2] <= 1e-6):
                    raise FloatingPointError("target behind the camera")
                u = (fx * X[0] / X[2] + cx) * s + C[0, 2]
                v = (fy * X[1] / X[2] + cy) * s + C[1, 2]
                valid = (u >= 0) & (u <= ww - 1) & (v >= 0) & (v <= hh - 1)
                if valid.sum() < 16:
                    raise FloatingPointError("template left the search window")
                smp = cv2.remap(stack, u.astype(np.float32).reshape(1, -1),
                                v.astype(np.float32).reshape(1, -1), cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)[valid]
                i, Ix, Iy = (smp[:, k].astype(np.float64) for k in range(3))
                Xv = X[:, valid]
                sd = float(i.std()) if self.zncc else 1.0
                if sd < 1e-6:
                    raise FloatingPointError("flat image under the template")
                mu = i.mean() if self.zncc else 0.0
                e = lv.t[valid] - (i - mu) / sd
                gu = Ix * s * fx / Xv[2] / sd
                gv = Iy * s * fy / Xv[2] / sd
                gw = -(gu * Xv[0] + gv * Xv[1]) / Xv[2]
                g = np.stack([gu, gv, gw], axis=1)
                Jw = np.cross(Xv.T, g)
                J = np.hstack([Jw, g / z0])
                d = np.linalg.lstsq(J, e, rcond=None)[0]
                dR = cv2.Rodrigues(d[:3])[0]
                R = dR @ R
                T = dR @ T + d[3:]
                if not np.all(np.isfinite(T)):
                    raise FloatingPointError("pose diverged")
                step = float(np.linalg.norm(d[:3]) + np.linalg.norm(d[3:]) / z0) * lv.scale
                if step < eps:
                    break
            if lev == 0:
                Hn = K1 @ (R + np.outer(T / z0, E3)) @ np.linalg.inv(self.K0)
                P = C @ Hn @ self.Ninv
                vals, valid = self._sample(img, P / P[2, 2], lv)
                score = self._zncc(vals, valid, lv.t)
        return R, T, score, its

    # -- OpenCV ECC baseline ----------------------------------------------------------------
    def align_ecc(self, crops: list[F32], origin: tuple[float, float], H: FloatArray,
                  max_iter: int, eps: float) -> tuple[FloatArray, float, int]:
        score = 0.0
        its = 0
        for lev in range(min(self.n_levels, len(crops)) - 1, -1, -1):
            lv = self.levels[lev]
            C = level_matrix(lev, origin)
            W = C @ H @ np.linalg.inv(lv.to_level)
            W = (W / W[2, 2]).astype(np.float32)
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iter, eps)
            try:
                if hasattr(cv2, "findTransformECCWithMask"):  # OpenCV >= 4.12: template mask
                    score, W = cv2.findTransformECCWithMask(
                        lv.image, crops[lev], lv.mask, _ones(crops[lev].shape), W,
                        cv2.MOTION_HOMOGRAPHY, crit, 1)
                else:  # older OpenCV masks only the input: the template crop includes its edge
                    score, W = cv2.findTransformECC(lv.image, crops[lev], W,
                                                    cv2.MOTION_HOMOGRAPHY, crit,
                                                    _ones(crops[lev].shape), 1)
            except cv2.error as e:
                raise FloatingPointError(f"ECC diverged: {e}") from None
            its += max_iter
            H = level_matrix_inv(C) @ W.astype(np.float64) @ lv.to_level
            H /= H[2, 2]
        return H, float(score), its


class TemplateConfig(PluginConfig):
    plugin: Literal["template"] = "template"
    method: Literal["ic", "esm", "se3", "ecc"] = Field(
        "ic", description="ic: inverse-compositional ZNCC homography (default, fastest); esm: "
        "second-order ZNCC homography; se3: the paper's 6-DOF "
        "rotation+translation; ecc: OpenCV findTransformECC baseline")
    coarse_px: float = Field(24.0, gt=4, description="template side at the coarsest level (px)")
    max_levels: int = Field(4, ge=1, le=6)
    max_points: int = Field(2000, ge=50, description="samples per pyramid level")
    max_iterations: int = Field(15, ge=1, description="per pyramid level")
    eps_px: float = Field(0.01, gt=0, description="stop when an update moves a corner less")
    predict: Literal["none", "constant_velocity"] = "constant_velocity"
    adaptive_levels: bool = Field(
        True, description="ic/esm: start coarse-to-fine at the level the previous frame's "
        "correction calls for (a warm start within a pixel needs no coarse pass); a doubtful "
        "result is redone on the full pyramid")
    level_basin_px: float = Field(1.0, gt=0, description="correction (px, at that level) a "
                                  "level is trusted to absorb, with a 2x margin")
    margin: float = Field(0.3, ge=0, description="search window around the prediction, in "
                          "template sizes")
    margin_px: int = Field(12, ge=0)
    min_zncc: float = Field(0.55, ge=-1, le=1, description="lost below this correlation")
    confident_zncc: float = Field(
        0.8, ge=-1, le=1, description="below this correlation the warp may be a wrong local "
        "optimum: the global search runs too and the better match wins")
    doubt_every: int = Field(10, ge=1, description="frames between global searches while "
                             "tracking below confident_zncc (bounds their cost)")
    min_visible: float = Field(0.3, ge=0, le=1, description="lost below this share in view")
    redetect: bool = True
    redetect_every: int = Field(1, ge=1, description="frames between re-detection tries")
    search_px: float = Field(16.0, ge=6, description="multi-scale search: the template's "
                             "smaller side at the pyramid level it is matched on (px)")
    search_min_px: float = Field(12.0, ge=6, description="smallest target side searched (px)")
    search_candidates: int = Field(3, ge=1, description="best search matches refined")
    orb_features: int = Field(800, ge=50)
    min_inliers: int = Field(12, ge=6)
    alpha_method: Literal["translation", "rotation"] = Field(
        "translation", description="rectified alpha by eq. 27 (translation) or eq. 26")


class TemplateTracker(Tracker):
    """Template tracker; see the module doc."""

    Config = TemplateConfig

    def __init__(self, config: TemplateConfig | None = None, context: object = None) -> None:
        super().__init__(config or TemplateConfig(), context)
        self.cfg: TemplateConfig = self.config  # type: ignore[assignment]
        self.H: FloatArray | None = None
        self.H_prev: FloatArray | None = None
        self._lost_frames = 0
        self._pose_RT: tuple[FloatArray, FloatArray] | None = None

    # -- set-up ---------------------------------------------------------------------------
    def initialize(self, template: TemplateView) -> None:
        c = self.cfg
        self.template = template
        self.K0 = template.intrinsics.K
        g = template.image if template.image.ndim == 2 else cv2.cvtColor(template.image,
                                                                          cv2.COLOR_BGR2GRAY)
        self.gray0 = g
        region = template.region_mask()
        side = min(np.ptp(template.corners[:, 0]), np.ptp(template.corners[:, 1]))
        levels = levels_for(float(side), c.coarse_px, c.max_levels)
        self.aligner = Aligner(g.astype(np.float32), region, template.corners, self.K0, levels,
                               c.max_points, zncc=True)
        self.A0 = polygon_area(template.corners)
        self._orb = cv2.ORB.create(c.orb_features)
        kp, des = self._orb.detectAndCompute(g, cv2.dilate(region, np.ones((5, 5), np.uint8)))
        self._kp0 = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
        self._des0 = des
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        lo = np.floor(template.corners.min(axis=0)).astype(int).clip(0)
        hi = np.ceil(template.corners.max(axis=0)).astype(int) + 1
        hi = np.minimum(hi, [g.shape[1], g.shape[0]])
        self._patch = np.ascontiguousarray(g[lo[1]:hi[1], lo[0]:hi[0]])
        pm = region[lo[1]:hi[1], lo[0]:hi[0]]
        # a mask only where the target leaves much of its bounding box (masked matching is slow)
        self._patch_mask = pm if cv2.countNonZero(pm) < 0.9 * pm.size else None
        self._patch_origin = (float(lo[0]), float(lo[1]))
        self._decomposers = Decomposers(template)
        self.reset()
        self.H = np.eye(3)  # first guess: the target where the template saw it

    def reset(self) -> None:
        self.H = None
        self.H_prev = None
        self._pose_RT = None
        self._lost_frames = 0
        self._acquired = False
        self._since_search = 0
        self._last_corr: float | None = None
        self._last_score = 0.0
        if hasattr(self, "_decomposers"):
            self._decomposers.reset()

    # -- per frame -----------------------------------------------------------------------
    def _crops(self, image: NDArray[np.uint8], H: FloatArray
               ) -> tuple[list[F32], tuple[float, float]] | None:
        return roi_pyramid(image, apply_h(H, self.template.corners), self.cfg.margin,
                           self.cfg.margin_px, self.aligner.n_levels)

    def _first_level(self) -> int | None:
        """Coarsest level needed after a correction of ``_last_corr`` px (None: all)."""
        c = self.cfg
        if not c.adaptive_levels or c.method not in ("ic", "esm") or self._last_corr is None:
            return None
        need = 2.0 * self._last_corr / c.level_basin_px
        lev = 0 if need <= 1.0 else math.ceil(math.log2(need))
        return lev if lev < self.aligner.n_levels - 1 else None

    def _align(self, image: NDArray[np.uint8], H0: FloatArray, K1: FloatArray,
               first_level: int | None = None) -> tuple[FloatArray, float, int] | None:
        c = self.cfg
        q0 = apply_h(H0, self.template.corners)
        n_lev = self.aligner.n_levels if first_level is None else first_level + 1
        cr = roi_pyramid(image, q0, c.margin, c.margin_px, n_lev)
        if cr is None:
            return None
        crops, origin = cr
        try:
            if c.method == "esm":
                return self.aligner.align_esm(crops, origin, H0, c.max_iterations, c.eps_px)
            if c.method == "ic":
                return self.aligner.align_ic(crops, origin, H0, c.max_iterations, c.eps_px,
                                             first_level=first_level,
                                             saturated=clipped(crops))
            if c.method == "ecc":
                return self.aligner.align_ecc(crops, origin, H0, c.max_iterations, 1e-4)
            R, T = self._rt_from_h(H0, K1)
            R, T, score, its = self.aligner.align_se3(crops, origin, K1, R, T, self.template.z0,
                                                      c.max_iterations, c.eps_px)
            self._pose_RT = (R, T)
            Hn = K1 @ (R + np.outer(T / self.template.z0, E3)) @ np.linalg.inv(self.K0)
            return Hn / Hn[2, 2], score, its
        except (FloatingPointError, np.linalg.LinAlgError, cv2.error):
            return None

    def _rt_from_h(self, H: FloatArray, K1: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Initial 6-DOF pose for ``H`` (the previous one when it produced ``H``)."""
        if self._pose_RT is not None:
            return self._pose_RT
        A = np.linalg.inv(K1) @ H @ self.K0
        R, t = _fit_rt_given_n(A, E3)
        return R, t * self.template.z0

    def _accept(self, H: FloatArray, score: float, w: int, h: int) -> tuple[bool, float, str]:
        c = self.cfg
        q = apply_h(H, self.template.corners)
        if not np.all(np.isfinite(q)):
            return False, 0.0, "degenerate warp"
        ratio = polygon_stats(q)[0] / self.A0
        if not 1e-3 < ratio < 1e3 or not _convex(q):
            return False, 0.0, "degenerate warp"
        vis = self.aligner.visible_share(H, w, h)
        quality = max(0.0, score) * vis
        if vis < c.min_visible:
            return False, quality, f"target out of view ({vis:.0%} visible)"
        if score < c.min_zncc:
            return False, quality, f"correlation {score:.2f} below {c.min_zncc}"
        return True, quality, ""

    def search(self, gray: NDArray[np.uint8]) -> list[FloatArray]:
        """Translation + scale candidates from ZNCC template matching over scales (best
        first). Each scale is matched on the pyramid level where the scaled template's smaller
        side is about ``search_px``: the cost stays near that of one small image per scale."""
        c = self.cfg
        patch, mask = self._patch, self._patch_mask
        ph, pw = patch.shape
        side = float(min(ph, pw))
        h, w = gray.shape
        s_lo = max(c.search_min_px, 6.0) / side
        s_hi = min(w / pw, h / ph)
        if s_hi < s_lo:
            return []
        n = 1 + math.floor(math.log(s_hi / s_lo) / math.log(2**0.25))
        pyr: list[NDArray[Any]] = [gray]
        found: list[tuple[float, FloatArray, float, float, float]] = []
        for k in range(n):
            s = s_lo * 2 ** (k / 4)
            lev = max(0, math.floor(math.log2(s * side / c.search_px)))
            while len(pyr) <= lev:
                pyr.append(cv2.pyrDown(pyr[-1]))
            img = pyr[lev]
            f = s / 2**lev
            tw, th = round(pw * f), round(ph * f)
            if tw < 6 or th < 6 or tw > img.shape[1] or th > img.shape[0]:
                continue
            tpl = cv2.resize(patch, (tw, th), interpolation=cv2.INTER_AREA)
            mk = None if mask is None else cv2.resize(mask, (tw, th),
                                                      interpolation=cv2.INTER_NEAREST)
            res = cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED, mask=mk)
            _, score, _, loc = cv2.minMaxLoc(np.nan_to_num(res, nan=-1.0, posinf=-1.0))
            sx, sy = 2**lev * tw / pw, 2**lev * th / ph
            x0, y0 = self._patch_origin
            Hs = np.array([[sx, 0.0, loc[0] * 2**lev - 0.5 - sx * (x0 - 0.5)],
                           [0.0, sy, loc[1] * 2**lev - 0.5 - sy * (y0 - 0.5)], [0.0, 0.0, 1.0]])
            found.append((float(score), Hs, loc[0] * 2**lev + 0.5 * tw * 2**lev,
                          loc[1] * 2**lev + 0.5 * th * 2**lev, tw * 2**lev))
        found.sort(key=lambda r: -r[0])
        out: list[tuple[float, FloatArray, float, float, float]] = []
        for r in found:  # distinct places only (neighbouring scales find the same one)
            if all(math.hypot(r[2] - o[2], r[3] - o[3]) > 0.3 * min(r[4], o[4]) for o in out):
                out.append(r)
            if len(out) == c.search_candidates:
                break
        return [r[1] for r in out]

    def redetect(self, gray: NDArray[np.uint8]) -> FloatArray | None:
        """ORB features + RANSAC homography from the template to ``gray``."""
        if self._des0 is None or len(self._kp0) < self.cfg.min_inliers:
            return None
        kp, des = self._orb.detectAndCompute(gray, None)
        if des is None or len(kp) < self.cfg.min_inliers:
            return None
        pairs = self._matcher.knnMatch(self._des0, des, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < self.cfg.min_inliers:
            return None
        src = self._kp0[[m.queryIdx for m in good]]
        dst = np.array([kp[m.trainIdx].pt for m in good], np.float32)
        H, inl = cv2.findHomography(src, dst, cv2.RANSAC, 4.0)
        if H is None or int(inl.sum()) < self.cfg.min_inliers:
            return None
        return np.asarray(H / H[2, 2], float)

    def on_update(self, frame: Frame) -> Track:
        t0 = time.perf_counter()
        c = self.cfg
        if not hasattr(self, "aligner"):
            raise RuntimeError("template tracker: initialize(template) before update()")
        image = frame.image
        h, w = image.shape[:2]
        K1 = frame.intrinsics.K
        starts: list[FloatArray] = []
        if self.H is not None:
            if c.predict == "constant_velocity" and self.H_prev is not None:
                starts.append(self.H @ np.linalg.inv(self.H_prev) @ self.H)
            starts.append(self.H)
        best: tuple[FloatArray, float, float, tuple[FloatArray, FloatArray] | None] | None = None
        reason = "no previous warp"
        its_total = 0

        pose0 = self._pose_RT  # se3 starts from it where it produced H0
        corr = math.inf

        def attempt(H0: FloatArray, first_level: int | None = None) -> bool:
            """Align from ``H0``; keeps the best accepted result; False if doubtful."""
            nonlocal best, reason, its_total, corr
            self._pose_RT = pose0 if H0 is self.H else None
            r = self._align(image, H0, K1, first_level)
            if r is None:
                reason = "alignment diverged"
                return False
            its_total += r[2]
            ok, quality, why = self._accept(r[0], r[1], w, h)
            if not ok:
                reason = why
                return False
            moved = float(np.abs(apply_h(r[0], self.template.corners)
                                 - apply_h(H0, self.template.corners)).max())
            if best is None or r[1] > best[2]:
                best = (r[0], quality, r[1], self._pose_RT)
                corr = moved
            if first_level is None:
                return True
            # a partial pyramid is trusted only if it moved within its basin and matched as
            # well as before
            return (moved <= c.level_basin_px * 2**first_level
                    and r[1] >= min(c.confident_zncc, self._last_score - 0.05))

        for k, H0 in enumerate(starts):
            lev = self._first_level() if k == 0 else None
            if not attempt(H0, lev) and lev is not None:
                attempt(H0)  # the full pyramid
            if best is not None and best[2] >= c.confident_zncc:
                break
        self._since_search += 1
        if c.redetect and (
                (best is None and self._lost_frames % c.redetect_every == 0)
                or not self._acquired
                or (best is not None and best[2] < c.confident_zncc
                    and self._since_search >= c.doubt_every)):
            self._since_search = 0
            gray = frame.gray()
            for Hd in self.search(gray):
                attempt(Hd)
            if best is None or best[2] < c.confident_zncc:
                Hr = self.redetect(gray)
                if Hr is not None:
                    attempt(Hr)
        if best is None:
            self._lost_frames += 1
            self.H_prev = None
            self._pose_RT = None
            self._last_corr = None
            if self._lost_frames > 1:
                self.H = None  # search from scratch (re-detection) from now on
            return Track.lost(frame.stamp_ns, reason, (time.perf_counter() - t0) * 1e3)
        H, quality, score, pose_rt = best
        self._pose_RT = pose_rt
        if not self._acquired or self._lost_frames:
            self.H_prev = None  # no velocity across a jump
            self._last_corr = None
        else:
            self.H_prev = self.H
            self._last_corr = corr
        self._last_score = score
        self._acquired = True
        self._lost_frames = 0
        self.H = H
        return self._track(frame, H, quality, its_total, t0)

    def _track(self, frame: Frame, H: FloatArray, quality: float, its: int, t0: float) -> Track:
        intr = frame.intrinsics
        corners = apply_h(H, self.template.corners)
        _, cu, cv_ = polygon_stats(corners)
        dec = self._decomposers(intr)
        rect = rectify(dec, H, self.cfg.alpha_method)
        pose = rect.pose.matrix() if rect.pose is not None else None
        alpha_rect = rect.alpha_rectified
        if self.cfg.method == "se3" and self._pose_RT is not None:
            R, T = self._pose_RT
            c0 = dec.z0 * dec._c0_ray
            p = PlanePose(R, T / dec.z0, E3, R, R @ c0 + T, dec.z0)
            pose = p.matrix()
            if self.cfg.alpha_method == "translation" and p.t_ct[2] > 0:
                alpha_rect = float((dec.z0 / p.t_ct[2]) ** 2)
        return Track(ok=True, stamp_ns=frame.stamp_ns, centroid=(cu - intr.cx, cv_ - intr.cy),
                     alpha_raw=rect.alpha_raw, alpha_rectified=alpha_rect, area_px=rect.area,
                     H=H, corners=corners, pose=pose, quality=float(min(1.0, quality)),
                     iterations=its, time_ms=(time.perf_counter() - t0) * 1e3)


def _ones(shape: tuple[int, ...]) -> NDArray[Any]:
    return np.full(shape[:2], 255, np.uint8)


def _convex(q: FloatArray) -> bool:
    """A warped rectangle stays a convex quadrilateral with the same orientation."""
    pts = q.tolist()
    signs = []
    for k in range(4):
        (x0, y0), (x1, y1), (x2, y2) = pts[k], pts[(k + 1) % 4], pts[(k + 2) % 4]
        signs.append((x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1))
    return all(c > 0 for c in signs) or all(c < 0 for c in signs)


def _hull_inside(P: FloatArray, hull: tuple[float, float, float, float], x0: float, y0: float,
                 x1: float, y1: float) -> bool:
    """Whether ``P`` maps the box ``hull`` (xmin, xmax, ymin, ymax) with ``w > 0`` strictly
    inside ``[x0, x1) x [y0, y1)``: then so does every point inside it (scalar arithmetic: a
    numpy call per corner would cost more than the test saves)."""
    (a, b, c), (d, e, f), (g, h, i) = P.tolist()
    xa, xb, ya, yb = hull
    for x, y in ((xa, ya), (xb, ya), (xb, yb), (xa, yb)):
        w = g * x + h * y + i
        if w <= 0:
            return False
        u = (a * x + b * y + c) / w
        v = (d * x + e * y + f) / w
        if not (x0 <= u < x1 and y0 <= v < y1):
            return False
    return True

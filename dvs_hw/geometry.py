"""Plane geometry: homographies of a planar target, areas, and the Jacobian determinant.

The target's plane frame: origin at the target's centre, x along the template's image right,
y along image down, z along the normal away from the camera; so the template view (head-on at
distance ``z0``) has pose ``R = I, t = (0, 0, z0)``. A plane point (X, Y, 0) images through the
homography ``K [r1 r2 t]`` (paper eq. 22).
"""

from __future__ import annotations

import math

import numpy as np

from .types import FloatArray, GroundTruth, Intrinsics


def plane_homography(K: FloatArray, R: FloatArray, t: FloatArray) -> FloatArray:
    """Homography from plane metric coordinates (X, Y, 1) to image pixels."""
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def apply_h(H: FloatArray, pts: FloatArray) -> FloatArray:
    """Map Nx2 points through a 3x3 homography."""
    p = np.asarray(pts, float).reshape(-1, 2)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


def polygon_area(pts: FloatArray) -> float:
    """Signed-free area of a simple polygon (shoelace)."""
    p = np.asarray(pts, float).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_centroid(pts: FloatArray) -> tuple[float, float]:
    """Area centroid of a simple polygon: what image moments of its filled region give."""
    p = np.asarray(pts, float).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-12:
        return float(x.mean()), float(y.mean())
    return float(((x + xn) * cross).sum() / (6 * a)), float(((y + yn) * cross).sum() / (6 * a))


def jacobian_det(H: FloatArray, pts: FloatArray) -> FloatArray:
    """``det(DP)`` of the warp ``P = H`` at Nx2 points: ``det(H) / w^3`` (paper eq. 23)."""
    p = np.asarray(pts, float).reshape(-1, 2)
    w = p @ H[2, :2] + H[2, 2]
    return float(np.linalg.det(H)) / w**3


def warped_area(H: FloatArray, corners: FloatArray) -> float:
    """Area of a quadrilateral's image under ``H``: the integral of ``det(DH)`` over it.

    A homography maps straight edges to straight edges, so the change-of-variables integral
    over a polygon equals the area of the mapped polygon, exactly."""
    return polygon_area(apply_h(H, corners))


def rectified_alpha_from_pose(R: FloatArray, t: FloatArray, z0: float, K: FloatArray,
                              template_corners: FloatArray, measured_area: float,
                              method: str = "translation") -> float:
    """Area ratio with the target's rotation removed (paper eq. 26 / 27).

    ``R, t``: target pose in the current camera frame (plane frame as in this module's doc),
    ``t`` in the same units as ``z0``. ``template_corners``: the target's corners in the
    template image. ``method="translation"`` (eq. 27) applies only the translation: its warp
    from the template view scales by ``z0/t_z`` everywhere, so alpha = ``(z0/t_z)^2``.
    ``method="rotation"`` (eq. 26) divides the measured area by the area the template would
    cover after the rotation alone (at the template distance).
    """
    if method == "translation":
        return float((z0 / t[2]) ** 2)
    if method != "rotation":
        raise ValueError(f"method must be 'translation' or 'rotation', got {method!r}")
    # template pixels -> plane metric coords at z0: X = z0 * K^-1 [u v 1]
    H_t0 = plane_homography(K, np.eye(3), np.array([0.0, 0.0, z0]))
    H_r = plane_homography(K, R, np.array([0.0, 0.0, z0])) @ np.linalg.inv(H_t0)
    return float(measured_area / warped_area(H_r, template_corners))


class PlanarTarget:
    """A ``size = (w, h)`` m planar target seen by a pinhole camera with intrinsics ``intr``,
    its template view head-on at ``z0``: the ground truth every simulated rig reports.

    ``plane_corners`` (TL, TR, BR, BL in the plane frame, m), ``H_template`` (plane -> template
    image), ``template_corners`` (px) and ``A0`` (template area, px^2).
    """

    def __init__(self, intr: Intrinsics, size: tuple[float, float], z0: float) -> None:
        self.intr, self.K, self.z0 = intr, intr.K, z0
        w, h = size
        self.plane_corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2],
                                       [-w / 2, h / 2]])
        self.H_template = plane_homography(self.K, np.eye(3), np.array([0.0, 0.0, z0]))
        self.template_corners = apply_h(self.H_template, self.plane_corners)
        self.A0 = polygon_area(self.template_corners)
        self._H_template_inv = np.linalg.inv(self.H_template)

    def truth(self, R_ct: FloatArray, t_ct: FloatArray) -> GroundTruth:
        """Ground truth for the target at pose (R_ct, t_ct) in the camera frame."""
        H_img = plane_homography(self.K, R_ct, t_ct)
        corners_cam = self.plane_corners @ R_ct[:, :2].T + t_ct
        in_front = bool(np.all(corners_cam[:, 2] > 1e-3))
        if in_front:
            corners = apply_h(H_img, self.plane_corners)
            cu, cv = polygon_centroid(corners)
            area = polygon_area(corners)
        else:
            corners = np.full((4, 2), np.nan)
            cu, cv, area = math.nan, math.nan, 0.0
        visible = in_front and 0 <= cu < self.intr.width and 0 <= cv < self.intr.height
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_ct, t_ct
        return GroundTruth(
            centroid=(cu - self.intr.cx, cv - self.intr.cy), depth=float(t_ct[2]),
            alpha=float((self.z0 / t_ct[2]) ** 2) if t_ct[2] > 0 else math.nan,
            alpha_raw=area / self.A0, corners=corners, H=H_img @ self._H_template_inv,
            target_pose_cam=T, visible=visible)

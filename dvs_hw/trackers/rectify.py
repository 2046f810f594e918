"""Pose from the template-to-current homography, and the rectified area ratio (paper section IV).

The template is the target seen head-on at distance ``z0`` (paper: ``R0 = I``, ``d0 = (0, 0,
z0)``). A homography ``H`` from template pixels to current pixels is, with the intrinsics,
``K1^-1 H K0 ~ R + t n^T`` (``t = T/d``; plane ``n^T X = d`` in the template camera).
``cv2.decomposeHomographyMat`` gives up to four ``(R, t, n)``; the physically valid one has the
target in front of both cameras (so the normal points away from the template camera, toward the
plane) and stays continuous with the previous frame's normal. A fixed template's normal does not
change from frame to frame, so continuity is a strong prior. When ``t`` is near zero the normal is
unobservable; the prior (head-on: ``n = e3``) is kept then.

The pose of the target in the current camera (``g_{P0}^{C1}`` of the paper) is
``R_ct = R R_t0``, ``t_ct = R c0 + d t`` with ``c0`` the target centre in the template camera at
depth ``z0``. Then eq. 27: ``alpha = int_S0 det(DP_T) / |S0| = (z0 / t_ct_z)^2``, and eq. 26:
``alpha = |S| / int_S0 det(DP_R)`` with ``P_R`` the template rotated by ``R_ct`` in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry import apply_h, polygon_area
from ..types import FloatArray

E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class PlanePose:
    """One decomposition: ``R, t, n`` of ``K1^-1 H K0 = R + t n^T`` (``t = T/d``) and the pose
    of the target in the current camera (``R_ct``, ``t_ct`` in the units of ``z0``)."""

    R: FloatArray
    t: FloatArray
    n: FloatArray
    R_ct: FloatArray
    t_ct: FloatArray
    d: float

    def matrix(self) -> FloatArray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_ct, self.t_ct
        return T


def normalised(H: FloatArray) -> FloatArray:
    """``H`` scaled so that ``H[2, 2] = 1`` (OpenCV's ECC and most callers assume it)."""
    return np.asarray(H, float) / H[2, 2]


def quad_centre(corners: FloatArray) -> FloatArray:
    """Image of the target's centre: the intersection of the quadrilateral's diagonals (a
    homography keeps incidence, so this is exact under perspective)."""
    c = np.asarray(corners, float).reshape(4, 2)
    p = np.cross(np.append(c[0], 1.0), np.append(c[2], 1.0))
    q = np.cross(np.append(c[1], 1.0), np.append(c[3], 1.0))
    x = np.cross(p, q)
    if abs(x[2]) < 1e-12:
        return np.asarray(c.mean(axis=0), float)
    return np.asarray(x[:2] / x[2], float)


def _plane_frame(n: FloatArray) -> FloatArray:
    """Target axes in the template camera: z along ``n``, x along image right projected."""
    z = n / np.linalg.norm(n)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass
class HomographyDecomposer:
    """Chooses the valid, continuous decomposition frame after frame (holds the last normal).

    ``K0``: template intrinsics; ``K1``: current camera; ``template_corners``: the target's four
    corners in the template image; ``z0``: the template distance. ``min_translation``: below
    this ``|t|`` (relative to ``d``) the normal is not observable and the previous one is kept.
    """

    K0: FloatArray
    K1: FloatArray
    template_corners: FloatArray
    z0: float
    min_translation: float = 0.02
    n_prev: FloatArray = field(default_factory=lambda: E3.copy())

    def __post_init__(self) -> None:
        self.template_corners = np.asarray(self.template_corners, float).reshape(4, 2)
        self._K0inv = np.linalg.inv(self.K0)
        self._rays = np.column_stack([self.template_corners, np.ones(4)]) @ self._K0inv.T
        m_c = self._K0inv @ np.append(quad_centre(self.template_corners), 1.0)
        self._c0_ray = m_c / m_c[2]
        self.A0 = polygon_area(self.template_corners)

    def reset(self) -> None:
        self.n_prev = E3.copy()

    def candidates(self, H: FloatArray) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """All of OpenCV's solutions that put the plane in front of both cameras."""
        A = np.linalg.inv(self.K1) @ np.asarray(H, float) @ self.K0
        _, Rs, ts, ns = cv2.decomposeHomographyMat(A, np.eye(3))
        out = []
        for R, t, n in zip(Rs, ts, ns, strict=True):
            n = n.ravel()
            t = t.ravel()
            if np.linalg.norm(n) < 0.5:  # a pure rotation: OpenCV leaves n = 0
                continue
            if n @ E3 < 0:  # OpenCV may return (-t, -n); flip to the plane-in-front sign
                n, t = -n, -t
            depth0 = self._rays @ n  # n^T m > 0: corners in front of the template camera
            if np.any(depth0 <= 1e-9):
                continue
            X1 = (self._rays / depth0[:, None]) @ R.T + t  # current points / d
            if np.any(X1[:, 2] <= 1e-9):
                continue
            out.append((np.asarray(R, float), np.asarray(t, float), np.asarray(n, float)))
        return out

    def decompose(self, H: FloatArray, update: bool = True) -> PlanePose | None:
        """The valid solution nearest the previous normal; None when none is valid."""
        cands = self.candidates(H)
        if cands:
            R, t, n = max(cands, key=lambda c: float(c[2] @ self.n_prev))
        if not cands or np.linalg.norm(t) < self.min_translation:
            # normal unobservable (near pure rotation): keep the prior, refit R, t for it
            n = self.n_prev.copy()
            A = np.linalg.inv(self.K1) @ np.asarray(H, float) @ self.K0
            R, t = _fit_rt_given_n(A, n)
            X1 = (self._rays / (self._rays @ n)[:, None]) @ R.T + t
            if np.any(X1[:, 2] <= 1e-9):
                return None
        elif update:
            self.n_prev = n.copy()
        c0 = self.z0 * self._c0_ray
        d = float(n @ c0)
        R_t0 = _plane_frame(n)
        R_ct = R @ R_t0
        t_ct = R @ c0 + d * t
        return PlanePose(R, t, n, R_ct, t_ct, d)


def _fit_rt_given_n(A: FloatArray, n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A ~ s (R + t n^T)`` with ``n`` known: the part of ``A`` orthogonal to ``n`` is ``s R``
    there; project onto a rotation (SVD), then ``t`` from the rest."""
    B = _plane_frame(n)  # columns b1, b2 orthogonal to n, b3 = n
    a1, a2 = A @ B[:, 0], A @ B[:, 1]
    s = 0.5 * (np.linalg.norm(a1) + np.linalg.norm(a2))
    M = np.column_stack([a1 / s, a2 / s, np.cross(a1 / s, a2 / s)])
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt  # R @ [b1 b2 b3]
    R = Q @ B.T
    t = A @ n / s - R @ n
    if np.linalg.det(A) < 0:
        t = -t
    return R, t


def rotation_homography(K0: FloatArray, K1: FloatArray, template_corners: FloatArray,
                        z0: float, R_ct: FloatArray, t_ct: FloatArray | None = None
                        ) -> FloatArray:
    """``P_R``: template pixels to the image of the target turned by ``R_ct`` at the template
    depth ``z0``. With ``t_ct`` the centre goes on the current line of sight (``t_ct z0/t_z``):
    the rotated view then differs from the current one by a scaling about the camera centre
    alone, so eq. 26 gives ``(z0/t_z)^2`` exactly even off the optical axis; without it the
    centre stays where the template had it (the paper's literal reading, which is off by the
    change of viewing angle for an off-axis target)."""
    K0inv = np.linalg.inv(K0)
    m_c = K0inv @ np.append(quad_centre(template_corners), 1.0)
    c0 = z0 * m_c / m_c[2]
    c_r = c0 if t_ct is None or t_ct[2] <= 0 else np.asarray(t_ct, float) * (z0 / t_ct[2])
    # template: plane (X, Y) -> K0 [e1 e2 c0]; rotated: K1 [R e1, R e2, c_r]
    H_t0 = K0 @ np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], c0])
    H_r = K1 @ np.column_stack([R_ct[:, 0], R_ct[:, 1], c_r])
    return np.asarray(H_r @ np.linalg.inv(H_t0), float)


def alpha_translation(pose: PlanePose, z0: float) -> float:
    """Eq. 27: the translation-only warp scales the head-on template by ``z0/t_z``."""
    if pose.t_ct[2] <= 0:
        return float("nan")
    return float((z0 / pose.t_ct[2]) ** 2)


def alpha_rotation(pose: PlanePose, K0: FloatArray, K1: FloatArray,
                   template_corners: FloatArray, z0: float, measured_area: float) -> float:
    """Eq. 26: the measured area over the area of the template turned by ``R_ct`` in place
    (the integral of ``det(DP_R)`` over a polygon is the mapped polygon's area, exactly)."""
    H_r = rotation_homography(K0, K1, template_corners, z0, pose.R_ct, pose.t_ct)
    a = polygon_area(apply_h(H_r, template_corners))
    if a <= 0:
        return float("nan")
    return float(measured_area / a)


@dataclass
class RectifiedAlpha:
    """What a tracker reports from a warp: raw and rectified ratios and the pose."""

    alpha_raw: float
    alpha_rectified: float | None
    alpha_translation: float
    alpha_rotation: float
    pose: PlanePose | None
    area: float


def rectify(decomposer: HomographyDecomposer, H: FloatArray, method: str = "translation",
            measured_area: float | None = None) -> RectifiedAlpha:
    """Both rectified ratios from ``H`` (eq. 26 uses ``measured_area``, e.g. a segmented
    area, else the area of the warped template); ``method`` picks the one reported."""
    if method not in ("translation", "rotation"):
        raise ValueError(f"method must be 'translation' or 'rotation', got {method!r}")
    corners = apply_h(H, decomposer.template_corners)
    area = polygon_area(corners) if measured_area is None else float(measured_area)
    a_raw = area / decomposer.A0
    pose = decomposer.decompose(H)
    if pose is None:
        return RectifiedAlpha(a_raw, None, float("nan"), float("nan"), None, area)
    a_t = alpha_translation(pose, decomposer.z0)
    a_r = alpha_rotation(pose, decomposer.K0, decomposer.K1, decomposer.template_corners,
                         decomposer.z0, area)
    chosen = a_t if method == "translation" else a_r
    return RectifiedAlpha(a_raw, chosen if np.isfinite(chosen) else None, a_t, a_r, pose, area)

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

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry import apply_h, polygon_area
from ..types import FloatArray, Intrinsics, TemplateView

E3 = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)


def polygon_stats(pts: FloatArray) -> tuple[float, float, float]:
    """(area, centroid u, centroid v) of a simple polygon (Nx2), in plain floats: the same as
    ``geometry.polygon_area``/``polygon_centroid``, at a tenth of the cost on four points."""
    p = np.asarray(pts, float).reshape(-1, 2).tolist()
    n = len(p)
    a = cx = cy = 0.0
    for k in range(n):
        (x0, y0), (x1, y1) = p[k], p[(k + 1) % n]
        c = x0 * y1 - x1 * y0
        a += c
        cx += (x0 + x1) * c
        cy += (y0 + y1) * c
    if abs(a) < 1e-12:
        return 0.0, sum(q[0] for q in p) / n, sum(q[1] for q in p) / n
    return 0.5 * abs(a), cx / (3.0 * a), cy / (3.0 * a)


def quad_area(H: FloatArray, corners_h: FloatArray) -> float:
    """Area of the image under ``H`` of a polygon given as 3xN homogeneous columns (the
    shoelace in plain floats: this runs every frame, and numpy calls on 4 points cost more
    than the arithmetic)."""
    q = (H @ corners_h).tolist()
    xs = [a / c for a, c in zip(q[0], q[2], strict=True)]
    ys = [b / c for b, c in zip(q[1], q[2], strict=True)]
    n = len(xs)
    return 0.5 * abs(sum(xs[k] * ys[(k + 1) % n] - xs[(k + 1) % n] * ys[k] for k in range(n)))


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
    p = _cross(np.append(c[0], 1.0), np.append(c[2], 1.0))
    q = _cross(np.append(c[1], 1.0), np.append(c[3], 1.0))
    x = _cross(p, q)
    if abs(x[2]) < 1e-12:
        return np.asarray(c.mean(axis=0), float)
    return np.asarray(x[:2] / x[2], float)


def _plane_frame(n: FloatArray) -> FloatArray:
    """Target axes in the template camera: z along ``n``, x along image right projected."""
    n0, n1, n2 = (float(v) for v in n)
    r = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    z0, z1, z2 = n0 / r, n1 / r, n2 / r
    x0, x1, x2 = 1.0 - z0 * z0, -z0 * z1, -z0 * z2
    r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / r, x1 / r, x2 / r
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


@dataclass
class HomographyDecomposer:
    """Chooses the valid, continuous decomposition frame after frame (holds the last normal).

    ``K0``: template intrinsics; ``K1``: current camera; ``template_corners``: the target's four
    corners in the template image; ``z0``: the template distance.

    OpenCV's decomposition gives up to two valid ``(R, t, n)``; which one is the target:
    ``normal="head_on"`` (default): the template is the target seen head-on (the paper's
    ``R0 = I``; :class:`TemplateView`'s contract), so the true normal in the template camera is
    ``e3``: the valid solution nearest ``e3``, every frame. ``normal="estimate"`` (a template
    not quite head-on): the one nearest the previous frame's normal. Continuity alone can be
    tipped into the wrong branch by a noisy warp and then stays there (seen: a segmentation
    track of a 60 px target, rectified alpha 2.6x the truth for 20 frames); the head-on prior
    cannot. The chosen solution reproduces ``H`` exactly, so eq. 26 (measured area over the
    rotated template) and eq. 27 agree; fixing ``n = e3`` and fitting ``R, t`` instead would
    not (eq. 26 off by 10-15% on a noisy 25 px target). Below ``min_translation`` (``|t|``
    relative to ``d``) the normal is not observable: the prior is kept and ``R, t`` refitted.
    """

    K0: FloatArray
    K1: FloatArray
    template_corners: FloatArray
    z0: float
    min_translation: float = 0.02
    n_prev: FloatArray = field(default_factory=lambda: E3.copy())
    normal: str = "head_on"

    def __post_init__(self) -> None:
        self.template_corners = np.asarray(self.template_corners, float).reshape(4, 2)
        self._K0inv = np.linalg.inv(self.K0)
        self._K1inv = np.linalg.inv(self.K1)
        self._corners_h = np.vstack([self.template_corners.T, np.ones(4)])
        self._rays = self._corners_h.T @ self._K0inv.T
        m_c = self._K0inv @ np.append(quad_centre(self.template_corners), 1.0)
        self._c0_ray = m_c / m_c[2]
        self.A0 = polygon_area(self.template_corners)
        c0 = self.z0 * self._c0_ray
        self._Ht0_inv = np.linalg.inv(self.K0 @ np.column_stack([[1.0, 0.0, 0.0],
                                                                  [0.0, 1.0, 0.0], c0]))

    def rotated_area(self, R_ct: FloatArray, t_ct: FloatArray | None = None) -> float:
        """Area of the template turned by ``R_ct`` at depth ``z0`` (eq. 26's denominator, the
        integral of ``det(DP_R)`` over the template); see :func:`rotation_homography`."""
        c0 = self.z0 * self._c0_ray
        c_r = c0 if t_ct is None or t_ct[2] <= 0 else np.asarray(t_ct, float) * (
            self.z0 / t_ct[2])
        M = np.empty((3, 3))
        M[:, 0], M[:, 1], M[:, 2] = R_ct[:, 0], R_ct[:, 1], c_r
        return quad_area(self.K1 @ M @ self._Ht0_inv, self._corners_h)

    def reset(self) -> None:
        self.n_prev = E3.copy()

    def candidates(self, H: FloatArray) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """All of OpenCV's solutions that put the plane in front of both cameras."""
        A = self._K1inv @ np.asarray(H, float) @ self.K0
        _, Rs, ts, ns = cv2.decomposeHomographyMat(A, _I3)
        out = []
        for R, t, n in zip(Rs, ts, ns, strict=True):
            n = n.ravel()
            t = t.ravel()
            if np.linalg.norm(n) < 0.5:  # a pure rotation: OpenCV leaves n = 0
                continue
            if n[2] < 0:  # OpenCV may return (-t, -n); flip to the plane-in-front sign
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
        """The pose for ``H`` (see the class doc); None when the plane would lie behind a
        camera."""
        if self.normal not in ("head_on", "estimate"):
            raise ValueError(f"normal must be 'head_on' or 'estimate', got {self.normal!r}")
        ref = E3 if self.normal == "head_on" else self.n_prev
        cands = self.candidates(H)
        if cands:
            R, t, n = max(cands, key=lambda c: float(c[2] @ ref))
        if not cands or np.linalg.norm(t) < self.min_translation:
            # normal unobservable (near pure rotation): keep the prior, refit R, t for it
            n = ref.copy()
            A = self._K1inv @ np.asarray(H, float) @ self.K0
            R, t = _fit_rt_given_n(A, n)
            X1 = (self._rays / (self._rays @ n)[:, None]) @ R.T + t
            if np.any(X1[:, 2] <= 1e-9):
                return None
        elif update and self.normal == "estimate":
            self.n_prev = n.copy()
        return self._pose(R, t, n)

    def _pose(self, R: FloatArray, t: FloatArray, n: FloatArray) -> PlanePose:
        c0 = self.z0 * self._c0_ray
        d = float(n @ c0)
        R_t0 = _plane_frame(n)
        R_ct = R @ R_t0
        t_ct = R @ c0 + d * t
        return PlanePose(R, t, n, R_ct, t_ct, d)


def _fit_rt_given_n(A: FloatArray, n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A ~ s (R + t n^T)`` with ``n`` known: the part of ``A`` orthogonal to ``n`` is ``s R``
    there; project onto a rotation (SVD), then ``t`` from the rest. The sign of ``s`` is the
    one that puts the plane's foot point (along ``n``) in front of the current camera."""
    if float((A @ n)[2]) < 0:
        A = -A
    B = _plane_frame(n)  # columns b1, b2 orthogonal to n, b3 = n
    a1, a2 = A @ B[:, 0], A @ B[:, 1]
    # the scale: ``R + t n^T`` has middle singular value 1 exactly, whatever R, t (Malis &
    # Vargas); the columns' norms would carry the noise of the perspective terms into it
    s = float(np.linalg.svd(A, compute_uv=False)[1])
    a1, a2 = a1 / s, a2 / s
    M = np.column_stack([a1, a2, _cross(a1, a2)])
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt  # R @ [b1 b2 b3]
    R = Q @ B.T
    t = A @ n / s - R @ n
    return R, t


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` for two 3-vectors, without its axis handling (ten times faster)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def rotation_homography(K0: FloatArray, K1: FloatArray, template_corners: FloatArray,
                        z0: float, R_ct: FloatArray, t_ct: FloatArray | None = None
                        ) -> FloatArray:
    """``P_R``: template pixels to the image of the target turned by ``R_ct`` at the template
    depth ``z0``. With ``t_ct`` the centre goes on the current line of sight (``t_ct z0/t_z``):
    the rotated view then sees the target from the current direction, and eq. 26 gives
    ``(z0/t_z)^2`` up to how perspective foreshortens the target's extent at the two depths
    (1.3% at 60 deg yaw and 2 m with z0 = 3 m; nothing head-on); without it the centre stays
    where the template had it (the paper's literal reading, which is further off by the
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


class Decomposers:
    """One :class:`HomographyDecomposer` per camera intrinsics for one template (a camera may
    change resolution mid-run; each keeps its own continuity)."""

    def __init__(self, template: TemplateView) -> None:
        self.template = template
        self._by_intr: dict[Intrinsics, HomographyDecomposer] = {}

    def __call__(self, intr: Intrinsics) -> HomographyDecomposer:
        d = self._by_intr.get(intr)
        if d is None:
            t = self.template
            d = HomographyDecomposer(t.intrinsics.K, intr.K, t.corners, t.z0)
            self._by_intr[intr] = d
        return d

    def reset(self) -> None:
        for d in self._by_intr.values():
            d.reset()


def rectify(decomposer: HomographyDecomposer, H: FloatArray, method: str = "translation",
            measured_area: float | None = None) -> RectifiedAlpha:
    """Both rectified ratios from ``H`` (eq. 26 uses ``measured_area``, e.g. a segmented
    area, else the area of the warped template); ``method`` picks the one reported."""
    if method not in ("translation", "rotation"):
        raise ValueError(f"method must be 'translation' or 'rotation', got {method!r}")
    area = quad_area(H, decomposer._corners_h) if measured_area is None else float(
        measured_area)
    a_raw = area / decomposer.A0
    pose = decomposer.decompose(H)
    if pose is None:
        return RectifiedAlpha(a_raw, None, float("nan"), float("nan"), None, area)
    a_t = alpha_translation(pose, decomposer.z0)
    a_rot_den = decomposer.rotated_area(pose.R_ct, pose.t_ct)
    a_r = float(area / a_rot_den) if a_rot_den > 0 else float("nan")
    chosen = a_t if method == "translation" else a_r
    return RectifiedAlpha(a_raw, chosen if np.isfinite(chosen) else None, a_t, a_r, pose, area)

"""Data types that cross the interfaces.

Conventions (DESIGN.md section 2): camera frame is OpenCV's (x right, y down, z forward); SI
units; angles in rad, rates in rad/s; times in s from a monotonic clock; stamps in integer ns.
Image coordinates in a :class:`Track` are relative to the principal point: ``x_c = u - c_x``,
``y_c = v - c_y`` (pixels).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
# uint8 by convention (HxWx3 BGR or HxW); typed loosely because OpenCV's stubs carry no dtype
Image = NDArray[Any]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, OpenCV convention; no distortion (undistort upstream)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view."""
        if not 0.0 < fov_x_deg < 180.0:
            raise ValueError(f"fov_x_deg must lie in (0, 180), got {fov_x_deg}")
        f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2.0)
        return cls(width, height, float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> FloatArray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def f(self) -> float:
        """Mean focal length (pixels), for the isotropic formulas."""
        return 0.5 * (self.fx + self.fy)

    def scaled(self, sx: float, sy: float | None = None) -> Intrinsics:
        """Intrinsics of the same camera resampled by ``sx`` (and ``sy``)."""
        sy = sx if sy is None else sy
        return Intrinsics(
            round(self.width * sx), round(self.height * sy),
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
        )

    def to_dict(self) -> dict[str, float]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


@dataclass
class Frame:
    """One image as captured.

    ``image`` is HxWx3 uint8 BGR or HxW uint8; ``stamp_ns`` is the capture time on the loop's
    clock (simulated time in a lockstep simulation); ``seq`` counts frames from the source, gaps
    mean drops. ``truth`` carries ground truth where the backend knows it (simulators).
    """

    image: Image
    stamp_ns: int
    seq: int
    intrinsics: Intrinsics
    truth: GroundTruth | None = None

    def gray(self) -> Image:
        import cv2

        if self.image.ndim == 2:
            return self.image
        return cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY)


@dataclass
class GroundTruth:
    """What a simulator knows about the target at a frame's capture time.

    ``centroid`` is the area centroid of the target's image (x_c, y_c relative to the principal
    point, px), ``depth`` the target centre's z in the camera frame (m), ``alpha`` the true area
    ratio ``z0^2/z^2``, ``alpha_raw`` the ratio of the projected area to the template area,
    ``corners`` the 4x2 image corners (u, v; TL, TR, BR, BL), ``H`` the template-to-image
    homography, ``target_pose_cam`` the 4x4 target pose in the camera frame.
    """

    centroid: tuple[float, float]
    depth: float
    alpha: float
    alpha_raw: float
    corners: FloatArray
    H: FloatArray
    target_pose_cam: FloatArray
    visible: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "centroid": list(self.centroid), "depth": self.depth, "alpha": self.alpha,
            "alpha_raw": self.alpha_raw, "corners": self.corners.tolist(), "visible": self.visible,
            "target_pose_cam": self.target_pose_cam.tolist(), "H": self.H.tolist(),
        }


@dataclass
class TemplateView:
    """The template: the target seen head-on at distance ``z0`` (m; nominal if unknown).

    ``corners`` are the target's four image corners (u, v; TL, TR, BR, BL) in ``image``; ``mask``
    (optional) marks the target's pixels where the target is not the whole quadrilateral.
    """

    image: Image
    corners: FloatArray
    intrinsics: Intrinsics
    z0: float = 1.0
    mask: Image | None = None

    def __post_init__(self) -> None:
        self.corners = np.asarray(self.corners, dtype=np.float64).reshape(4, 2)

    def region_mask(self) -> Image:
        """The target's pixels (255) in the template image."""
        import cv2

        if self.mask is not None:
            return self.mask
        m = np.zeros(self.image.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, np.round(self.corners * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        return m


@dataclass
class Track:
    """A tracker's estimate for one frame.

    ``centroid`` is (x_c, y_c) relative to the principal point (px). ``alpha_raw`` is measured
    area / template area; ``alpha_rectified`` the area ratio with the target's rotation removed
    (DESIGN.md section 3), None when the tracker has no warp. ``H`` maps template pixels to
    current pixels. ``pose`` is the 4x4 target pose in the camera frame, scaled so that the
    template distance is ``z0`` (None without one). ``quality`` lies in [0, 1].
    """

    ok: bool
    stamp_ns: int
    centroid: tuple[float, float] = (0.0, 0.0)
    alpha_raw: float = float("nan")
    alpha_rectified: float | None = None
    area_px: float = 0.0
    H: FloatArray | None = None
    corners: FloatArray | None = None
    pose: FloatArray | None = None
    quality: float = 0.0
    iterations: int = 0
    time_ms: float = 0.0
    reason: str = ""

    @classmethod
    def lost(cls, stamp_ns: int, reason: str, time_ms: float = 0.0) -> Track:
        return cls(ok=False, stamp_ns=stamp_ns, reason=reason, time_ms=time_ms)

    def alpha(self, source: str = "rectified") -> float:
        """The area ratio to schedule the gain on: rectified where available, else raw."""
        if source == "rectified" and self.alpha_rectified is not None:
            return self.alpha_rectified
        return self.alpha_raw

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "ok": self.ok, "stamp_ns": self.stamp_ns, "x_c": self.centroid[0],
            "y_c": self.centroid[1], "alpha_raw": _finite(self.alpha_raw),
            "alpha_rectified": _finite(self.alpha_rectified), "area_px": self.area_px,
            "quality": self.quality, "iterations": self.iterations, "time_ms": self.time_ms,
            "reason": self.reason,
        }
        if self.H is not None:
            d["H"] = np.asarray(self.H).ravel().tolist()
        if self.corners is not None:
            d["corners"] = np.asarray(self.corners).ravel().tolist()
        return d


@dataclass(frozen=True)
class CameraRates:
    """Desired camera-frame rotation rates (rad/s): ``omega_1`` about camera x (tilt, positive
    swings the optical axis up), ``omega_2`` about camera y (pan, positive swings it right)."""

    omega_1: float
    omega_2: float
    gain: float = 0.0
    alpha: float = 1.0


@dataclass(frozen=True)
class JointRates:
    """Joint-space rate command (rad/s) in the mechanism's own joint signs."""

    pan: float
    tilt: float

    @classmethod
    def zero(cls) -> JointRates:
        return cls(0.0, 0.0)

    def as_array(self) -> FloatArray:
        return np.array([self.pan, self.tilt])

    @classmethod
    def from_array(cls, a: FloatArray) -> JointRates:
        return cls(float(a[0]), float(a[1]))

    def is_zero(self) -> bool:
        return self.pan == 0.0 and self.tilt == 0.0


@dataclass(frozen=True)
class JointState:
    """Measured joint positions (rad) and velocities (rad/s) at ``stamp_ns``."""

    pan: float
    tilt: float
    pan_rate: float = 0.0
    tilt_rate: float = 0.0
    stamp_ns: int = 0

    def position(self) -> FloatArray:
        return np.array([self.pan, self.tilt])


@dataclass(frozen=True)
class JointLimits:
    """Soft position limits (rad) and rate limits (rad/s) of a pan-tilt unit."""

    pan_min: float = -np.pi
    pan_max: float = np.pi
    tilt_min: float = -np.pi / 2
    tilt_max: float = np.pi / 2
    pan_rate_max: float = 2.0
    tilt_rate_max: float = 2.0

    def lower(self) -> FloatArray:
        return np.array([self.pan_min, self.tilt_min])

    def upper(self) -> FloatArray:
        return np.array([self.pan_max, self.tilt_max])

    def rate_max(self) -> FloatArray:
        return np.array([self.pan_rate_max, self.tilt_rate_max])

    def intersect(self, other: JointLimits) -> JointLimits:
        """The tighter of two sets of limits (config soft limits within device limits)."""
        return JointLimits(
            max(self.pan_min, other.pan_min), min(self.pan_max, other.pan_max),
            max(self.tilt_min, other.tilt_min), min(self.tilt_max, other.tilt_max),
            min(self.pan_rate_max, other.pan_rate_max),
            min(self.tilt_rate_max, other.tilt_rate_max),
        )


@dataclass
class Event:
    """Something the loop or safety layer did that a reviewer of the record must see."""

    kind: str
    stamp_ns: int
    message: str
    data: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "stamp_ns": self.stamp_ns, "message": self.message,
                "data": self.data}


def _finite(x: float | None) -> float | None:
    if x is None or not np.isfinite(x):
        return None
    return float(x)

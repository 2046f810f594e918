"""Planar scene backend: a textured plane under a pinhole camera on a kinematic pan-tilt.

The image of a textured plane under a pinhole camera is exactly a homography warp of its
texture, so this renderer is exact up to resampling and gives ground truth (pose, H, centroid,
area) at no cost. The pan-tilt integrates commanded joint rates with a first-order lag, an
acceleration bound and hard joint limits. It is the fast backend for unit and closed-loop tests.
"""

from __future__ import annotations

import threading
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from ..context import BuildContext
from ..geometry import plane_homography, polygon_area
from ..interfaces import DeviceError
from ..kinematics import KinematicsConfig, PanTiltKinematics
from ..simrig import JointRange, SimActuator, SimCamera, SimRig, SimRigConfig
from ..trajectory import R_FACING as _R_FACING
from ..types import (
    FloatArray,
    Frame,
    GroundTruth,
    Image,
    JointRates,
    JointState,
    TemplateView,
)
from .textures import background_texture, load_texture


class JointModel(JointRange):
    accel_max: float = Field(30.0, gt=0, description="rad/s^2, each joint")
    lag_s: float = Field(0.02, ge=0, description="first-order velocity lag time constant (s)")


class PlanarConfig(SimRigConfig):
    plugin: Literal["planar"] = "planar"
    joints: JointModel = Field(default_factory=JointModel)
    kinematics: KinematicsConfig = Field(
        default_factory=KinematicsConfig, description="the simulated mechanism (the plant); the "
        "top-level kinematics is the controller's model of it: set both alike unless a "
        "mismatch is what is being tested")
    background: Literal["wall", "uniform"] = "wall"
    noise_std: float = Field(0.0, ge=0, description="Gaussian pixel noise (grey levels)")
    blur_sigma: float = Field(0.0, ge=0, description="Gaussian blur (px)")
    brightness: float = Field(1.0, gt=0, description="multiplies the rendered image")
    seed: int = 0
    frame_rate_hz: float | None = Field(
        None, gt=0, description="on the wall clock, frames arrive at this rate and read() waits "
        "for the next one (like a real camera); None: a frame on every read")


class KinematicJoints:
    """Two joints integrated in time: first-order lag toward the command, bounded
    acceleration and rate, hard position limits (velocity zeroed at a limit). Thread-safe, so
    an emulator thread may command it while the loop thread advances it."""

    def __init__(self, model: JointModel) -> None:
        self.model = model
        self.limits = model.limits()
        self.q = np.radians(np.asarray(model.initial_deg, float))
        self.qd = np.zeros(2)
        self.cmd = np.zeros(2)
        self._lock = threading.Lock()
        self.stamp_ns = 0

    def command(self, rates: JointRates) -> None:
        with self._lock:
            self.cmd = np.clip(rates.as_array(), -self.model.rate_max, self.model.rate_max)

    def set_position(self, pan: float, tilt: float) -> None:
        with self._lock:
            self.q = np.clip([pan, tilt], self.limits.lower(), self.limits.upper())

    def step(self, dt: float) -> None:
        m = self.model
        with self._lock:
            target = self.cmd
            if m.lag_s > 0:
                target = self.qd + (self.cmd - self.qd) * min(1.0, dt / m.lag_s)
            dv = np.clip(target - self.qd, -m.accel_max * dt, m.accel_max * dt)
            self.qd = np.clip(self.qd + dv, -m.rate_max, m.rate_max)
            q = self.q + self.qd * dt
            lo, hi = self.limits.lower(), self.limits.upper()
            hit = (q <= lo) | (q >= hi)
            self.q = np.clip(q, lo, hi)
            self.qd[hit & (np.sign(self.qd) == np.sign(q - 0.5 * (lo + hi)))] = 0.0

    def state(self) -> JointState:
        with self._lock:
            return JointState(float(self.q[0]), float(self.q[1]), float(self.qd[0]),
                              float(self.qd[1]), self.stamp_ns)


class PlanarRig(SimRig):
    """The planar world: one camera, one pan-tilt, one target on a trajectory."""

    Config = PlanarConfig
    joints: KinematicJoints

    def __init__(self, config: PlanarConfig | None = None,
                 context: BuildContext | None = None) -> None:
        super().__init__(config or PlanarConfig(), context or BuildContext())
        self.cfg: PlanarConfig = self.config  # type: ignore[assignment]
        self._camera = PlanarCamera(self)
        self._actuator = PlanarActuator(self)

    # lifecycle ------------------------------------------------------------------------
    def on_configure(self) -> None:
        c = self.cfg
        ctx: BuildContext = self.context
        self._setup_target()
        self.kin = PanTiltKinematics(c.kinematics)
        self.joints = KinematicJoints(c.joints)
        self.texture = load_texture(c.texture, ctx.resolve)
        self.bg_texture = background_texture(c.seed)
        self._mips = [self.texture]
        while min(self._mips[-1].shape[:2]) >= 8:
            self._mips.append(cv2.pyrDown(self._mips[-1]))
        self._rng = np.random.default_rng(c.seed)
        th, tw = self.texture.shape[:2]
        w, h = c.target_size
        # texture pixel (a, b) -> plane metric (X, Y); pixel edges at -0.5 and W-0.5
        self.S = np.array([[w / tw, 0, -w / 2 + 0.5 * w / tw], [0, h / th, -h / 2 + 0.5 * h / th],
                           [0, 0, 1]])

    # world ----------------------------------------------------------------------------
    def _step(self, dt: float) -> None:
        self.joints.step(dt)

    def _stepped(self) -> None:
        self.joints.stamp_ns = self._stamp_ns

    def camera_pose(self) -> FloatArray:
        st = self.joints.state()
        return self.kin.camera_rotation(st.pan, st.tilt)

    def _target_in_camera(self, R_wc: FloatArray, p: FloatArray, R_wt: FloatArray
                          ) -> tuple[FloatArray, FloatArray]:
        return R_wc.T @ R_wt, R_wc.T @ p

    def render(self, R_wc: FloatArray, p: FloatArray, R_wt: FloatArray, noise: bool = True
               ) -> tuple[Image, GroundTruth]:
        c = self.cfg
        size = (c.width, c.height)
        if c.background == "wall":
            # a far wall at x = 12 m, 48 m x 36 m, facing the rig
            R_bw = R_wc.T @ _R_FACING
            t_bw = R_wc.T @ np.array([12.0, 0.0, 0.0])
            bh, bw_ = self.bg_texture.shape[:2]
            S_bg = np.array([[48.0 / bw_, 0, -24.0], [0, 36.0 / bh, -18.0], [0, 0, 1]])
            H_bg = plane_homography(self.K, R_bw, t_bw) @ S_bg
            img = cv2.warpPerspective(self.bg_texture, H_bg, size, flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=(90, 80, 70))
        else:
            img = np.full((c.height, c.width, 3), (90, 80, 70), np.uint8)
        R_ct, t_ct = self._target_in_camera(R_wc, p, R_wt)
        truth = self.truth_for(R_ct, t_ct)
        if np.isfinite(truth.corners).all():
            self._draw_target(img, plane_homography(self.K, R_ct, t_ct), truth.corners)
        if noise:
            img = self._degrade(img)
        return img, truth

    def _draw_target(self, img: Image, H_plane: FloatArray, corners: FloatArray) -> None:
        """Composite the target into ``img`` like a camera would see it: the texture from the
        mip level that matches its on-screen size (no aliasing at a distance), blended with
        the outline's exact pixel coverage (no staircase edge, sub-pixel silhouettes)."""
        h, w = img.shape[:2]
        x0 = max(int(np.floor(corners[:, 0].min())) - 1, 0)
        y0 = max(int(np.floor(corners[:, 1].min())) - 1, 0)
        x1 = min(int(np.ceil(corners[:, 0].max())) + 2, w)
        y1 = min(int(np.ceil(corners[:, 1].max())) + 2, h)
        if x1 <= x0 or y1 <= y0:
            return
        bw, bh = x1 - x0, y1 - y0
        shift = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]])
        # texture pixels per image pixel, from the areas: pick the mip level at or below 1
        th, tw = self.texture.shape[:2]
        area = max(polygon_area(corners), 1e-9)
        level = int(np.clip(np.floor(0.5 * np.log2(tw * th / area)), 0, len(self._mips) - 1))
        tex = self._mips[level]
        f = float(2**level)
        # cv2.pyrDown keeps the even samples: level-L pixel a sits at level-0 pixel a * 2^L
        up = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1]])
        warped = cv2.warpPerspective(tex, shift @ H_plane @ self.S @ up, (bw, bh),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ss = 4  # coverage from the polygon rasterised at 4x, averaged down
        cov = np.zeros((bh * ss, bw * ss), np.uint8)
        pts = (corners - [x0, y0]) * ss + (ss - 1) / 2.0  # pixel centres of the fine grid
        cv2.fillConvexPoly(cov, np.round(pts * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        a = cv2.resize(cov, (bw, bh), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        roi = img[y0:y1, x0:x1]
        a3 = a[:, :, None] if roi.ndim == 3 else a
        roi[...] = (roi * (1.0 - a3) + warped * a3 + 0.5).astype(np.uint8)

    def _degrade(self, img: Image) -> Image:
        c = self.cfg
        if c.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), c.blur_sigma)
        if c.brightness != 1.0 or c.noise_std > 0:
            f = img.astype(np.float32) * c.brightness
            if c.noise_std > 0:
                f += self._rng.normal(0, c.noise_std, img.shape).astype(np.float32)
            img = np.clip(f + 0.5, 0, 255).astype(np.uint8)
        return img

    def capture(self) -> Frame:
        p, R_wt = self.target_pose_world()
        return self._frame(*self.render(self.camera_pose(), p, R_wt))

    def template_view(self) -> TemplateView:
        """The target head-on at ``z0`` on the optical axis of the camera at rest."""
        if not hasattr(self, "intr"):
            self.configure()
        c = self.cfg
        img, _ = self.render(self.kin.camera_rotation(0.0, 0.0), np.array([c.z0, 0.0, 0.0]),
                             _R_FACING, noise=False)
        return TemplateView(img, self.template_corners.copy(), self.intr, c.z0)


class PlanarCamera(SimCamera):
    """The rig's camera; with ``frame_rate_hz`` on the wall clock a read waits for the next
    frame time, like a real camera's."""

    rig: PlanarRig

    def on_configure(self) -> None:
        super().on_configure()
        self._next_frame: float | None = None

    def on_read(self, timeout: float) -> Frame:
        rate = self.rig.cfg.frame_rate_hz
        clock = self.rig.context.clock
        if rate and not clock.simulated:
            now = clock.now()
            nxt = self._next_frame if self._next_frame is not None else now
            if nxt - now > timeout:
                clock.sleep_until(now + timeout)
                raise TimeoutError(f"planar camera: no frame within {timeout} s")
            clock.sleep_until(nxt)
            # skip frames the reader was too slow for, as a real camera drops them
            self._next_frame = nxt + (max(0, int((clock.now() - nxt) * rate)) + 1) / rate
            self.rig.advance_to(clock.now())
        return self.rig.capture()


class PlanarActuator(SimActuator):
    """The rig's pan-tilt, with fault injection for tests and a log of what it was sent."""

    def __init__(self, rig: PlanarRig) -> None:
        super().__init__(rig)
        self.fail_after: int | None = None  # fault injection for tests: raise on the Nth command
        self.commands: list[JointRates] = []

    def on_command(self, rates: JointRates) -> None:
        if self.fail_after is not None and len(self.commands) >= self.fail_after:
            raise DeviceError("planar actuator: injected fault")
        self.commands.append(rates)
        super().on_command(rates)

    def on_deactivate(self) -> None:
        self.commands.append(JointRates.zero())
        super().on_deactivate()

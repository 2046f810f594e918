"""What every simulated rig shares (the planar renderer, the SAPIEN rig, a user's): the config
of the camera, the target and its trajectory and the pan-tilt's joint range, and the rig's
bookkeeping (time origin, stamps, ground truth) with the camera and actuator it hands out."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .geometry import PlanarTarget
from .interfaces import Camera, PanTiltActuator, PluginConfig, Rig
from .trajectory import ApproachRecede, Trajectory
from .types import (
    FloatArray,
    Frame,
    GroundTruth,
    Image,
    Intrinsics,
    JointLimits,
    JointRates,
    JointState,
)

if TYPE_CHECKING:
    from .context import BuildContext


class JointRange(BaseModel):
    """Joint limits (deg), the rate limit (rad/s) and the start position of a simulated
    pan-tilt. Pan is bounded away from a full turn and tilt from straight up/down."""

    model_config = ConfigDict(extra="forbid")
    pan_min_deg: float = Field(-170.0, ge=-179.0)
    pan_max_deg: float = Field(170.0, le=179.0)
    tilt_min_deg: float = Field(-60.0, ge=-89.0)
    tilt_max_deg: float = Field(60.0, le=89.0)
    rate_max: float = Field(3.0, gt=0, description="rad/s, each joint: commands are clipped")
    initial_deg: tuple[float, float] = (0.0, 0.0)

    @model_validator(mode="after")
    def _ordered(self) -> JointRange:
        if not self.pan_min_deg < self.pan_max_deg or not self.tilt_min_deg < self.tilt_max_deg:
            raise ValueError("joint limits must satisfy *_min_deg < *_max_deg")
        p, t = self.initial_deg
        if not (self.pan_min_deg <= p <= self.pan_max_deg
                and self.tilt_min_deg <= t <= self.tilt_max_deg):
            raise ValueError(f"initial_deg {list(self.initial_deg)} lies outside the joint "
                             "limits")
        return self

    def limits(self) -> JointLimits:
        r = math.radians
        return JointLimits(r(self.pan_min_deg), r(self.pan_max_deg), r(self.tilt_min_deg),
                           r(self.tilt_max_deg), self.rate_max, self.rate_max)


class SimRigConfig(PluginConfig):
    """Camera, target and trajectory of a simulated rig (a plugin adds its own keys)."""

    width: int = Field(320, ge=16, le=4096)
    height: int = Field(240, ge=16, le=4096)
    fov_deg: float = Field(60.0, gt=1, lt=170, description="horizontal field of view")
    focal_px: float | None = Field(None, gt=0, description="focal length (px); overrides fov")
    texture: str = Field("default", description="'default' (the project's target), "
                         "'plain:B,G,R', or a PNG/JPEG path (relative to the config file)")
    target_size: tuple[float, float] = Field((0.5, 0.5), description="width, height (m)")
    z0: float = Field(3.0, gt=0, description="template distance (m): alpha = z0^2/z^2")
    trajectory: Trajectory = Field(default_factory=ApproachRecede)
    physics_dt: float = Field(0.001, gt=0, le=0.05, description="physics step (s)")


class SimJoints(Protocol):
    """A simulated rig's two joints as the rig's actuator (and a serial emulator) see them:
    thread-safe, since an emulator thread may command while the loop thread steps the world."""

    limits: JointLimits

    def command(self, rates: JointRates) -> None: ...

    def set_position(self, pan: float, tilt: float) -> None: ...

    def state(self) -> JointState: ...


class SimRig(Rig):
    """What every simulated rig does alike: intrinsics and ground truth from the config, the
    world's time origin, frame stamps and sequence numbers, and the camera and actuator it
    hands out (a :class:`SimCamera` and a :class:`SimActuator` unless the subclass sets its
    own ``_camera``/``_actuator`` after ``super().__init__``). A subclass sets ``joints`` (a
    :class:`SimJoints`) and builds its world in :meth:`on_configure` (after
    :meth:`_setup_target`), steps it in :meth:`_step` and renders in :meth:`capture` through
    :meth:`_frame`."""

    simulated = True
    joints: SimJoints

    def __init__(self, config: SimRigConfig, context: BuildContext) -> None:
        super().__init__(config, context)
        self.cfg = config
        self._t0: float | None = None  # the loop clock's time of the world's t = 0
        self.t = 0.0  # world time (s) the physics has reached
        self._stamp_ns = 0  # the loop clock's time of the last advance: frames carry it
        self._seq = 0
        self._camera: Camera = SimCamera(self)
        self._actuator: PanTiltActuator = SimActuator(self)

    def _setup_target(self) -> None:
        """Intrinsics from ``focal_px`` or ``fov_deg``; the target's ground-truth model."""
        c = self.cfg
        if c.focal_px is not None:
            self.intr = Intrinsics(c.width, c.height, c.focal_px, c.focal_px,
                                   (c.width - 1) / 2.0, (c.height - 1) / 2.0)
        else:
            self.intr = Intrinsics.from_fov(c.width, c.height, c.fov_deg)
        self.K = self.intr.K
        self.target_model = PlanarTarget(self.intr, c.target_size, c.z0)
        self.plane_corners = self.target_model.plane_corners
        self.template_corners = self.target_model.template_corners

    # world ----------------------------------------------------------------------------
    def advance_to(self, t: float) -> None:
        """Step the world (``physics_dt``, a shorter last step to land on ``t``) up to the time
        ``t`` on the loop's clock; the first call fixes the clock's origin."""
        if self.lifecycle.value == "unconfigured":
            self.configure()
        if self._t0 is None:
            self._t0 = t
        target = t - self._t0
        dt_max = self.cfg.physics_dt
        while self.t < target - 1e-9:
            dt = min(dt_max, target - self.t)
            self._step(dt)
            self.t += dt
        self._stamp_ns = round(t * 1e9)
        self._stepped()

    def _step(self, dt: float) -> None:
        """Advance the joints and the target by ``dt`` s from world time ``self.t``."""
        raise NotImplementedError

    def _stepped(self) -> None:
        """After :meth:`advance_to` reached its time (``_stamp_ns`` is set): read back state."""

    def target_pose_world(self, t: float | None = None) -> tuple[FloatArray, FloatArray]:
        """(position, R_world_target) on the trajectory at world time ``t`` (default: now)."""
        return self.cfg.trajectory.pose(self.t if t is None else t)

    def truth_for(self, R_ct: FloatArray, t_ct: FloatArray) -> GroundTruth:
        """Ground truth for a target pose in the camera frame."""
        return self.target_model.truth(R_ct, t_ct)

    def _frame(self, image: Image, truth: GroundTruth) -> Frame:
        self._seq += 1
        return Frame(image, self._stamp_ns, self._seq, self.intr, truth)

    def capture(self) -> Frame:
        """Render the camera's view at the rig's current time, with its ground truth."""
        raise NotImplementedError

    def camera(self) -> Camera:
        return self._camera

    def actuator(self) -> PanTiltActuator:
        return self._actuator


class SimCamera(Camera):
    """A simulated rig's camera: renders the world at the rig's current time on each read."""

    def __init__(self, rig: SimRig) -> None:
        super().__init__(rig.config, rig.context)
        self.rig = rig

    @property
    def intrinsics(self) -> Intrinsics:
        return self.rig.intr

    def on_configure(self) -> None:
        if self.rig.lifecycle.value == "unconfigured":
            self.rig.configure()

    def on_read(self, timeout: float) -> Frame:
        return self.rig.capture()


class SimActuator(PanTiltActuator):
    """A simulated rig's pan-tilt: rate commands go to the rig's joints, state comes back."""

    def __init__(self, rig: SimRig) -> None:
        super().__init__(rig.config, rig.context)
        self.rig = rig

    @property
    def limits(self) -> JointLimits:
        return self.rig.joints.limits

    def on_configure(self) -> None:
        if self.rig.lifecycle.value == "unconfigured":
            self.rig.configure()

    def on_command(self, rates: JointRates) -> None:
        self.rig.joints.command(rates)

    def on_deactivate(self) -> None:
        self.rig.joints.command(JointRates.zero())

    def on_state(self) -> JointState:
        return self.rig.joints.state()

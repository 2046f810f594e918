"""Config pieces every simulated rig shares (the planar renderer, the SAPIEN rig, a user's):
the camera, the target and its trajectory, and the pan-tilt's joint range."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .interfaces import PluginConfig
from .trajectory import ApproachRecede, Trajectory
from .types import JointLimits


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
    texture: str = Field("default", description="'default' (the project's target), "
                         "'plain:B,G,R', or a PNG/JPEG path (relative to the config file)")
    target_size: tuple[float, float] = Field((0.5, 0.5), description="width, height (m)")
    z0: float = Field(3.0, gt=0, description="template distance (m): alpha = z0^2/z^2")
    trajectory: Trajectory = Field(default_factory=ApproachRecede)
    physics_dt: float = Field(0.001, gt=0, le=0.05, description="physics step (s)")

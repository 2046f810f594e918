"""Target trajectories shared by the simulated backends (planar renderer, SAPIEN rig).

World frame: x forward (away from the pan-tilt), y left, z up; the pan-tilt sits at the origin.
A pose is the target centre's position (m) and the rotation of the target's plane frame
(x = its image right, y = image down, z = normal away from the camera) in the world. At rest
the target faces the camera; ``yaw`` turns it about its own vertical axis, ``pitch`` about its
own horizontal axis (rad).
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .kinematics import X_FORWARD_Z_UP, rotation
from .types import FloatArray

R_FACING = np.asarray(X_FORWARD_Z_UP, float)  # target frame axes in world, facing the camera


def target_rotation(yaw: float, pitch: float) -> FloatArray:
    return R_FACING @ rotation(np.array([0.0, 1.0, 0.0]), yaw) @ rotation(
        np.array([1.0, 0.0, 0.0]), pitch)


class _Traj(BaseModel):
    model_config = ConfigDict(extra="forbid")

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError

    def duration(self) -> float:
        return math.inf


class Static(_Traj):
    type: Literal["static"] = "static"
    position: tuple[float, float, float] = (3.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        return np.asarray(self.position, float), target_rotation(
            math.radians(self.yaw_deg), math.radians(self.pitch_deg))


class ApproachRecede(_Traj):
    """The paper's Fig. 5: depth ``z_far -> z_near -> z_far`` as a cosine over ``period_s``,
    with sinusoidal lateral (and optional vertical) motion of a shorter period."""

    type: Literal["approach_recede"] = "approach_recede"
    z_far: float = Field(5.0, gt=0)
    z_near: float = Field(1.0, gt=0)
    period_s: float = Field(20.0, gt=0)
    lateral_amplitude: float = Field(0.3, ge=0, description="m, along world y")
    lateral_period_s: float = Field(10.0 / 3.0, gt=0)
    vertical_amplitude: float = Field(0.1, ge=0, description="m, along world z")
    vertical_period_s: float = Field(5.0, gt=0)
    height: float = 0.0

    @model_validator(mode="after")
    def _order(self) -> ApproachRecede:
        if self.z_near >= self.z_far:
            raise ValueError(f"z_near ({self.z_near}) must be below z_far ({self.z_far})")
        return self

    def depth(self, t: float) -> float:
        mid, amp = 0.5 * (self.z_far + self.z_near), 0.5 * (self.z_far - self.z_near)
        return mid + amp * math.cos(2 * math.pi * t / self.period_s)

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        y = self.lateral_amplitude * math.sin(2 * math.pi * t / self.lateral_period_s)
        z = self.height + self.vertical_amplitude * math.sin(2 * math.pi * t /
                                                             self.vertical_period_s)
        return np.array([self.depth(t), y, z]), R_FACING.copy()

    def duration(self) -> float:
        return self.period_s


class RotateInPlace(_Traj):
    """Paper Fig. 4: constant distance, the target turns about its vertical then horizontal
    axis, each as a sinusoid of amplitude up to ``*_amplitude_deg``."""

    type: Literal["rotate_in_place"] = "rotate_in_place"
    distance: float = Field(3.0, gt=0)
    yaw_amplitude_deg: float = Field(60.0, ge=0, le=80)
    pitch_amplitude_deg: float = Field(60.0, ge=0, le=80)
    period_s: float = Field(10.0, gt=0, description="one sinusoid; yaw first, then pitch")

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        phase = (t % (2 * self.period_s)) / self.period_s
        s = math.sin(2 * math.pi * (phase % 1.0))
        yaw = math.radians(self.yaw_amplitude_deg) * s if phase < 1.0 else 0.0
        pitch = math.radians(self.pitch_amplitude_deg) * s if phase >= 1.0 else 0.0
        return np.array([self.distance, 0.0, 0.0]), target_rotation(yaw, pitch)

    def duration(self) -> float:
        return 2 * self.period_s


class LateralSweep(_Traj):
    type: Literal["lateral_sweep"] = "lateral_sweep"
    distance: float = Field(3.0, gt=0)
    amplitude: float = Field(1.0, ge=0, description="m")
    period_s: float = Field(8.0, gt=0)
    axis: Literal["horizontal", "vertical"] = "horizontal"

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        s = self.amplitude * math.sin(2 * math.pi * t / self.period_s)
        p = np.array([self.distance, s, 0.0]) if self.axis == "horizontal" else np.array(
            [self.distance, 0.0, s])
        return p, R_FACING.copy()

    def duration(self) -> float:
        return self.period_s


class Waypoint(BaseModel):
    model_config = ConfigDict(extra="forbid")
    t: float = Field(ge=0)
    position: tuple[float, float, float]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0


class Waypoints(_Traj):
    """Piecewise-linear path through timed waypoints; holds the last one afterwards."""

    type: Literal["waypoints"] = "waypoints"
    points: list[Waypoint] = Field(min_length=1)

    @model_validator(mode="after")
    def _sorted(self) -> Waypoints:
        ts = [p.t for p in self.points]
        if any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError(f"waypoint times must increase strictly, got {ts}")
        return self

    def pose(self, t: float) -> tuple[FloatArray, FloatArray]:
        pts = self.points
        if t <= pts[0].t:
            a, b, s = pts[0], pts[0], 0.0
        elif t >= pts[-1].t:
            a, b, s = pts[-1], pts[-1], 0.0
        else:
            i = max(i for i, p in enumerate(pts) if p.t <= t)
            a, b = pts[i], pts[i + 1]
            s = (t - a.t) / (b.t - a.t)
        pos = (1 - s) * np.asarray(a.position) + s * np.asarray(b.position)
        yaw = math.radians((1 - s) * a.yaw_deg + s * b.yaw_deg)
        pitch = math.radians((1 - s) * a.pitch_deg + s * b.pitch_deg)
        return pos, target_rotation(yaw, pitch)

    def duration(self) -> float:
        return self.points[-1].t


Trajectory = Annotated[Static | ApproachRecede | RotateInPlace | LateralSweep | Waypoints,
                       Field(discriminator="type")]

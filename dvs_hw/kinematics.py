"""Camera-frame rates to pan/tilt joint rates through the mechanism's Jacobian.

The mechanism: pan turns about ``pan_axis`` fixed in the base; tilt turns about ``tilt_axis``
fixed in the pan link; the camera (OpenCV frame) is mounted on the tilt link with rotation
``camera_rotation`` (columns: camera x, y, z axes in tilt-link coordinates). The camera-frame
angular velocity is ``w = J(q) qdot`` with
``J = [R_bc^T a_pan, R_bc^T R_bp a_tilt]``. The paper's inputs are the first two rows
(``omega_1``, ``omega_2``); roll is left free. For the default rig the pan column's share
shrinks with ``cos(tilt)``, so the mapping divides by it; singular values of the 2x2 block are
clamped at ``min_singular`` to bound the pan rate near the singularity.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .types import CameraRates, FloatArray, JointRates, JointState

# Base frame x forward, y left, z up; at q = 0 the optical axis (camera z) is base +x, camera x
# (image right) is base -y, camera y (image down) is base -z.
X_FORWARD_Z_UP = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))


def rotation(axis: FloatArray, angle: float) -> FloatArray:
    """Rodrigues' rotation about a unit ``axis`` by ``angle`` (rad)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _dot(u: tuple[float, ...], v: tuple[float, ...]) -> float:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _rotv(k: tuple[float, ...], angle: float, v: tuple[float, ...]) -> tuple[float, ...]:
    """Rodrigues: ``v`` rotated about unit axis ``k`` by ``angle``, in plain floats."""
    c, s = math.cos(angle), math.sin(angle)
    kxv = (k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0])
    kv = (1 - c) * _dot(k, v)
    return (v[0] * c + kxv[0] * s + k[0] * kv, v[1] * c + kxv[1] * s + k[1] * kv,
            v[2] * c + kxv[2] * s + k[2] * kv)


class KinematicsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["jacobian", "ideal"] = Field(
        "jacobian", description="jacobian: exact mapping with cos(tilt) compensation; ideal: the "
        "paper's assumption that joint rates equal camera rates (signs from the mount)")
    pan_axis: tuple[float, float, float] = Field(
        (0.0, 0.0, 1.0), description="pan joint axis in base coordinates (x forward, y left, "
        "z up); normalised")
    tilt_axis: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="tilt joint axis in pan-link coordinates; normalised")
    camera_rotation: tuple[tuple[float, float, float], ...] = Field(
        X_FORWARD_Z_UP, description="R_link_cam row by row: its columns are the camera's "
        "x, y, z axes in tilt-link coordinates (default: link x forward, y left, z up)")
    min_singular: float = Field(0.1, gt=0, le=1, description="bound on |cos(tilt)| (singularity)")

    @field_validator("pan_axis", "tilt_axis")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise ValueError("axis must be non-zero")
        return (v[0] / n, v[1] / n, v[2] / n)

    @model_validator(mode="after")
    def _independent_axes(self) -> KinematicsConfig:
        if abs(float(np.dot(self.pan_axis, self.tilt_axis))) > 0.999:
            raise ValueError(f"pan_axis {self.pan_axis} and tilt_axis {self.tilt_axis} are "
                             "parallel: the mechanism cannot point in two directions")
        return self

    @field_validator("camera_rotation")
    @classmethod
    def _rotation(cls, v: tuple[tuple[float, float, float], ...]) -> tuple[tuple[float, ...], ...]:
        m = np.asarray(v, float)
        if m.shape != (3, 3):
            raise ValueError(f"camera_rotation must be 3x3, got shape {m.shape}")
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
            raise ValueError("camera_rotation must be a proper rotation (orthonormal, det +1)")
        return v


class PanTiltKinematics:
    def __init__(self, config: KinematicsConfig | None = None) -> None:
        self.config = config or KinematicsConfig()
        c = self.config
        self._a_pan = np.asarray(c.pan_axis)
        self._a_tilt = np.asarray(c.tilt_axis)
        self._R_tc = np.asarray(c.camera_rotation, float)  # R_link_cam
        self._a_pan_t = tuple(float(x) for x in self._a_pan)
        self._a_tilt_t = tuple(float(x) for x in self._a_tilt)
        self._cam_x = tuple(float(x) for x in self._R_tc[:, 0])
        self._cam_y = tuple(float(x) for x in self._R_tc[:, 1])

    def camera_rotation(self, pan: float, tilt: float) -> FloatArray:
        """R_base_cam: columns are the camera axes in base coordinates."""
        return rotation(self._a_pan, pan) @ rotation(self._a_tilt, tilt) @ self._R_tc

    def jacobian(self, pan: float, tilt: float) -> FloatArray:
        """3x2 map from (pan_rate, tilt_rate) to the camera-frame angular velocity."""
        R_bp = rotation(self._a_pan, pan)
        R_bc = R_bp @ rotation(self._a_tilt, tilt) @ self._R_tc
        return np.column_stack([R_bc.T @ self._a_pan, R_bc.T @ (R_bp @ self._a_tilt)])

    def _block(self, pan: float, tilt: float) -> tuple[float, float, float, float]:
        """Rows 0-1 of the Jacobian as (a, b, c, d) = [[a, b], [c, d]], in plain floats: this
        runs every tick, where numpy's per-call overhead on 3-vectors would dominate."""
        # camera axes x, y in base coordinates: R_bp R_pt (R_tc e_x), R_bp R_pt (R_tc e_y)
        ap, at = self._a_pan_t, self._a_tilt_t
        cx = _rotv(ap, pan, _rotv(at, tilt, self._cam_x))
        cy = _rotv(ap, pan, _rotv(at, tilt, self._cam_y))
        at_b = _rotv(ap, pan, at)  # tilt axis in base coordinates
        return (_dot(cx, ap), _dot(cx, at_b), _dot(cy, ap), _dot(cy, at_b))

    def to_joint(self, rates: CameraRates, state: JointState) -> JointRates:
        w1, w2 = rates.omega_1, rates.omega_2
        q = (state.pan, state.tilt) if self.config.mode == "jacobian" else (0.0, 0.0)
        a, b, c, d = self._block(*q)
        det = a * d - b * c
        s_min = self.config.min_singular
        # columns are at most unit length, so s1 <= sqrt(2) and s2 = |det|/s1 >= |det|/sqrt(2)
        if abs(det) >= s_min * math.sqrt(2.0):
            return JointRates((d * w1 - b * w2) / det, (-c * w1 + a * w2) / det)
        A = np.array([[a, b], [c, d]])
        U, sv, Vt = np.linalg.svd(A)
        qdot = Vt.T @ ((U.T @ np.array([w1, w2])) / np.maximum(sv, s_min))
        return JointRates(float(qdot[0]), float(qdot[1]))

    def to_camera(self, rates: JointRates, state: JointState) -> FloatArray:
        """Camera-frame angular velocity (omega_1, omega_2, omega_3) of a joint-rate command."""
        return self.jacobian(state.pan, state.tilt) @ rates.as_array()

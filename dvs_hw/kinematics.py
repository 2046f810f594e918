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

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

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


class KinematicsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["jacobian", "ideal"] = Field(
        "jacobian", description="jacobian: exact mapping with cos(tilt) compensation; ideal: the "
        "paper's assumption that joint rates equal camera rates (signs from the mount)")
    pan_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tilt_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    camera_rotation: tuple[tuple[float, float, float], ...] = Field(
        X_FORWARD_Z_UP, description="rows of the 3x3 rotation tilt-link -> camera: row i is "
        "tilt-link axis i in camera coordinates (default: x forward, z up)")
    min_singular: float = Field(0.1, gt=0, le=1, description="bound on |cos(tilt)| (singularity)")

    @field_validator("pan_axis", "tilt_axis")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise ValueError("axis must be non-zero")
        return (v[0] / n, v[1] / n, v[2] / n)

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

    def camera_rotation(self, pan: float, tilt: float) -> FloatArray:
        """R_base_cam: columns are the camera axes in base coordinates."""
        return rotation(self._a_pan, pan) @ rotation(self._a_tilt, tilt) @ self._R_tc

    def jacobian(self, pan: float, tilt: float) -> FloatArray:
        """3x2 map from (pan_rate, tilt_rate) to the camera-frame angular velocity."""
        R_bp = rotation(self._a_pan, pan)
        R_bc = R_bp @ rotation(self._a_tilt, tilt) @ self._R_tc
        return np.column_stack([R_bc.T @ self._a_pan, R_bc.T @ (R_bp @ self._a_tilt)])

    def to_joint(self, rates: CameraRates, state: JointState) -> JointRates:
        w = np.array([rates.omega_1, rates.omega_2])
        q = (state.pan, state.tilt) if self.config.mode == "jacobian" else (0.0, 0.0)
        A = self.jacobian(*q)[:2, :]
        U, s, Vt = np.linalg.svd(A)
        s = np.maximum(s, self.config.min_singular)
        qdot = Vt.T @ ((U.T @ w) / s)
        return JointRates(float(qdot[0]), float(qdot[1]))

    def to_camera(self, rates: JointRates, state: JointState) -> FloatArray:
        """Camera-frame angular velocity (omega_1, omega_2, omega_3) of a joint-rate command."""
        return self.jacobian(state.pan, state.tilt) @ rates.as_array()

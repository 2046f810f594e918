"""The depth-invariant pan/tilt law (paper eq. 12-14) and the constant-gain baseline.

``omega_1 = -K*y_c/f_y``, ``omega_2 = K*x_c/f_x`` with ``K = K0*sqrt(alpha)`` (depth
invariant) or ``K = K0`` (baseline). Since ``sqrt(alpha) = z0/z``, the steady error radius under
a target speed bound ``v`` is about ``f*v/(K0*z0)`` at any depth (eq. 19), against
``f*v/(K0*z)`` for the constant gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .types import CameraRates, Intrinsics, Track


class ControllerConfig(BaseModel):
    """Gain law and bounds. ``k0`` is the gain (1/s) at the template distance ``z0``."""

    model_config = ConfigDict(extra="forbid")
    law: Literal["depth_invariant", "constant"] = "depth_invariant"
    k0: float = Field(2.0, gt=0, description="gain at the template distance (1/s)")
    alpha_source: Literal["rectified", "raw"] = Field(
        "rectified", description="which area ratio schedules the gain (rectified falls back to"
        " raw for trackers without a warp)")
    alpha_min: float = Field(0.01, gt=0, description="area ratio clamp, lower (guards noise)")
    alpha_max: float = Field(100.0, gt=0, description="area ratio clamp, upper")
    k_min: float = Field(0.0, ge=0, description="lower bound on K (1/s)")
    k_max: float = Field(20.0, gt=0, description="upper bound on K (1/s); keep K*dt < 1")

    @model_validator(mode="after")
    def _check_bounds(self) -> ControllerConfig:
        if self.alpha_min >= self.alpha_max:
            raise ValueError(f"alpha_min ({self.alpha_min}) must be below alpha_max "
                             f"({self.alpha_max})")
        if self.k_min > self.k_max:
            raise ValueError(f"k_min ({self.k_min}) must not exceed k_max ({self.k_max})")
        return self


class Controller:
    """Maps a :class:`Track` to camera-frame rates; None when the track is lost (hold)."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()

    def gain(self, alpha: float) -> float:
        c = self.config
        if c.law == "constant":
            k = c.k0
        else:
            a = min(max(alpha, c.alpha_min), c.alpha_max) if math.isfinite(alpha) else 1.0
            k = c.k0 * math.sqrt(a)
        return min(max(k, c.k_min), c.k_max)

    def step(self, track: Track, intrinsics: Intrinsics) -> CameraRates | None:
        if not track.ok:
            return None
        alpha = track.alpha(self.config.alpha_source)
        k = self.gain(alpha)
        x_c, y_c = track.centroid
        return CameraRates(omega_1=-k * y_c / intrinsics.fy, omega_2=k * x_c / intrinsics.fx,
                           gain=k, alpha=alpha)


@dataclass(frozen=True)
class GainDesign:
    """Result of :func:`k0_for_error_bound`, with the numbers that justify it."""

    k0: float
    error_px: float
    v_lateral: float
    v_depth: float
    z0: float
    f: float
    constant_gain_error_px: dict[float, float]

    def explain(self) -> str:
        lines = [
            f"K0 = f*v/(z0*r) + v_z/z0 = {self.f:.1f}*{self.v_lateral:.3g}/({self.z0:.3g}*"
            f"{self.error_px:.3g}) + {self.v_depth:.3g}/{self.z0:.3g} = {self.k0:.3f} 1/s",
            f"depth-invariant law: steady error radius <= {self.error_px:.3g} px at any depth",
            "constant gain K=K0 instead gives radius f*v/(K0*z - v_z):",
        ]
        for z, r in self.constant_gain_error_px.items():
            lines.append(f"  z = {z:.3g} m: {r:.3g} px" if math.isfinite(r)
                         else f"  z = {z:.3g} m: unbounded (K0*z <= v_z)")
        return "\n".join(lines)


def k0_for_error_bound(error_px: float, v_lateral: float, z0: float, f: float,
                       v_depth: float = 0.0, depths: tuple[float, ...] = (1.0, 3.0, 5.0)
                       ) -> GainDesign:
    """K0 that keeps the centroid within ``error_px`` for target speeds up to ``v_lateral``
    (m/s, across the optical axis) and ``v_depth`` (m/s, along it), template distance ``z0``.

    From eq. 19: with ``K = K0*z0/z``, ``dV/dt < 0`` whenever
    ``|e| > f*v_lateral/(K0*z0 - v_depth)``, so ``K0 = (f*v_lateral/error_px + v_depth)/z0``.
    Continuous-time bound: keep ``K*dt`` well below 1 at the loop period ``dt``.
    """
    for name, v in (("error_px", error_px), ("z0", z0), ("f", f)):
        if v <= 0:
            raise ValueError(f"{name} must be positive, got {v}")
    if v_lateral < 0 or v_depth < 0:
        raise ValueError("speed bounds must be non-negative")
    k0 = (f * v_lateral / error_px + v_depth) / z0
    const = {}
    for z in depths:
        denom = k0 * z - v_depth
        const[z] = f * v_lateral / denom if denom > 0 else math.inf
    return GainDesign(k0, error_px, v_lateral, v_depth, z0, f, const)

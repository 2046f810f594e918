"""Deterministic planar-rig sequences with ground truth for the tracker tests."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trajectory import target_rotation
from dvs_hw.types import Frame, TemplateView

Pose = tuple[np.ndarray, float, float]  # position (world), yaw, pitch


def _sequence(poses: list[Pose], width: int = 320, size: float = 0.6, noise: float = 0.0,
              blur: float = 0.0, brightness_step: float = 1.0, texture: str = "default",
              seed: int = 0) -> tuple[PlanarRig, TemplateView, list[Frame]]:
    rig = PlanarRig(PlanarConfig(width=width, height=width * 3 // 4, target_size=(size, size),
                                 z0=3.0, noise_std=noise, blur_sigma=blur, seed=seed,
                                 texture=texture, background="wall"))
    rig.configure()
    tv = rig.template_view()
    R_wc = rig.kin.camera_rotation(0.0, 0.0)
    frames = []
    for k, (p, yaw, pitch) in enumerate(poses):
        rig.cfg.brightness = 1.0 if k < len(poses) // 2 else brightness_step
        img, gt = rig.render(R_wc, np.asarray(p, float), target_rotation(yaw, pitch))
        frames.append(Frame(img, k * 33_000_000, k, rig.intr, gt))
    return rig, tv, frames


def mixed_poses(n: int = 60) -> list[Pose]:
    """Depth 1.5 -> 7.5 m (scale 5x), lateral sweeps, yaw/pitch up to 60/45 deg."""
    out = []
    for k in range(n):
        s = k / (n - 1)
        z = 1.5 * 5 ** (0.5 - 0.5 * math.cos(2 * math.pi * s))  # 1.5 .. 7.5 .. 1.5
        lat = 0.08 * z * math.sin(2 * math.pi * s)
        out.append((np.array([z, lat, 0.05 * z * math.cos(4 * math.pi * s)]),
                    math.radians(60 * math.sin(2 * math.pi * s)),
                    math.radians(45 * math.sin(4 * math.pi * s))))
    return out


def rotation_poses(n: int = 40, amplitude_deg: float = 60.0) -> list[Pose]:
    """In place at 3 m: yaw 0 -> 60 -> 0 deg, then pitch 0 -> 60 -> 0 deg."""
    out = []
    half = n // 2
    for k in range(n):
        a = math.radians(amplitude_deg) * math.sin(math.pi * (k % half) / (half - 1))
        out.append((np.array([3.0, 0.0, 0.0]), a if k < half else 0.0,
                    a if k >= half else 0.0))
    return out


def corner_rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=1))))


@pytest.fixture
def tk() -> SimpleNamespace:
    """The helpers above (conftest modules cannot be imported under --import-mode=importlib)."""
    return SimpleNamespace(sequence=_sequence, mixed_poses=mixed_poses,
                           rotation_poses=rotation_poses, corner_rms=corner_rms)

"""Textures made by the project: a target with strong gradients and one distinct hue (so both
template and colour-segmentation trackers work), and a low-contrast background wall."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ..types import Image


def default_target(size: int = 256, seed: int = 7) -> Image:
    """Orange board (hue 8-18 on OpenCV's 0-180 scale) with smooth blobs, discs and bars of
    varying value and saturation: rich texture for intensity alignment, one hue for segmentation.
    """
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), size / 24)
    noise = (noise - noise.min()) / (np.ptp(noise) + 1e-9)
    v = 120 + 135 * noise
    for _ in range(14):
        c = tuple(int(x) for x in rng.integers(0, size, 2))
        cv2.circle(v, c, int(rng.integers(size // 32, size // 8)), float(rng.integers(60, 255)), -1)
    for _ in range(6):
        p0 = tuple(int(x) for x in rng.integers(0, size, 2))
        p1 = tuple(int(x) for x in rng.integers(0, size, 2))
        cv2.line(v, p0, p1, float(rng.integers(60, 255)), int(rng.integers(3, 10)))
    v = cv2.GaussianBlur(v, (0, 0), 1.0)
    h = np.full((size, size), 13, np.float32) + 5 * (noise - 0.5)
    s = np.full((size, size), 235, np.float32) - 40 * noise
    hsv = np.dstack([h, s, v]).clip(0, 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def background_texture(seed: int = 0, size: int = 512) -> Image:
    """Blue-grey wall with a faint grid and low-contrast noise: visible motion, no orange."""
    rng = np.random.default_rng(seed + 1000)
    n = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 6)
    n = (n - n.min()) / (np.ptp(n) + 1e-9)
    g = (70 + 60 * n).astype(np.float32)
    g[:: size // 16, :] *= 0.7
    g[:, :: size // 16] *= 0.7
    img = np.dstack([g * 1.25, g * 1.05, g * 0.9]).clip(0, 255).astype(np.uint8)
    return img


def load_texture(spec: str, resolve: Callable[[str], Path]) -> Image:
    """'default', 'plain:B,G,R' or an image path; a clear error for anything else."""
    if spec == "default":
        return default_target()
    if spec.startswith("plain:"):
        try:
            bgr = [int(x) for x in spec[len("plain:"):].split(",")]
            if len(bgr) != 3 or not all(0 <= x <= 255 for x in bgr):
                raise ValueError
        except ValueError:
            raise ValueError(f"texture {spec!r}: expected 'plain:B,G,R' with values 0-255"
                             ) from None
        return np.full((64, 64, 3), bgr, np.uint8)
    path = resolve(spec)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"texture {spec!r}: cannot read an image at {path}")
    return img

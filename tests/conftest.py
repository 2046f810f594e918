from __future__ import annotations

import copy
from typing import Any

import pytest

BASE: dict[str, Any] = {
    "name": "test",
    "rig": {"plugin": "planar", "width": 160, "height": 120, "fov_deg": 60, "z0": 3.0,
            "trajectory": {"type": "static", "position": [3.0, 0.0, 0.0]}},
    "tracker": {"plugin": "ground_truth"},
    "controller": {"law": "depth_invariant", "k0": 3.0},
    "loop": {"rate_hz": 30, "duration_s": 2.0, "progress": False},
    "record": {"path": None, "summary": None},
}


@pytest.fixture
def base_cfg() -> dict[str, Any]:
    return copy.deepcopy(BASE)

import math

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from dvs_hw.trajectory import ApproachRecede, RotateInPlace, Trajectory, Waypoints

TA = TypeAdapter(Trajectory)


def test_approach_recede_depths():
    t = ApproachRecede()
    assert t.pose(0)[0][0] == pytest.approx(5.0)
    assert t.pose(10)[0][0] == pytest.approx(1.0)
    assert t.pose(20)[0][0] == pytest.approx(5.0)
    with pytest.raises(ValidationError, match="z_near"):
        ApproachRecede(z_near=6.0)


def test_rotation_in_place_keeps_distance_and_turns():
    t = RotateInPlace(period_s=4.0)
    p, R = t.pose(1.0)  # quarter period: full yaw amplitude
    assert p[0] == 3.0
    normal = R[:, 2]
    assert math.degrees(math.acos(normal @ np.array([1.0, 0, 0]))) == pytest.approx(60.0)


def test_waypoints_interpolate_and_validate():
    w = TA.validate_python({"type": "waypoints", "points": [
        {"t": 0, "position": [2, 0, 0]}, {"t": 2, "position": [4, 1, 0], "yaw_deg": 20}]})
    assert isinstance(w, Waypoints)
    assert w.pose(1.0)[0] == pytest.approx([3.0, 0.5, 0.0])
    assert w.pose(5.0)[0] == pytest.approx([4.0, 1.0, 0.0])
    with pytest.raises(ValidationError, match="increase"):
        TA.validate_python({"type": "waypoints", "points": [
            {"t": 1, "position": [2, 0, 0]}, {"t": 1, "position": [2, 0, 0]}]})
    with pytest.raises(ValidationError):
        TA.validate_python({"type": "spiral"})

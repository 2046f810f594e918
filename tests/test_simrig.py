"""A simulated rig written the way the README says a user writes one: SimRig does the rest."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import pytest

from dvs_hw.context import BuildContext
from dvs_hw.kinematics import PanTiltKinematics
from dvs_hw.planar.rig import JointModel, KinematicJoints
from dvs_hw.simrig import SimActuator, SimCamera, SimRig, SimRigConfig
from dvs_hw.types import Frame, JointRates


class FlatConfig(SimRigConfig):
    plugin: Literal["flat"] = "flat"


class FlatRig(SimRig):
    """The target drawn as a flat white quadrilateral where the ground truth puts it."""

    Config = FlatConfig

    def __init__(self, config: FlatConfig, context: BuildContext) -> None:
        super().__init__(config, context)
        self.joints = KinematicJoints(JointModel(lag_s=0.0))
        self.kin = PanTiltKinematics()
        self.steps = 0

    def on_configure(self) -> None:
        self._setup_target()

    def _step(self, dt: float) -> None:
        self.joints.step(dt)
        self.steps += 1

    def capture(self) -> Frame:
        st = self.joints.state()
        R_wc = self.kin.camera_rotation(st.pan, st.tilt)
        p, R_wt = self.target_pose_world()
        truth = self.truth_for(R_wc.T @ R_wt, R_wc.T @ p)
        img = np.zeros((self.cfg.height, self.cfg.width, 3), np.uint8)
        cv2.fillConvexPoly(img, np.round(truth.corners).astype(np.int32), (255, 255, 255))
        return self._frame(img, truth)


def test_a_user_rig_gets_camera_actuator_clock_and_truth_from_simrig():
    rig = FlatRig(FlatConfig(width=160, height=120, physics_dt=0.01,
                             trajectory={"type": "static", "position": [3.0, 0.2, 0.0]}),
                  BuildContext())
    cam, act = rig.camera(), rig.actuator()
    assert isinstance(cam, SimCamera) and isinstance(act, SimActuator)
    cam.configure()  # configures the rig
    act.configure()
    cam.activate()
    act.activate()
    rig.advance_to(10.0)  # the first call fixes the origin: world time 0
    f0 = cam.read()
    assert f0.seq == 1 and f0.stamp_ns == 10_000_000_000 and rig.t == 0.0
    assert f0.truth is not None and f0.truth.centroid[0] < -5  # left of centre (y > 0)
    act.command(JointRates(0.5, 0.0))  # positive pan turns the camera left, onto it
    rig.advance_to(10.1)
    assert rig.steps == 10 and rig.t == pytest.approx(0.1)
    assert act.state().pan == pytest.approx(0.05, rel=0.05)
    f1 = cam.read()
    assert f1.seq == 2 and f1.truth.centroid[0] > f0.truth.centroid[0]
    m = cv2.moments(cv2.cvtColor(f1.image, cv2.COLOR_BGR2GRAY), binaryImage=True)
    assert m["m10"] / m["m00"] - f1.intrinsics.cx == pytest.approx(f1.truth.centroid[0], abs=1)
    act.deactivate()
    assert rig.joints.cmd.tolist() == [0.0, 0.0]  # deactivate commanded zero

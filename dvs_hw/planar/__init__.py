"""Planar scene backend (pure numpy/OpenCV), registered as rig plugin ``planar``."""

from .rig import KinematicJoints, PlanarActuator, PlanarCamera, PlanarConfig, PlanarRig

__all__ = ["KinematicJoints", "PlanarActuator", "PlanarCamera", "PlanarConfig", "PlanarRig"]

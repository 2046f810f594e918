"""Local OpenCV capture camera for dvs-hw (registered as camera plugin ``opencv``)."""

from .camera import EndOfStream, OpenCVCamera, OpenCVCameraConfig

__all__ = ["EndOfStream", "OpenCVCamera", "OpenCVCameraConfig"]

"""Zenoh network camera for dvs-hw: the ``zenoh`` camera plugin, the frame publisher
(``dvs-hw camera-publish``) and the wire format. The only package of the project importing
zenoh."""

from .camera import StaleFrameError, ZenohCamera, ZenohCameraConfig
from .publisher import FramePublisher, RigBridge
from .session import SessionConfig
from .wire import Encoding, FrameHeader, StampClock, WireError, decode_frame, encode_frame

__all__ = ["Encoding", "FrameHeader", "FramePublisher", "RigBridge", "SessionConfig",
           "StaleFrameError", "StampClock", "WireError", "ZenohCamera", "ZenohCameraConfig",
           "decode_frame", "encode_frame"]

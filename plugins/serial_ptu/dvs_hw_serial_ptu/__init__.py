"""Serial pan-tilt units for dvs-hw: FLIR/Directed Perception PTU ASCII and Pelco-D actuators,
with byte-faithful emulators on pseudo-terminals or TCP sockets. pyserial is imported here only.
"""

__version__ = "0.1.0"

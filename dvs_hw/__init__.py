"""dvs-hw: depth-invariant visual servoing of a pan-tilt camera, with plugin backends.

The core (this package) holds the interfaces, the controller, the loop, the safety layer and the
config; it imports no backend library. Backends are plugins found through entry points.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dvs-hw")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

"""SAPIEN 3 simulated rig for dvs-hw, registered as rig plugin ``sapien`` (``dvs_hw.rigs``).

The only package of the project that imports ``sapien``. Import :mod:`.rig` for the rig; it
selects the Vulkan driver first (:mod:`.vulkan`), so nothing here imports sapien on its own.
"""

__all__ = ["rig", "vulkan"]

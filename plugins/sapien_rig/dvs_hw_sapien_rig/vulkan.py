"""Vulkan device selection for SAPIEN, applied before ``sapien`` is imported.

SAPIEN 3 renders through Vulkan. Two failure modes matter (DESIGN.md section 7):

- no Vulkan device at all (Debian 12 without a GPU, or with bookworm's Mesa 22.3, which lacks
  ``VK_KHR_external_semaphore_fd``): SAPIEN says "failed to find a rendering device"; the fix is
  lavapipe from bookworm-backports, which ``tools/setup_vulkan.sh`` installs;
- ``nvidia-smi`` exists but Vulkan has no NVIDIA ICD (a container with the compute driver only):
  SAPIEN then forces its own NVIDIA ICD file, which finds nothing. Pointing
  ``VK_ICD_FILENAMES`` at lavapipe's ICD there makes it render on the CPU.

``python -m dvs_hw_sapien_rig.vulkan`` probes rendering in this process and exits 0 when it
works (``tools/setup_vulkan.sh`` runs it in a subprocess with a timeout).
"""

from __future__ import annotations

import glob
import os
import shutil
import sys

from dvs_hw.interfaces import DeviceError

ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")

FIX = ("Fix: run `make setup` (it calls tools/setup_vulkan.sh, which installs Mesa's lavapipe "
       "CPU Vulkan driver >= 24.3 from bookworm-backports on Debian 12), or by hand as root: "
       "add the suite bookworm-backports (component main) to apt's sources, then `apt-get update "
       "&& apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1`. On a GPU "
       "machine install the vendor's Vulkan driver (vulkaninfo must list the device).")


class NoRenderDevice(DeviceError):
    """SAPIEN found no Vulkan device to render with; the message says how to get one."""


def _icd_files(pattern: str) -> list[str]:
    return sorted(f for d in ICD_DIRS for f in glob.glob(os.path.join(d, pattern)))


def lavapipe_icd() -> str | None:
    """Path of lavapipe's ICD file, if Mesa's Vulkan drivers are installed."""
    files = _icd_files("lvp_icd*.json")
    native = [f for f in files if os.uname().machine in f]
    found = native or files
    return found[0] if found else None


def choose_icd() -> str | None:
    """Set ``VK_ICD_FILENAMES`` to lavapipe where SAPIEN would otherwise force a missing NVIDIA
    ICD; returns the value set, or None when nothing needed changing. Idempotent."""
    if os.environ.get("VK_ICD_FILENAMES"):
        return None
    if shutil.which("nvidia-smi") is None or _icd_files("nvidia_icd*.json"):
        return None
    lvp = lavapipe_icd()
    if lvp is None:
        return None
    os.environ["VK_ICD_FILENAMES"] = lvp
    return lvp


def no_device_error(cause: BaseException | str) -> NoRenderDevice:
    icd = os.environ.get("VK_ICD_FILENAMES")
    where = f" (VK_ICD_FILENAMES={icd})" if icd else ""
    return NoRenderDevice(f"SAPIEN cannot render: {cause}{where}. {FIX}")


def probe(width: int = 32, height: int = 24) -> str:
    """Create a scene and a camera and take one picture; returns the device's name.

    Raises :class:`NoRenderDevice` with the fix when no rendering device exists."""
    choose_icd()
    import sapien

    try:
        system = sapien.render.RenderSystem()
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), system])
        cam = scene.add_camera("probe", width, height, 1.0, 0.1, 10.0)
        scene.update_render()
        cam.take_picture()
        img = cam.get_picture("Color")
    except RuntimeError as e:
        raise no_device_error(e) from e
    if img.shape[:2] != (height, width):
        raise no_device_error(f"probe picture has shape {img.shape}, expected {height}x{width}")
    return str(system.device.name)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        name = probe()
    except NoRenderDevice as e:
        if "--quiet" not in argv:
            print(e, file=sys.stderr)
        return 1
    if "--quiet" not in argv:
        print(f"SAPIEN renders on: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

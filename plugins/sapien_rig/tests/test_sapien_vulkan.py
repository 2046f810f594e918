"""Vulkan device selection and the no-device error (pure logic: no rendering needed)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from dvs_hw_sapien_rig import vulkan

from dvs_hw.interfaces import DeviceError


@pytest.fixture
def icd_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(vulkan, "ICD_DIRS", (str(tmp_path),))
    monkeypatch.delenv("VK_ICD_FILENAMES", raising=False)
    return tmp_path


def test_nvidia_smi_without_nvidia_icd_points_vulkan_at_lavapipe(
        icd_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lvp = icd_dir / f"lvp_icd.{os.uname().machine}.json"
    lvp.write_text("{}")
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/nvidia-smi")
    assert vulkan.choose_icd() == str(lvp)
    assert os.environ["VK_ICD_FILENAMES"] == str(lvp)
    assert vulkan.choose_icd() is None  # idempotent: already set, left alone


def test_nothing_changes_with_an_nvidia_icd_or_without_nvidia_smi(
        icd_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (icd_dir / "lvp_icd.x86_64.json").write_text("{}")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert vulkan.choose_icd() is None  # no NVIDIA tools: the loader finds lavapipe itself
    (icd_dir / "nvidia_icd.json").write_text("{}")
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/nvidia-smi")
    assert vulkan.choose_icd() is None  # a real NVIDIA Vulkan driver: GPU rendering
    assert "VK_ICD_FILENAMES" not in os.environ


def test_user_setting_is_respected(icd_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (icd_dir / "lvp_icd.x86_64.json").write_text("{}")
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/nvidia-smi")
    monkeypatch.setenv("VK_ICD_FILENAMES", "/somewhere/my_icd.json")
    assert vulkan.choose_icd() is None
    assert os.environ["VK_ICD_FILENAMES"] == "/somewhere/my_icd.json"


def test_no_device_error_names_the_fix() -> None:
    e = vulkan.no_device_error("failed to find a rendering device")
    assert isinstance(e, DeviceError)
    msg = str(e)
    assert "failed to find a rendering device" in msg
    assert "make setup" in msg and "tools/setup_vulkan.sh" in msg
    assert "bookworm-backports" in msg and "mesa-vulkan-drivers" in msg


def test_config_rejects_bad_joint_limits() -> None:
    from dvs_hw_sapien_rig.rig import SapienConfig
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="min_deg < "):
        SapienConfig.model_validate({"joints": {"pan_min_deg": 10, "pan_max_deg": -10}})
    with pytest.raises(ValidationError, match="outside the joint limits"):
        SapienConfig.model_validate({"joints": {"tilt_max_deg": 20, "initial_deg": [0, 30]}})
    with pytest.raises(ValidationError, match="extra"):
        SapienConfig.model_validate({"widht": 320})

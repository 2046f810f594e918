"""The full loop through serial bytes: planar rig camera -> tracker -> controller -> FLIR PTU
ASCII on a pty -> emulator -> the rig's joints -> image."""

from __future__ import annotations

from pathlib import Path

import pytest

from dvs_hw import registry
from dvs_hw.app import run_loop
from dvs_hw.config import load_config
from dvs_hw.context import BuildContext
from dvs_hw.record import read_record
from dvs_hw.types import JointRates

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "ptu-emulated.yaml"


def _run(tmp_path, *overrides, duration=None):
    cfg = load_config(CONFIG, ["loop.progress=false", f"record.path={tmp_path}/r.mcap",
                               f"record.summary={tmp_path}/s.json", *overrides])
    return run_loop(cfg, duration_s=duration)


def _events(tmp_path):
    return [m for topic, _, m in read_record(tmp_path / "r.mcap") if topic == "/event"]


def test_closed_loop_through_serial_keeps_the_target_centred(tmp_path):
    # simulated clock: lockstep and deterministic, the actuator does its I/O synchronously
    s = _run(tmp_path, "loop.clock=sim", duration=6.0)
    assert s["exit"]["code"] == 0
    assert s["plugins"]["actuator"] == "flir_ptu"
    err = s["tracking"]["centroid_error_px"]
    assert s["tracking"]["lost"] == 0
    assert err["rms"] < 20.0 and err["max"] < 30.0  # of a 320x240 image
    act = s["devices"]["actuator"]
    assert act["speed_commands"] > 100 and act["polls"] > 100
    assert act["faults"] == 0 and act["last_written"] == "H"
    kinds = [e["kind"] for e in _events(tmp_path)]
    assert "ptu_emulator" in kinds and "ptu_ready" in kinds and "ptu_halt" in kinds


def test_wrong_pan_sign_loses_the_target(tmp_path):
    """The serial path really is what moves the camera: a flipped sign diverges."""
    s = _run(tmp_path, "loop.clock=sim", "actuator.pan_sign=-1", duration=4.0)
    assert s["tracking"]["centroid_error_px"]["max"] > 60.0


def test_rehearsal_config_on_the_wall_clock(tmp_path):
    s = _run(tmp_path, duration=2.5)
    assert s["clock"] == "wall" and s["exit"]["code"] == 0
    assert s["tracking"]["centroid_error_px"]["rms"] < 20.0
    act = s["devices"]["actuator"]
    assert act["faults"] == 0 and act["speed_commands"] > 30


def test_transient_faults_mid_run_are_counted_in_the_summary(tmp_path):
    s = _run(tmp_path, "loop.clock=sim",
             'actuator.emulator.faults=["garbage@60", "silence@90", "error@120"]', duration=6.0)
    assert s["exit"]["code"] == 0
    act = s["devices"]["actuator"]
    assert act["garbled"] >= 1 and act["timeouts"] >= 1 and act["unit_errors"] >= 1
    assert act["retries"] >= 3 and act["faults"] == 0
    assert s["tracking"]["centroid_error_px"]["rms"] < 20.0
    assert sum(e["kind"] == "ptu_retry" for e in _events(tmp_path)) >= 3


@pytest.mark.parametrize("clock", ["sim", "wall"])
def test_unplug_mid_run_leaves_a_complete_record_and_a_halt_last(tmp_path, clock):
    s = _run(tmp_path, f"loop.clock={clock}", 'actuator.emulator.faults=["disconnect@100"]',
             duration=10.0)
    assert s["exit"]["code"] != 0 and "unplugged" in s["exit"]["reason"]
    assert s["duration_s"] < 9.0
    act = s["devices"]["actuator"]
    assert act["faults"] == 1 and act["last_written"].startswith("H")
    assert (tmp_path / "s.json").exists()
    events = _events(tmp_path)  # the record closed properly: it reads back
    kinds = [e["kind"] for e in events]
    assert "ptu_fault" in kinds and "fault" in kinds and kinds[-1] == "stop"


@pytest.mark.parametrize("name, protocol, baud", [("ptu-flir.yaml", "flir", 9600),
                                                  ("ptu-pelco.yaml", "pelco", 2400)])
def test_real_unit_templates_drive_a_unit_on_the_overridden_port(serve, closing, name, protocol,
                                                                 baud):
    _, srv = serve(protocol, baud=baud)
    cfg = load_config(CONFIG.parent / name, [f"actuator.port={srv.url}"])
    pc = cfg.plugin_config("actuator")
    assert pc.port == srv.url and pc.baud == baud
    kinds: list[str] = []
    ctx = BuildContext(emit=lambda kind, msg, data: kinds.append(kind))
    a = closing(registry.load("actuator", pc.plugin)(pc, ctx))
    a.configure()
    assert "ptu_rate_budget" not in kinds  # the templates fit their own baud rates
    assert a.budget["utilisation"] <= 0.9
    if protocol == "flir":
        assert a.limits.pan_rate_max == 1.5  # max_rate below the unit's PU
        assert a.limits.tilt_max > 0.8 > 0.6 > -a.limits.tilt_min  # tilt_sign -1 flips TN/TX
    a.activate()
    a.command(JointRates(0.0, 0.0))
    a.deactivate()
    assert a.history[-1] in ("H", "STOP")


@pytest.mark.slow
@pytest.mark.sapien
def test_closed_loop_through_serial_on_the_sapien_rig(tmp_path):
    pytest.importorskip("dvs_hw_sapien_rig")
    s = _run(tmp_path, "rig.plugin=sapien", "loop.clock=sim", duration=3.0)
    assert s["exit"]["code"] == 0 and s["tracking"]["lost"] == 0
    assert s["tracking"]["centroid_error_px"]["rms"] < 20.0
    assert s["devices"]["actuator"]["speed_commands"] > 50

"""Closed loops through the Zenoh camera: the planar rig's camera published over Zenoh, the
rig's actuator in the loop (configs/zenoh-sim.yaml); and a killed publisher mid-run, which the
loop's watchdog must answer with a zero-rate hold."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from dvs_hw.app import build_devices, run_loop
from dvs_hw.clock import WallClock
from dvs_hw.config import load_config, parse_config
from dvs_hw.context import BuildContext

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "zenoh-sim.yaml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


QUIET = ["record.path=null", "record.summary=null", "loop.progress=false"]


@pytest.mark.parametrize("encoding", ["bgr8", "jpeg"])
def test_zenoh_sim_config_closes_the_loop(encoding: str) -> None:
    port = free_port()
    over = [*QUIET, "loop.duration_s=3", f"camera.session.listen=[tcp/127.0.0.1:{port}]",
            f"camera.rig_publisher.encoding={encoding}"]
    net = run_loop(load_config(CONFIG, over))
    assert net["exit"]["code"] == 0, net["exit"]
    assert net["ticks"] == 90 and net["tracking"]["frames"] == 90
    assert net["tracking"]["no_frame"] == 0 and net["tracking"]["lost"] == 0
    cam = net["devices"]["camera"]
    assert cam["received"] >= 90 and cam["undecodable"] == 0 and cam["dropped"] == 0
    assert cam["publisher_lost"] == 0
    assert net["tracking"]["reference"] == "ground truth"
    # the same run with the rig's own camera: lockstep makes them comparable frame by frame
    local = run_loop(load_config(CONFIG, [*QUIET, "loop.duration_s=3", "camera=null"]))
    e_net, e_loc = net["tracking"]["centroid_error_px"], local["tracking"]["centroid_error_px"]
    if encoding == "bgr8":  # raw frames are bit-identical: so is the run
        assert e_net == e_loc
    else:
        assert e_net["rms"] == pytest.approx(e_loc["rms"], rel=0.1)
    assert e_net["max"] < 30


def test_killed_publisher_loop_holds_actuator(tmp_path: Path) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    data = yaml.safe_load(CONFIG.read_text())
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump({"rig": data["rig"]}))
    data["camera"] = {"plugin": "zenoh", "key": "test/loop", "session": {"listen": [ep]},
                      "lost_after_s": 0.3, "first_frame_timeout_s": 30.0}
    data["loop"].update(clock="wall", duration_s=3.0, frame_timeout_s=0.1, progress=False)
    data["safety"] = {**data.get("safety", {}), "frame_timeout_s": 0.2}
    data["template"] = {"source": "rig"}
    data["record"] = {"path": None, "summary": None}
    cfg = parse_config(data, str(tmp_path / "run.yaml"))
    events: list[str] = []
    ctx = BuildContext(clock=WallClock(), config_dir=tmp_path,
                       emit=lambda kind, msg, d: events.append(kind))
    devs = build_devices(cfg, ctx)
    pub = subprocess.Popen([sys.executable, "-m", "dvs_hw_zenoh_camera.publisher", "--source",
                            "rig:planar", "--rig-config", str(rig_file), "--rate", "30",
                            "--key", "test/loop", "--connect", ep],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed: dict[str, Any] = {}

    def killer() -> None:  # once the loop has run on frames for a while, kill the camera
        end = time.monotonic() + 60
        while time.monotonic() < end and len(devs.actuator.commands) < 30:  # type: ignore[attr-defined]
            time.sleep(0.02)
        killed["at_command"] = len(devs.actuator.commands)  # type: ignore[attr-defined]
        pub.kill()

    t = threading.Thread(target=killer, daemon=True)
    try:
        t.start()
        summary = run_loop(cfg, devices=devs, clock=ctx.clock)
    finally:
        pub.kill()
        pub.wait(timeout=10)
        t.join(timeout=5)
    assert summary["exit"]["code"] == 0, summary["exit"]
    assert "at_command" in killed, "the loop never ran on frames"
    cmds = devs.actuator.commands  # type: ignore[attr-defined]
    before = cmds[:killed["at_command"]]
    assert any(not c.is_zero() for c in before), "the loop was servoing before the kill"
    assert summary["tracking"]["no_frame"] > 0
    assert summary["safety_events"].get("watchdog", 0) >= 1
    assert all(c.is_zero() for c in cmds[-5:]), "the actuator holds once frames stop"
    assert summary["last_command"] == {"pan": 0.0, "tilt": 0.0}
    cam = summary["devices"]["camera"]
    assert cam["publisher_lost"] >= 1 and cam["stream_lost"] >= 1
    assert "camera.publisher_lost" in events and "camera.stream_lost" in events


def test_zenoh_sim_on_the_wall_clock_free_running_publisher() -> None:
    """``--set loop.clock=wall``: the bridge publishes on its own thread at rate_hz; frames are
    stamped at capture on the loop's clock (a stamp of the rig's last step, or 0 before the
    first, would trip the watchdog)."""
    port = free_port()
    over = [*QUIET, "loop.clock=wall", "loop.duration_s=1.5", "loop.trigger=frame",
            f"camera.session.listen=[tcp/127.0.0.1:{port}]"]
    s = run_loop(load_config(CONFIG, over))
    assert s["exit"]["code"] == 0, s["exit"]
    assert s["clock"] == "wall" and s["tracking"]["frames"] >= 10
    assert s["safety_events"].get("watchdog", 0) == 0
    assert 0 <= s["latency_ms"]["p99"] < 1000, "capture stamps are on the loop's clock"
    assert s["devices"]["camera"]["publisher_alive"] is True  # stats taken before close

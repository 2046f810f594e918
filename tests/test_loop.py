"""Loop behaviour on the planar backend: overruns, faults, safe stop, closed loop."""

from __future__ import annotations

import json
import math

import pytest

from dvs_hw.app import build_devices, run_loop
from dvs_hw.clock import SimClock
from dvs_hw.config import parse_config
from dvs_hw.context import BuildContext
from dvs_hw.loop import EXIT_ABORT, EXIT_FAULT
from dvs_hw.record import read_record


def _devices(cfg, clock):
    return build_devices(cfg, BuildContext(clock=clock))


def test_overruns_counted_and_skipped_on_simulated_clock(base_cfg):
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    period = 1 / 30
    orig = dev.tracker.on_update
    calls = {"n": 0}

    def slow_update(frame):
        calls["n"] += 1
        if calls["n"] == 10:
            clock._t += 2.5 * period  # this tick takes 2.5 periods
        if calls["n"] == 20:
            clock._t += 3.5 * period
        return orig(frame)

    dev.tracker.on_update = slow_update
    s = run_loop(cfg, duration_s=1.0, devices=dev, clock=clock)
    assert s["overruns"] == 1 + 2
    # no burst of catch-up ticks: 30 deadlines in 1 s, minus the 3 skipped
    assert s["ticks"] == 30 - 3
    assert s["exit"]["code"] == 0


def test_plugin_exception_stops_safely_and_keeps_the_record(base_cfg, tmp_path):
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    n = {"i": 0}
    orig = dev.tracker.on_update

    def broken(frame):
        n["i"] += 1
        if n["i"] == 15:
            raise RuntimeError("tracker exploded")
        return orig(frame)

    dev.tracker.on_update = broken
    rec = tmp_path / "r.mcap"
    s = run_loop(cfg, duration_s=5.0, devices=dev, clock=clock, record_path=str(rec),
                 summary_path=str(tmp_path / "s.json"))
    assert s["exit"]["code"] == EXIT_FAULT
    assert "tracker exploded" in s["exit"]["reason"]
    assert s["last_command"] == {"pan": 0.0, "tilt": 0.0}
    msgs = list(read_record(rec))
    cmds = [m for t, _, m in msgs if t == "/command/safe"]
    assert cmds[-1]["pan"] == 0.0 and cmds[-1]["tilt"] == 0.0 and cmds[-1]["active"] == ["stop"]
    kinds = [m["kind"] for t, _, m in msgs if t == "/event"]
    assert "fault" in kinds and kinds[-1] == "stop"
    assert dev.actuator.lifecycle.value == "closed"
    assert (tmp_path / "s.json").exists()


def test_actuator_fault_ends_with_joints_stopped(base_cfg):
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    dev.actuator.fail_after = 10
    s = run_loop(cfg, duration_s=5.0, devices=dev, clock=clock)
    assert s["exit"]["code"] == EXIT_FAULT
    assert "injected fault" in s["exit"]["reason"]
    assert dev.rig.joints.cmd.tolist() == [0.0, 0.0]  # deactivate reached the joints


def test_target_lost_abort(base_cfg):
    base_cfg["rig"]["trajectory"] = {"type": "static", "position": [3.0, 0.0, 5.0]}  # out of view
    base_cfg["safety"] = {"on_lost": "abort", "lost_abort_s": 0.5}
    s = run_loop(parse_config(base_cfg), duration_s=5.0)
    assert s["exit"]["code"] == EXIT_ABORT
    assert s["safety_events"]["target_lost"] == 1
    assert s["duration_s"] < 1.0


def test_closed_loop_planar_keeps_target_centred(base_cfg, tmp_path):
    base_cfg["rig"].update(width=320, height=240,
                           trajectory={"type": "approach_recede", "period_s": 20.0})
    base_cfg["tracker"] = {"plugin": "threshold"}
    rec = tmp_path / "run.mcap"
    s = run_loop(parse_config(base_cfg), duration_s=20.0, record_path=str(rec))
    tr = s["tracking"]
    assert tr["lost"] == 0 and tr["frames"] == 600
    assert tr["centroid_error_px"]["max"] < 25.0  # of a 160 px half-width
    assert tr["tracker_error_px"]["max"] < 2.0
    assert s["alpha"]["max"] == pytest.approx(9.0, rel=0.05)  # (3 m / 1 m)^2 at the nearest
    topics = {t for t, _, _ in read_record(rec)}
    assert {"/tick", "/track", "/command/raw", "/command/safe", "/joint_state", "/truth",
            "/event", "/stats"} <= topics


def test_target_motion_without_control_drifts(base_cfg):
    """The same run with a tiny gain: the error grows, so the bound above is the controller's."""
    base_cfg["rig"].update(width=320, height=240,
                           trajectory={"type": "approach_recede", "period_s": 20.0})
    base_cfg["controller"]["k0"] = 0.01
    s = run_loop(parse_config(base_cfg), duration_s=8.0)
    assert s["tracking"]["centroid_error_px"]["max"] > 45.0


def test_snapshots_and_frames(base_cfg, tmp_path):
    base_cfg["record"] = {"path": str(tmp_path / "r.mcap"), "summary": None, "snapshots": 3,
                          "snapshot_dir": str(tmp_path / "snaps"), "frames_every": 10}
    s = run_loop(parse_config(base_cfg), duration_s=1.0)
    assert len(s["snapshots"]) == 3
    frames = [m for t, _, m in read_record(tmp_path / "r.mcap") if t == "/frame"]
    assert len(frames) == 3 and frames[0]["format"] == "jpeg"


def test_fixed_rate_on_sim_clock_is_deterministic(base_cfg):
    base_cfg["rig"]["trajectory"] = {"type": "lateral_sweep", "amplitude": 0.5}
    a = run_loop(parse_config(base_cfg), duration_s=2.0)["tracking"]["centroid_error_px"]
    b = run_loop(parse_config(base_cfg), duration_s=2.0)["tracking"]["centroid_error_px"]
    assert a == b and math.isfinite(a["rms"])


def test_paper_claim_near_far_ratio(tmp_path):
    """Fig. 6: same K0 at 3 m; the depth-invariant law's near/far error ratio stays near 1."""
    import subprocess
    import sys
    from pathlib import Path

    tool = Path(__file__).resolve().parents[1] / "tools" / "exp_depth_invariance.py"
    r = subprocess.run([sys.executable, str(tool), "--out", str(tmp_path / "fig6")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["depth_invariant"]["ratio"] < 1.5
    assert res["constant"]["ratio"] > 2.5
    assert res["depth_invariant"]["lost"] == 0 and res["constant"]["lost"] == 0
    assert (tmp_path / "fig6.csv").exists()


def test_frame_triggered_on_wall_clock_follows_the_camera(base_cfg):
    base_cfg["rig"]["frame_rate_hz"] = 50.0
    base_cfg["loop"].update(clock="wall", trigger="frame", rate_hz=1000)
    s = run_loop(parse_config(base_cfg), duration_s=1.0)
    # one tick per frame: the camera's 50 Hz, not the nominal 1 kHz
    assert 40 <= s["ticks"] <= 51
    assert s["rate_hz"]["achieved"] == pytest.approx(50.0, rel=0.1)
    assert s["tracking"]["lost"] == 0


def test_configure_failure_names_the_plugin(base_cfg, tmp_path):
    base_cfg["rig"]["texture"] = str(tmp_path / "missing.png")
    s = run_loop(parse_config(base_cfg), duration_s=1.0)
    assert s["exit"]["code"] == EXIT_FAULT
    assert s["exit"]["reason"].startswith("rig plugin 'planar' failed to configure: "
                                          "FileNotFoundError: texture")


def test_reacquire_policy_resets_tracker_after_loss(base_cfg):
    base_cfg["rig"]["trajectory"] = {"type": "waypoints", "points": [
        {"t": 0.0, "position": [3.0, 0.0, 0.0]}, {"t": 0.5, "position": [3.0, 0.0, 0.0]},
        {"t": 0.55, "position": [3.0, 0.0, 9.0]}, {"t": 2.0, "position": [3.0, 0.0, 9.0]},
        {"t": 2.05, "position": [3.0, 0.3, 0.0]}]}
    base_cfg["tracker"] = {"plugin": "threshold"}
    base_cfg["safety"] = {"reset_after_s": 0.5}
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    resets = []
    dev.tracker.reset = lambda: resets.append(clock.now())
    s = run_loop(cfg, duration_s=3.0, devices=dev, clock=clock)
    assert len(resets) == 1 and 1.0 <= resets[0] <= 1.2  # lost at ~0.55 s, reset 0.5 s later
    assert s["safety_events"]["target_lost"] == 1
    assert s["tracking"]["lost"] > 30
    assert s["last_command"] is not None

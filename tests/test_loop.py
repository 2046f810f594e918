"""Loop behaviour on the planar backend: overruns, faults, safe stop, closed loop."""

from __future__ import annotations

import itertools
import json
import math
import time

import numpy as np
import pytest

from dvs_hw.app import build_devices, run_loop
from dvs_hw.clock import SimClock
from dvs_hw.config import parse_config
from dvs_hw.context import BuildContext
from dvs_hw.loop import EXIT_ABORT, EXIT_FAULT
from dvs_hw.record import read_record


def _devices(cfg, clock):
    return build_devices(cfg, BuildContext(clock=clock))


@pytest.mark.parametrize(("stall", "missed"), [(0.5, 0), (1.5, 1), (1.9, 1), (2.5, 2),
                                               (3.5, 3)])
def test_overruns_counted_and_skipped_on_simulated_clock(base_cfg, stall, missed):
    """A tick that takes ``stall`` periods skips every deadline it ran past: the next tick
    runs at the next deadline still ahead, never as a catch-up burst."""
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    period = 1 / 30
    orig = dev.tracker.on_update
    starts = []
    calls = {"n": 0}

    def slow_update(frame):
        calls["n"] += 1
        starts.append(clock.now())
        if calls["n"] == 10:
            clock._t += stall * period  # this tick takes `stall` periods
        return orig(frame)

    dev.tracker.on_update = slow_update
    s = run_loop(cfg, duration_s=1.0, devices=dev, clock=clock)
    assert s["overruns"] == missed
    assert s["ticks"] == 30 - missed
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert min(gaps) >= period - 1e-9  # no two ticks closer than one period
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
    assert dev.actuator.commands[-1].is_zero()  # what the device got, not just the record
    assert dev.rig.joints.cmd.tolist() == [0.0, 0.0]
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
    msgs = list(read_record(rec))
    topics = {t for t, _, _ in msgs}
    assert {"/tick", "/track", "/command/raw", "/command/safe", "/joint_state", "/truth",
            "/event", "/stats"} <= topics
    # the truth carries the target's pose: its depth is the pose's z, alpha = (z0/z)^2
    truth = [m for t, _, m in msgs if t == "/truth"]
    assert len(truth) == 600
    for m in truth[::50]:
        T = np.asarray(m["target_pose_cam"])
        assert T.shape == (4, 4) and np.asarray(m["H"]).shape == (3, 3)
        assert T[2, 3] == pytest.approx(m["depth"]) and m["alpha"] == pytest.approx(
            (3.0 / T[2, 3]) ** 2)


def test_target_motion_without_control_drifts(base_cfg):
    """The same run with a tiny gain: the error grows, so the bound above is the controller's."""
    base_cfg["rig"].update(width=320, height=240,
                           trajectory={"type": "approach_recede", "period_s": 20.0})
    base_cfg["controller"]["k0"] = 0.01
    s = run_loop(parse_config(base_cfg), duration_s=8.0)
    assert s["tracking"]["centroid_error_px"]["max"] > 45.0


def test_snapshots_frames_and_video(base_cfg, tmp_path):
    import cv2

    base_cfg["record"] = {"path": str(tmp_path / "r.mcap"), "summary": None, "snapshots": 3,
                          "snapshot_dir": str(tmp_path / "snaps"), "frames_every": 10,
                          "video": str(tmp_path / "{name}.mp4")}
    s = run_loop(parse_config(base_cfg), duration_s=1.0)
    assert len(s["snapshots"]) == 3
    assert s["video"] == str(tmp_path / "test.mp4")
    cap = cv2.VideoCapture(s["video"])
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 30
    ok, img = cap.read()
    assert ok and img.shape == (120, 160, 3)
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
    assert 30 <= s["ticks"] <= 51  # a loaded CI machine may drop a few frames
    assert s["rate_hz"]["achieved"] == pytest.approx(50.0, rel=0.25)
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
    # re-acquired after the reset: tracked again at the new place until the end
    assert s["tracking"]["frames"] - s["tracking"]["lost"] > 15 + 25


def test_camera_stall_reuses_last_track_then_watchdog_stops(base_cfg):
    """Frames stop arriving: reads never block past half a period, the loop acts on the last
    track until the frame is older than safety.frame_timeout_s, then the watchdog zeroes."""
    base_cfg["rig"]["trajectory"] = {"type": "lateral_sweep", "amplitude": 0.5}
    base_cfg["safety"] = {"frame_timeout_s": 0.3}
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    orig = dev.camera.on_read
    timeouts = []

    def stalling_read(timeout):
        timeouts.append(timeout)
        if clock.now() > 1.0:
            raise TimeoutError("no frame")
        return orig(timeout)

    dev.camera.on_read = stalling_read
    s = run_loop(cfg, duration_s=2.0, devices=dev, clock=clock)
    assert max(timeouts[1:]) <= 0.5 / 30 + 1e-9  # never waits past the period
    cmds = dev.actuator.commands
    by_t = list(zip([i / 30 for i in range(len(cmds))], cmds, strict=False))
    moving_after_stall = [c for t, c in by_t if 1.0 < t < 1.25]
    assert moving_after_stall and not all(c.is_zero() for c in moving_after_stall)
    assert all(c.is_zero() for t, c in by_t if t > 1.4)
    assert s["safety_events"]["watchdog"] == 1
    assert s["tracking"]["no_frame"] >= 25


def test_frame_mode_bounds_position_by_the_frame_interval(base_cfg):
    """Frame-triggered at 1 kHz nominal with a 50 Hz camera: each command lasts a frame
    interval, so the position bound must use it, not 1 ms, or the joint overshoots."""
    import math as m

    base_cfg["rig"].update(frame_rate_hz=50.0, joints={"lag_s": 0.0, "accel_max": 1000.0},
                           trajectory={"type": "static", "position": [3.0, -1.0, 0.0]})
    base_cfg["loop"].update(clock="wall", trigger="frame", rate_hz=1000)
    base_cfg["controller"].update(k0=8.0, k_max=100.0)
    base_cfg["safety"] = {"soft_limits_deg": [-5, 5, -20, 20], "limit_margin_deg": 0.0,
                          "accel_max": [1000.0, 1000.0]}
    cfg = parse_config(base_cfg)
    clock = __import__("dvs_hw.clock", fromlist=["WallClock"]).WallClock()
    dev = _devices(cfg, clock)
    states = []
    orig = dev.actuator.on_state

    times = []

    def spy():
        st = orig()
        states.append(st.pan)
        times.append(time.monotonic())
        return st

    dev.actuator.on_state = spy
    s = run_loop(cfg, duration_s=1.5, devices=dev, clock=clock)
    assert s["exit"]["code"] == 0
    # The bound holds for commands that last no longer than the recent frame intervals. A
    # scheduling stall on a loaded machine lasts longer; it may carry the joint past the
    # limit by at most the rate cap times the excess: that much is the machine, not the bound.
    gaps = np.diff(times)
    excess = max([0.0] + [g - max(gaps[max(0, i - 10):i]) for i, g in enumerate(gaps) if i])
    assert min(states) >= m.radians(-5) - 0.002 - 3.0 * excess
    assert min(states) < m.radians(-4.5)  # it did drive to the limit


def test_auto_template_from_first_frame_when_rig_has_no_view(base_cfg):
    cfg0 = parse_config(base_cfg)
    dev0 = _devices(cfg0, SimClock())
    dev0.rig.configure()
    corners = dev0.rig.template_view().corners.tolist()
    base_cfg["template"] = {"corners": corners, "z0": 3.0}
    base_cfg["tracker"] = {"plugin": "threshold"}
    cfg = parse_config(base_cfg)
    clock = SimClock()
    dev = _devices(cfg, clock)
    dev.rig.template_view = lambda: None  # a third-party rig without a template renderer
    s = run_loop(cfg, duration_s=0.5, devices=dev, clock=clock)
    assert s["exit"]["code"] == 0 and s["tracking"]["lost"] == 0
    assert s["alpha"]["max"] == pytest.approx(1.0, rel=0.03)


def test_frame_trigger_never_runs_faster_than_rate_hz(base_cfg):
    """A camera whose read() returns at once (no frame rate): rate_hz caps the loop."""
    base_cfg["loop"].update(clock="wall", trigger="frame", rate_hz=100)
    s = run_loop(parse_config(base_cfg), duration_s=1.0)
    # the cap is the check; the floor only shows it ran (uncapped it would run thousands)
    assert 30 <= s["ticks"] <= 101


def test_progress_in_a_log_is_a_line_per_5_s_of_run(base_cfg, capsys, monkeypatch):
    """stderr not a terminal (CI, ``| tee``): progress lines at t = 0, 5, 10 s, not per tick."""
    import dvs_hw.loop as loop_mod

    monkeypatch.setattr(loop_mod, "throttled", lambda _s: (lambda: True))  # every tick asks
    base_cfg["loop"].update(progress=True)
    s = run_loop(parse_config(base_cfg), duration_s=12.0)
    assert s["exit"]["code"] == 0
    import re

    times = [float(m.group(1)) for m in re.finditer(r"^t=\s*([\d.]+)/12 s",
                                                    capsys.readouterr().err, re.M)]
    assert times == pytest.approx([0.0, 5.0, 10.0], abs=0.05), times


def test_frame_trigger_on_the_sim_clock_says_it_runs_at_fixed_rate(base_cfg, tmp_path):
    base_cfg["loop"].update(trigger="frame", rate_hz=30)
    rec = tmp_path / "r.mcap"
    s = run_loop(parse_config(base_cfg), duration_s=1.0, record_path=str(rec))
    assert s["ticks"] == 30 and s["clock"] == "sim"
    events = [m for t, _, m in read_record(rec) if t == "/event"]
    assert any(e["kind"] == "config" and "fixed rate_hz" in e["message"] for e in events)

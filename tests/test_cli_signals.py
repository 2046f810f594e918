"""Ctrl-C and SIGTERM during a real `dvs-hw run`: readable record, zero command last."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import yaml

from dvs_hw.record import read_record


def _start(tmp_path, base_cfg):
    base_cfg["loop"].update(clock="wall", duration_s=60.0, rate_hz=50)
    base_cfg["rig"]["trajectory"] = {"type": "lateral_sweep", "amplitude": 0.5}
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(base_cfg))
    rec, summ = tmp_path / "r.mcap", tmp_path / "s.json"
    p = subprocess.Popen([sys.executable, "-m", "dvs_hw.cli", "run", str(cfg), "--record",
                          str(rec), "--summary", str(summ)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    return p, rec, summ


def _wait_for_ticks(rec: object, p: subprocess.Popen, timeout: float = 20.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if p.poll() is not None:
            raise AssertionError(f"run ended early: {p.communicate()}")
        if rec.exists() and rec.stat().st_size > 20_000:  # a few chunks written
            return
        time.sleep(0.1)
    time.sleep(0.5)


@pytest.mark.parametrize(("sig", "code", "name"), [(signal.SIGINT, 130, "SIGINT"),
                                                   (signal.SIGTERM, 143, "SIGTERM")])
def test_signal_leaves_complete_record_and_zero_command(tmp_path, base_cfg, sig, code, name):
    p, rec, summ = _start(tmp_path, base_cfg)
    try:
        _wait_for_ticks(rec, p)
        p.send_signal(sig)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == code, err
    assert f"{name} received" in out
    msgs = list(read_record(rec))  # a finished MCAP: summary and footer present
    cmds = [m for t, _, m in msgs if t == "/command/safe"]
    assert len(cmds) > 10
    assert cmds[-1] == {"pan": 0.0, "tilt": 0.0, "active": ["stop"]}
    events = [m["kind"] for t, _, m in msgs if t == "/event"]
    assert events[0] == "start" and events[-1] == "stop"
    stats = [m for t, _, m in msgs if t == "/stats"]
    assert stats and stats[-1]["exit"]["code"] == code
    s = json.loads(summ.read_text())
    assert s["exit"]["reason"] == f"{name} received" and s["ticks"] > 10


def test_sigusr1_prints_stats_on_demand(tmp_path, base_cfg):
    p, rec, _ = _start(tmp_path, base_cfg)
    try:
        _wait_for_ticks(rec, p)
        p.send_signal(signal.SIGUSR1)
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert "[stats] ticks=" in err and "capture=" in err
    assert p.returncode == 130


def test_second_ctrl_c_still_stops_safely(tmp_path, base_cfg):
    p, rec, summ = _start(tmp_path, base_cfg)
    try:
        _wait_for_ticks(rec, p)
        p.send_signal(signal.SIGINT)
        p.send_signal(signal.SIGINT)
        _out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    msgs = list(read_record(rec))
    events = [m for t, _, m in msgs if t == "/event"]
    assert events[-1]["kind"] == "stop" and events[-1]["data"]["zero_sent"] is True
    assert json.loads(summ.read_text())["last_command"] == {"pan": 0.0, "tilt": 0.0}

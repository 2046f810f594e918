"""Build a session from a :class:`RunConfig`, run it, write the record and the summary."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import registry
from .clock import Clock, SimClock, WallClock
from .config import PLUGIN_SECTIONS, ConfigError, RunConfig
from .context import BuildContext
from .interfaces import Camera, PanTiltActuator, Rig, Tracker
from .loop import Devices, LoopOutcome, ServoLoop
from .record import Recorder
from .stats import RunningStats

log = logging.getLogger("dvs_hw.app")


def choose_clock(cfg: RunConfig) -> Clock:
    """``auto``: simulated when a simulated rig provides both camera and actuator."""
    if cfg.loop.clock == "sim":
        rig_cls = registry.load("rig", cfg.rig.plugin) if cfg.rig is not None else None
        if rig_cls is None or not getattr(rig_cls, "simulated", False):
            raise ConfigError("loop.clock=sim needs a simulated rig (`rig:` planar or sapien): "
                              "real devices keep real time; use clock: wall or auto")
        return SimClock()
    if cfg.loop.clock == "wall":
        return WallClock()
    if cfg.rig is not None and cfg.camera is None and cfg.actuator is None:
        cls = registry.load("rig", cfg.rig.plugin)
        if getattr(cls, "simulated", False):
            return SimClock()
    return WallClock()


def build_devices(cfg: RunConfig, ctx: BuildContext) -> Devices:
    pcs = cfg.validate_plugins()
    rig: Rig | None = None
    if "rig" in pcs:
        rig = registry.build("rig", pcs["rig"].plugin, pcs["rig"], ctx)  # type: ignore[assignment]
        ctx.rig = rig
    camera: Camera = (registry.build("camera", pcs["camera"].plugin, pcs["camera"], ctx)  # type: ignore[assignment]
                      if "camera" in pcs else rig.camera())  # type: ignore[union-attr]
    actuator: PanTiltActuator = (
        registry.build("actuator", pcs["actuator"].plugin, pcs["actuator"], ctx)  # type: ignore[assignment]
        if "actuator" in pcs else rig.actuator())  # type: ignore[union-attr]
    tracker: Tracker = registry.build("tracker", pcs["tracker"].plugin, pcs["tracker"], ctx)  # type: ignore[assignment]
    return Devices(camera, actuator, tracker, rig)


def _expand(pattern: str | None, name: str, stamp: str) -> Path | None:
    if pattern is None:
        return None
    return Path(pattern.format(name=name, time=stamp))


def run_loop(cfg: RunConfig, duration_s: float | None = None, record_path: str | None = None,
             summary_path: str | None = None, devices: Devices | None = None,
             clock: Clock | None = None) -> dict[str, Any]:
    """Run one session; returns the summary (also written to ``summary_path``).

    ``devices``/``clock`` may be given by tests; otherwise they are built from ``cfg``.
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    rec_path = Path(record_path) if record_path else _expand(cfg.record.path, cfg.name, stamp)
    sum_path = Path(summary_path) if summary_path else _expand(cfg.record.summary, cfg.name,
                                                               stamp)
    clock = clock or choose_clock(cfg)
    recorder = Recorder(rec_path, clock.now_ns()) if rec_path else None
    loop: ServoLoop | None = None
    try:
        events: list[Any] = []

        def emit(kind: str, message: str, data: dict[str, Any]) -> None:
            if loop is not None:
                loop.event(kind, message, data)
            else:
                events.append((kind, message, data))

        cfg_dir = Path(cfg.source).resolve().parent if cfg.source else Path.cwd()
        ctx = BuildContext(clock=clock, config_dir=cfg_dir, emit=emit,
                           loop_rate_hz=cfg.loop.rate_hz)
        devs = devices or build_devices(cfg, ctx)
        loop = ServoLoop(cfg, devs, clock, recorder, duration_s)
        for kind, message, data in events:
            loop.event(kind, message, data)
        snap = _expand(cfg.record.snapshot_dir, cfg.name, stamp)
        if snap is not None:
            loop.set_snapshot_dir(snap)
        loop.video_path = _expand(cfg.record.video, cfg.name, stamp)
        outcome = loop.run()
        summary = make_summary(cfg, loop, outcome)
        if rec_path:
            summary["record"] = str(rec_path)
        if recorder is not None:
            recorder.write("/stats", clock.now_ns(), {"final": True, **summary})
    finally:
        if recorder is not None:
            recorder.close()
    if recorder is not None:
        summary["record_messages"] = recorder.count
        if recorder.dropped:
            summary["record_dropped"] = recorder.dropped
            log.warning("record: %d message(s) could not be encoded (last: %s)",
                        recorder.dropped, recorder.error)
    if sum_path:
        sum_path.parent.mkdir(parents=True, exist_ok=True)
        summary["summary"] = str(sum_path)
        sum_path.write_text(json.dumps(summary, indent=2, default=_default) + "\n")
    return summary


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _err(st: RunningStats) -> dict[str, float | None]:
    """rms over the run (online), p95 over the last samples of the window, max over the run."""
    if st.count == 0:
        return {"rms": None, "p95": None, "max": None}
    return {"rms": st.rms, "p95": st.percentile(95), "max": st.max}


def make_summary(cfg: RunConfig, loop: ServoLoop, outcome: LoopOutcome) -> dict[str, Any]:
    dur = max(loop.t_end - loop.t_start, 0.0)
    safety_counts = dict(loop.safety.counts) if loop.safety else {}
    return {
        "name": cfg.name,
        "exit": {"reason": outcome.reason, "code": outcome.exit_code},
        "duration_s": dur,
        "ticks": loop.ticks,
        "clock": "sim" if loop.clock.simulated else "wall",
        "rate_hz": {"target": cfg.loop.rate_hz,
                    "achieved": (1.0 / loop.period_stats.mean) if loop.period_stats.count
                    and loop.period_stats.mean > 0 else None},
        "period_error_ms": loop.period_error.summary(1e3, "p50", "p99", "max"),
        "overruns": loop.overruns,
        "stage_ms": loop.timer.summary_ms("p50", "p99"),
        "overhead_ms": loop.overhead.summary(1e3, "p50", "p99", "mean", "max"),
        "tick_ms": loop.tick_total.summary(1e3, "p50", "p99", "mean", "max"),
        "latency_ms": loop.latency.summary(1e3, "p50", "p99"),
        "tracking": {
            "frames": loop.frames, "lost": loop.lost, "no_frame": loop.no_frame,
            "reference": "ground truth" if loop.truth_frames else "measured",
            "centroid_error_px": _err(loop.servo_err),
            "tracker_error_px": _err(loop.tracker_err),
        },
        "alpha": {"min": _num(loop.alpha_seen.min), "max": _num(loop.alpha_seen.max)},
        "safety_events": safety_counts,
        "controller": {"law": cfg.controller.law, "k0": cfg.controller.k0,
                       "alpha_source": cfg.controller.alpha_source},
        "plugins": {s: getattr(cfg, s).plugin for s in PLUGIN_SECTIONS
                    if getattr(cfg, s) is not None},
        "devices": loop.device_stats,
        "snapshots": loop.snapshots,
        "video": str(loop.video_path) if loop.video_frames else None,
        "last_command": {"pan": loop.last_command.pan, "tilt": loop.last_command.tilt}
        if loop.last_command else None,
    }


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def format_summary(s: dict[str, Any]) -> str:
    """The end-of-run table."""

    def f(x: Any, nd: int = 3) -> str:
        return "-" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))

    tr = s["tracking"]
    ce = tr["centroid_error_px"]
    te = tr["tracker_error_px"]
    rows = [
        f"run {s['name']}: {s['exit']['reason']} (exit {s['exit']['code']})",
        f"  duration {f(s['duration_s'], 2)} s ({s['clock']} clock), ticks {s['ticks']}, "
        f"rate {f(s['rate_hz']['achieved'], 2)}/{s['rate_hz']['target']:g} Hz, "
        f"overruns {s['overruns']}",
        f"  period error ms: p50 {f(s['period_error_ms']['p50'])}  p99 "
        f"{f(s['period_error_ms']['p99'])}  max {f(s['period_error_ms']['max'])}",
        "  stage ms (p50/p99): " + "  ".join(
            f"{k} {f(v['p50'])}/{f(v['p99'])}" for k, v in s["stage_ms"].items()),
        f"  loop overhead ms: p50 {f(s['overhead_ms']['p50'])}  p99 {f(s['overhead_ms']['p99'])}"
        f"   latency ms: p50 {f(s['latency_ms']['p50'])}  p99 {f(s['latency_ms']['p99'])}",
        f"  tracking: {tr['frames']} frames, {tr['lost']} lost; centroid error px "
        f"({tr['reference']}): rms {f(ce['rms'], 2)}  p95 {f(ce['p95'], 2)}  max "
        f"{f(ce['max'], 2)}",
        f"  tracker error px (vs ground truth): rms {f(te['rms'])}  max {f(te['max'])}"
        if te["rms"] is not None else "  tracker error: no ground truth",
        f"  alpha: {f(s['alpha']['min'])} .. {f(s['alpha']['max'])}   controller "
        f"{s['controller']['law']} k0={s['controller']['k0']}",
        "  safety events: " + (", ".join(f"{k} {v}" for k, v in s["safety_events"].items())
                               or "none"),
    ]
    for role, st in s.get("devices", {}).items():
        rows.append(f"  {role}: " + ", ".join(f"{k}={v}" for k, v in st.items()))
    if s.get("record"):
        rows.append(f"  record: {s['record']}")
    if s.get("summary"):
        rows.append(f"  summary: {s['summary']}")
    return "\n".join(rows)

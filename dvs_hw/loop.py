"""The real-time servo loop: one tick reads a frame, tracks, controls, filters, commands.

``Camera.read -> Tracker.update -> Controller.step -> Kinematics.to_joint -> Safety.filter ->
PanTiltActuator.command``, at a fixed rate with absolute deadlines (``next += period``) or once
per new frame. A late tick counts the periods it missed and skips past them (no burst of
catch-up ticks). Every exit path (duration reached, Ctrl-C, SIGTERM, an exception in any
plugin, a safety abort) sends a zero rate, deactivates the actuator and closes the record.
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .clock import Clock
from .config import ConfigError, RunConfig
from .controller import Controller
from .interfaces import Camera, Component, PanTiltActuator, Rig, State, Tracker
from .kinematics import PanTiltKinematics
from .record import Recorder
from .registry import PluginError
from .safety import Safety
from .stats import RunningStats, StageTimer, throttled
from .types import Event, Frame, Intrinsics, JointRates, TemplateView, Track

log = logging.getLogger("dvs_hw.loop")
STAGES = ("capture", "track", "control", "actuate")

EXIT_OK = 0
EXIT_CONFIG = 2
EXIT_FAULT = 3
EXIT_ABORT = 4
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


class StopRequested(Exception):
    """Raised inside the loop when a stop was asked for (signal or API)."""


@dataclass
class Devices:
    camera: Camera
    actuator: PanTiltActuator
    tracker: Tracker
    rig: Rig | None = None


@dataclass
class LoopOutcome:
    reason: str = "completed"
    exit_code: int = EXIT_OK
    error: str | None = None
    events: list[Event] = field(default_factory=list)


class ServoLoop:
    """Runs one servo session; see :meth:`run`."""

    def __init__(self, cfg: RunConfig, devices: Devices, clock: Clock,
                 recorder: Recorder | None = None, duration_s: float | None = None) -> None:
        self.cfg = cfg
        self.dev = devices
        self.clock = clock
        self.rec = recorder
        self.duration_s = duration_s if duration_s is not None else cfg.loop.duration_s
        self.period = 1.0 / cfg.loop.rate_hz
        self.controller = Controller(cfg.controller)
        self.kin = PanTiltKinematics(cfg.kinematics)
        self.timer = StageTimer(STAGES, cfg.loop.stats_window)
        w = cfg.loop.stats_window
        self.period_stats = RunningStats(w)
        self.period_error = RunningStats(w)
        self.latency = RunningStats(w)
        self.overhead = RunningStats(w)
        self.tick_total = RunningStats(w)
        self.overruns = 0
        self.ticks = 0
        self.frames = 0
        self.lost = 0
        self.no_frame = 0
        # bounded: a deployment runs for hours (percentiles over the last 65536 samples)
        self.servo_err = RunningStats(65536)
        self.tracker_err = RunningStats(65536)
        self.alpha_seen = RunningStats(16)
        self.truth_frames = 0
        self.outcome = LoopOutcome()
        self._stop: str | None = None
        self._stop_code = EXIT_OK
        self._warn = throttled(cfg.loop.warn_interval_s)
        self._progress = throttled(1.0)
        self._snap_times: list[float] = []
        self._snap_dir: Path | None = None
        self.snapshots: list[str] = []
        self.video_path: Path | None = None
        self.video_frames = 0
        self._video: cv2.VideoWriter | None = None
        # frames waiting for the video encoder; bounded: under load the video drops frames
        self._video_pending: deque[tuple[Frame, Track | None]] = deque(maxlen=8)
        self.safety: Safety | None = None
        self.t_start = 0.0
        self.t_end = 0.0
        self.last_command: JointRates | None = None
        self._last_period: float | None = None
        self._last_latency = 0.0
        self._stats_requested = False
        self._stopping = False
        self._gc_ticks = 0
        self._next_full_gc = 0.0
        self._reset_done = False
        self.device_stats: dict[str, Any] = {}
        self._last_track: Track | None = None
        self._intr: Intrinsics | None = None
        self._missed = 0
        self._next_stats = 0.0

    # control from outside ---------------------------------------------------------------
    def request_stop(self, reason: str, code: int = EXIT_OK) -> None:
        if self._stop is None:
            self._stop, self._stop_code = reason, code

    def _on_signal(self, signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if self._stopping:  # already stopping safely: let it finish
            return
        if self._stop is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: leave now (finally still stops safely)
        self.request_stop(f"{name} received", EXIT_SIGINT if signum == signal.SIGINT
                          else EXIT_SIGTERM)

    def _on_stats_signal(self, _signum: int, _frame: object) -> None:
        """SIGUSR1: print the statistics so far (``kill -USR1 <pid>``)."""
        self._stats_requested = True

    def stats_dict(self) -> dict[str, Any]:
        """Running statistics, as written to the record's ``/stats`` every 5 s."""
        return {"final": False, "ticks": self.ticks, "overruns": self.overruns,
                "period_error_ms": self.period_error.summary(1e3),
                "stage_ms": self.timer.summary_ms(), "latency_ms": self.latency.summary(1e3),
                "overhead_ms": self.overhead.summary(1e3), "frames": self.frames,
                "lost": self.lost}

    def stats_line(self) -> str:
        st = self.timer.summary_ms()
        pe = self.period_error.summary(1e3)
        return (f"[stats] ticks={self.ticks} overruns={self.overruns} period_err_ms "
                f"p50={pe['p50'] or 0:.3f} p99={pe['p99'] or 0:.3f} | " + " ".join(
                    f"{k}={v['p50'] or 0:.3f}/{v['p99'] or 0:.3f}" for k, v in st.items())
                + f" ms (p50/p99) | lost={self.lost}")

    def event(self, kind: str, message: str, data: dict[str, Any] | None = None) -> None:
        self._record_event(Event(kind, self.clock.now_ns(), message, dict(data or {})))

    def _record_event(self, ev: Event) -> None:
        self.outcome.events.append(ev)
        if self.rec is not None:
            self.rec.write("/event", ev.stamp_ns, ev.to_dict())
        level = (logging.WARNING if ev.kind.startswith(("fault", "overrun", "safety", "abort"))
                 else logging.INFO)
        log.log(level, "%s: %s", ev.kind, ev.message)

    # lifecycle ----------------------------------------------------------------------------
    def _template(self) -> TemplateView:
        """The rig's head-on view where it has one (``auto``/``rig``), else the first frame
        with ``template.corners``."""
        tc = self.cfg.template
        d = self.dev
        if tc.source in ("auto", "rig") and d.rig is not None:
            tv = self._step(d.rig, "render the template view", d.rig.template_view)
            if tv is not None:
                return tv
            if tc.source == "rig":
                raise ConfigError(f"template.source=rig, but rig plugin {d.rig.name!r} cannot "
                                  "render a template view: use source first_frame with corners")
        if tc.corners is None:
            where = ("the rig has no template view; " if d.rig is not None else "")
            raise ConfigError(f"template: {where}set template.corners (TL, TR, BR, BL pixel "
                              "corners of the target in the first frame)")
        if d.rig is not None:
            d.rig.advance_to(self.clock.now())
        first = self._step(d.camera, "deliver a first frame",
                           lambda: d.camera.read(self.cfg.loop.frame_timeout_s))
        return TemplateView(first.image, np.asarray(tc.corners, float), first.intrinsics, tc.z0)

    def _step(self, comp: Component | None, what: str, fn: Callable[[], Any]) -> Any:
        """Run one start-up step; a failure names the plugin, the step and the cause."""
        try:
            return fn()
        except Exception as e:
            who = f"{comp.kind} plugin {comp.name!r}" if comp is not None else "start-up"
            raise PluginError(f"{who} failed to {what}: {type(e).__name__}: {e}") from e

    def _start(self) -> None:
        d = self.dev
        if d.rig is not None:
            self._step(d.rig, "configure", d.rig.configure)
            self._step(d.rig, "activate", d.rig.activate)
        self._step(d.actuator, "configure", d.actuator.configure)
        self._step(d.camera, "configure", d.camera.configure)
        try:
            self.safety = Safety(self.cfg.safety, d.actuator.limits)
        except ValueError as e:
            raise ConfigError(f"{e} (actuator {d.actuator.name!r})") from None
        self._step(d.camera, "activate", d.camera.activate)
        self._step(d.tracker, "configure", d.tracker.configure)
        template = self._template()
        self._step(d.tracker, "initialize from the template",
                   lambda: d.tracker.initialize(template))
        self._step(d.tracker, "activate", d.tracker.activate)
        self._step(d.actuator, "activate", d.actuator.activate)
        if self.cfg.record.snapshots and not self.duration_s:
            self.event("warning", "record.snapshots needs a duration (loop.duration_s or "
                       "--duration): no snapshots this run")
        self.event("start", f"loop started at {self.cfg.loop.rate_hz:g} Hz "
                   f"({'simulated' if self.clock.simulated else 'wall'} clock)",
                   {"rate_hz": self.cfg.loop.rate_hz, "law": self.cfg.controller.law,
                    "k0": self.cfg.controller.k0})

    def _collect_stats(self) -> dict[str, Any]:
        out = {}
        for role, comp in (("camera", self.dev.camera), ("actuator", self.dev.actuator),
                           ("tracker", self.dev.tracker)):
            try:
                st = comp.stats()
            except Exception as e:  # a broken stats() must not lose the summary
                st = {"error": f"{type(e).__name__}: {e}"}
            if st:
                out[role] = st
        return out

    def _safe_stop(self) -> None:
        """Zero rate, deactivate, close; every step attempted whatever the others do."""
        d = self.dev
        now = self.clock.now_ns()
        stopped = "actuator was not active"
        if d.actuator.lifecycle is State.ACTIVE:
            try:
                d.actuator.stop()
                self.last_command = JointRates.zero()
                stopped = "zero rate sent"
                if self.rec is not None:
                    self.rec.write("/command/safe", now, {"pan": 0.0, "tilt": 0.0,
                                                          "active": ["stop"]})
            except Exception as e:
                stopped = "zero rate FAILED"
                self.event("fault.stop", f"zero-rate command failed: {type(e).__name__}: {e}")
        deactivated = "actuator deactivated"
        try:
            d.actuator.deactivate()
        except Exception as e:
            deactivated = "actuator deactivate FAILED"
            self.event("fault.deactivate", f"actuator deactivate failed: {type(e).__name__}: {e}")
        self.device_stats = self._collect_stats()  # after the stop, before the devices close
        while self._video_pending and self.video_path is not None:
            self._write_video(*self._video_pending.popleft())
        if self._video is not None:
            self._video.release()
        for comp in (d.actuator, d.tracker, d.camera, d.rig):
            if comp is None:
                continue
            try:
                comp.close()
            except Exception as e:
                self.event("fault.close", f"{comp.kind} {comp.name} close failed: "
                           f"{type(e).__name__}: {e}")
        self.event("stop", f"{stopped}, {deactivated} ({self.outcome.reason})",
                   {"zero_sent": stopped == "zero rate sent",
                    "deactivated": deactivated == "actuator deactivated"})

    # the loop -----------------------------------------------------------------------------
    def run(self) -> LoopOutcome:
        main = threading.current_thread() is threading.main_thread()
        old: dict[signal.Signals, Any] = {}
        if main:
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, self._on_signal)
            old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, self._on_stats_signal)
        try:
            self._start()
            gc.collect()
            gc.freeze()  # start-up objects out of the collector's way: shorter GC pauses
            if not self.clock.simulated:
                gc.disable()  # collections run in idle time instead (see _idle)
            self._loop()
        except KeyboardInterrupt:
            self.outcome.reason, self.outcome.exit_code = "SIGINT received", EXIT_SIGINT
        except ConfigError as e:
            self.outcome.reason, self.outcome.exit_code = f"invalid configuration: {e}", \
                EXIT_CONFIG
            self.event("fault.config", self.outcome.reason)
        except Exception as e:
            self.outcome.reason = (f"{e}" if isinstance(e, PluginError)
                                   else f"fault in {_culprit(e)}: {type(e).__name__}: {e}")
            self.outcome.exit_code = EXIT_FAULT
            self.outcome.error = traceback.format_exc()
            self.event("fault", self.outcome.reason, {"traceback": self.outcome.error[-4000:]})
        finally:
            self._stopping = True  # first: a second Ctrl-C must not interrupt the safe stop
            self.t_end = self.clock.now()
            gc.enable()
            gc.unfreeze()
            self._safe_stop()
            if main:
                for s, h in old.items():
                    signal.signal(s, h)
            if self._progress_shown:
                sys.stderr.write("\n")
        return self.outcome

    _progress_shown = False
    _next_progress_line = 0.0  # loop time (s) of the next progress line in a log

    def _loop(self) -> None:
        cfg = self.cfg
        clock = self.clock
        period = self.period
        self.t_start = clock.now()
        self._next_stats = self.t_start + 5.0
        self._next_full_gc = self.t_start + 300.0
        deadline = self.t_start
        tolerance = 0.05 * period  # a tick ending this late is merely late, not an overrun
        end = self.t_start + self.duration_s if self.duration_s else math.inf
        if cfg.record.snapshots and self.duration_s:
            n = cfg.record.snapshots
            self._snap_times = [self.t_start + self.duration_s * (i + 0.5) / n for i in range(n)]
        last_tick: float | None = None
        frame_mode = cfg.loop.trigger == "frame" and not clock.simulated
        if cfg.loop.trigger == "frame" and clock.simulated:
            self.event("config", "loop.trigger=frame on the simulated clock: each tick renders "
                       "its own frame, so the loop runs at fixed rate_hz", {"trigger": "fixed"})
        recent: deque[float] = deque(maxlen=10)
        while self._stop is None:
            self._missed = 0
            if not frame_mode:
                now = clock.now()
                if now > deadline + tolerance:  # the last tick ran past this deadline: skip
                    missed = int((now - deadline) // period) + 1  # no burst of catch-up ticks
                    self._missed = missed
                    self.overruns += missed
                    deadline += missed * period
                    if self._warn():
                        self.event("overrun", f"loop fell behind: skipped {missed} period(s); "
                                   f"{self.overruns} in total", {"missed": missed,
                                                                 "total": self.overruns})
                self._idle(deadline)
                clock.sleep_until(deadline)
                if self._stop is not None:
                    break
            elif last_tick is not None:  # frame-triggered: rate_hz is the most it may run
                clock.sleep_until(last_tick + period)
            now = clock.now()
            if now >= end - 1e-9:
                self.outcome.reason = f"duration {self.duration_s:g} s reached"
                return
            if not frame_mode:
                self.period_error.add(max(0.0, now - deadline))
            if last_tick is not None:
                self._last_period = now - last_tick
                self.period_stats.add(self._last_period)
                recent.append(self._last_period)
            last_tick = now
            # in frame mode a command lasts until the next frame: bound it by that interval
            dt = max(period, max(recent, default=period)) if frame_mode else period
            t_tick = time.perf_counter()
            self._tick(now, dt, frame_mode)
            total = time.perf_counter() - t_tick
            self.tick_total.add(total)
            last = self.timer.last
            self.overhead.add(total - last["capture"] - last["track"] - last["actuate"])
            self.ticks += 1
            deadline += period
            if frame_mode:
                self._idle(None, budget_s=0.25 * dt)
            if cfg.loop.progress and self._progress():
                self._show_progress(now)
            if self._stats_requested:
                self._stats_requested = False
                sys.stderr.write(self.stats_line() + "\n")
        self.outcome.reason, self.outcome.exit_code = self._stop, self._stop_code

    def _idle(self, deadline: float | None, budget_s: float = 0.0) -> None:
        """Work that waits for idle time: garbage collection, the record's encoding, the
        periodic /stats. On the wall clock the automatic collector is off during the loop (a
        full collection stalled a 200 Hz loop for 17 ms here); the young generations are
        collected here when the idle time allows, the oldest every 5 minutes."""
        clock = self.clock
        while self._video_pending and (clock.simulated or deadline is None
                                       or deadline - clock.now() > 0.004):
            self._write_video(*self._video_pending.popleft())
        if not clock.simulated:
            left = (deadline - clock.now()) if deadline is not None else budget_s
            self._gc_ticks += 1
            now = clock.now()
            if now >= self._next_full_gc and left > 0.002:
                self._next_full_gc = now + 300.0
                gc.collect(2)
            elif left > 0.001:
                gc.collect(1 if self._gc_ticks % 16 == 0 else 0)
        if self.rec is None:
            return
        if clock.simulated:
            until = None
        elif deadline is not None:
            until = time.perf_counter() + (deadline - clock.now()) - 0.001
        else:
            until = time.perf_counter() + budget_s
        now = clock.now()
        if now >= self._next_stats and (until is None or until - time.perf_counter() > 0.005):
            self._next_stats = now + 5.0
            self.rec.write("/stats", round(now * 1e9), self.stats_dict())
        self.rec.pump(until)

    def _call(self, comp: Component, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """A device or tracker call in a tick; any failure names the plugin and the call."""
        try:
            return fn(*args)
        except (PluginError, TimeoutError):
            raise
        except Exception as e:
            raise PluginError(f"{comp.kind} plugin {comp.name!r} failed in {what}: "
                              f"{type(e).__name__}: {e}") from e

    def _tick(self, now: float, dt: float, frame_mode: bool = False) -> None:
        d = self.dev
        safety = self.safety
        assert safety is not None
        now_ns = round(now * 1e9)
        frame: Frame | None = None
        track: Track | None = None
        # wait for a frame at most what is left of this period (fixed rate) or the watchdog's
        # timeout (frame-triggered): the last command keeps running while we wait
        timeout = min(self.cfg.loop.frame_timeout_s,
                      self.cfg.safety.frame_timeout_s if frame_mode else 0.5 * dt)
        with self.timer.section("capture"):  # a simulated world steps here: it is the device
            if d.rig is not None:
                self._call(d.rig, "advance_to()", d.rig.advance_to, now)
            try:
                frame = self._call(d.camera, "read()", d.camera.read, timeout)
            except TimeoutError:
                self.no_frame += 1
        t_read = time.perf_counter()
        if frame is not None:
            safety.saw_frame(frame.stamp_ns)
            self.frames += 1
            self._intr = frame.intrinsics
            with self.timer.section("track"):
                track = self._call(d.tracker, "update()", d.tracker.update, frame)
            self._last_track = track
        else:
            self.timer.last["track"] = 0.0
        # no new frame this tick: act on the last track until the watchdog calls it stale
        use = track if track is not None else self._last_track
        t0 = time.perf_counter()
        state = self._call(d.actuator, "state()", d.actuator.state)
        t_state = time.perf_counter() - t0
        with self.timer.section("control"):
            rates = (self.controller.step(use, self._intr)
                     if use is not None and self._intr is not None else None)
            desired = self.kin.to_joint(rates, state) if rates is not None else None
            ok = use is not None and use.ok
            res = safety.filter(desired, state, now_ns, dt, ok)
        t0 = time.perf_counter()
        self._call(d.actuator, "command()", d.actuator.command, res.rates)
        t_written = time.perf_counter()
        self.last_command = res.rates
        act = t_state + (t_written - t0)
        self.timer.last["actuate"] = act
        self.timer.stats["actuate"].add(act)
        if frame is not None:
            lat = (self.clock.now_ns() - frame.stamp_ns) * 1e-9 if not self.clock.simulated \
                else t_written - t_read
            self._last_latency = lat
            self.latency.add(lat)
        self._account(now_ns, frame, track, rates, desired, res, state)
        ra = self.cfg.safety.reset_after_s
        if ok:
            self._reset_done = False
        elif ra is not None and not self._reset_done and safety.lost_for(now_ns) >= ra:
            self._reset_done = True
            self._call(d.tracker, "reset()", d.tracker.reset)
            self.event("reacquire", f"target lost for {ra:g} s: tracker reset, searching the "
                       "whole image")
        if res.abort:
            self.event("abort", res.abort)
            self.request_stop(res.abort, EXIT_ABORT)

    def _account(self, now_ns: int, frame: Frame | None, track: Track | None, rates: Any,
                 desired: JointRates | None, res: Any, state: Any) -> None:
        safety = self.safety
        assert safety is not None
        if track is not None and not track.ok:
            self.lost += 1
        truth = frame.truth if frame is not None else None
        if truth is not None and truth.visible:
            self.truth_frames += 1
            self.servo_err.add(math.hypot(*truth.centroid))
            if track is not None and track.ok:
                self.tracker_err.add(math.hypot(track.centroid[0] - truth.centroid[0],
                                                track.centroid[1] - truth.centroid[1]))
        elif track is not None and track.ok:
            self.servo_err.add(math.hypot(*track.centroid))
        if track is not None and track.ok:
            a = track.alpha(self.cfg.controller.alpha_source)
            if math.isfinite(a):
                self.alpha_seen.add(a)
        for ev in safety.drain_events():
            self._record_event(ev)
        if frame is not None and self._snap_times and now_ns * 1e-9 >= self._snap_times[0]:
            self._snap_times.pop(0)
            self._snapshot(frame, track)
        if frame is not None and self.video_path is not None:
            self._video_pending.append((frame, track))  # encoded in idle time
        rec = self.rec
        if rec is None:
            return
        last = self.timer.last
        rec.write("/tick", now_ns, {
            "seq": self.ticks, "t": now_ns * 1e-9 - self.t_start,
            "period_s": self._last_period, "missed": self._missed,
            "latency_ms": self._last_latency * 1e3 if frame is not None else None,
            "stage_ms": {k: v * 1e3 for k, v in last.items()}})
        if track is not None:
            rec.write("/track", now_ns, track.to_dict())
        raw: dict[str, Any] = {"hold": rates is None}
        if rates is not None:
            raw.update(omega_1=rates.omega_1, omega_2=rates.omega_2, gain=rates.gain,
                       alpha=rates.alpha)
        if desired is not None:
            raw.update(pan=desired.pan, tilt=desired.tilt)
        rec.write("/command/raw", now_ns, raw)
        rec.write("/command/safe", now_ns, {"pan": res.rates.pan, "tilt": res.rates.tilt,
                                            "active": list(res.active)})
        rec.write("/joint_state", now_ns, {"pan": state.pan, "tilt": state.tilt,
                                           "pan_rate": state.pan_rate,
                                           "tilt_rate": state.tilt_rate})
        if truth is not None:
            rec.write("/truth", now_ns, truth.to_dict())
        fe = self.cfg.record.frames_every
        if frame is not None and fe and self.frames % fe == 1 % fe:
            ok, buf = cv2.imencode(".jpg", frame.image,
                                   [cv2.IMWRITE_JPEG_QUALITY, self.cfg.record.jpeg_quality])
            if ok:
                rec.write_frame(frame.stamp_ns, buf.tobytes())

    def set_snapshot_dir(self, path: Path) -> None:
        self._snap_dir = path

    def _annotate(self, frame: Frame, track: Track | None) -> Any:
        """The frame with the image centre, the track's centroid and outline, and the time."""
        img = frame.image.copy() if frame.image.ndim == 3 else cv2.cvtColor(
            frame.image, cv2.COLOR_GRAY2BGR)
        intr = frame.intrinsics
        c = (round(intr.cx), round(intr.cy))
        cv2.drawMarker(img, c, (255, 255, 255), cv2.MARKER_CROSS, 20, 1)
        if track is not None and track.ok:
            p = (round(track.centroid[0] + intr.cx), round(track.centroid[1] + intr.cy))
            cv2.circle(img, p, 4, (0, 255, 0), 2)
            if track.corners is not None:
                cv2.polylines(img, [np.round(track.corners).astype(np.int32).reshape(-1, 1, 2)],
                              True, (0, 255, 0), 1)
        t = frame.stamp_ns * 1e-9 - self.t_start
        cv2.putText(img, f"t={t:.1f}s", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        return img

    def _write_video(self, frame: Frame, track: Track | None) -> None:
        assert self.video_path is not None
        if self._video is None:
            h, w = frame.image.shape[:2]
            self.video_path.parent.mkdir(parents=True, exist_ok=True)
            fps = self.cfg.loop.rate_hz if self.clock.simulated else min(self.cfg.loop.rate_hz,
                                                                            60.0)
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            self._video = cv2.VideoWriter(str(self.video_path), fourcc,
                                          fps, (w, h))
            if not self._video.isOpened():
                self.event("warning", f"record.video: cannot write {self.video_path}; no video")
                self.video_path = None
                return
        self._video.write(self._annotate(frame, track))
        self.video_frames += 1

    def _snapshot(self, frame: Frame, track: Track | None) -> None:
        if self._snap_dir is None:
            return
        img = self._annotate(frame, track)
        t = frame.stamp_ns * 1e-9 - self.t_start
        self._snap_dir.mkdir(parents=True, exist_ok=True)
        path = self._snap_dir / f"snapshot-{len(self.snapshots):02d}-t{t:05.1f}.png"
        cv2.imwrite(str(path), img)
        self.snapshots.append(str(path))

    def _show_progress(self, now: float) -> None:
        t = now - self.t_start
        total = f"/{self.duration_s:g}" if self.duration_s else ""
        err = self.servo_err.last
        line = (f"t={t:6.1f}{total} s  ticks={self.ticks}  err={err:6.1f} px  "
                f"lost={self.lost}  overruns={self.overruns}")
        if sys.stderr.isatty():
            sys.stderr.write("\r" + line)
            self._progress_shown = True
        elif t >= self._next_progress_line:  # a log, not a terminal: a line per 5 s of run
            self._next_progress_line = (math.floor(t / 5.0) + 1) * 5.0  # the next 5 s mark
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _culprit(e: BaseException) -> str:
    """Which plugin raised: the module of the innermost frame outside the core's loop."""
    tb = e.__traceback__
    mod = "?"
    while tb is not None:
        name = tb.tb_frame.f_globals.get("__name__", "?")
        if name not in ("dvs_hw.loop", "dvs_hw.interfaces"):
            mod = name
        tb = tb.tb_next
    return mod

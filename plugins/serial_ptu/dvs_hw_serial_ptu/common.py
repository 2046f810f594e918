"""What the FLIR and Pelco-D actuators share: opening the port with errors a user can act on,
the I/O thread (or synchronous I/O in lockstep simulation), fault handling that ends in a halt,
retry counters, and the in-process emulator option.

Threading: in ``io: thread`` mode (the default on a wall clock) ``command()`` only stores the
wanted rates and wakes an I/O thread, which sends speed commands when they change and polls
positions at ``poll_hz``; the loop never waits on the line. A fault found by the thread sends a
halt at once, is recorded as an event and is raised as :class:`DeviceError` by the next
``command()``/``state()``. In ``io: sync`` mode (the default on a simulated clock) each
``command()`` does one exchange itself, so a lockstep simulation stays deterministic.
"""

from __future__ import annotations

import errno
import logging
import math
import threading
import time
from collections import deque
from typing import Any, ClassVar, Literal

import serial
from pydantic import BaseModel, ConfigDict, Field

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import DeviceError, PanTiltActuator, PluginConfig
from dvs_hw.stats import RunningStats
from dvs_hw.types import JointLimits, JointRates, JointState

from .emulator import EmulatorServer, Unit

log = logging.getLogger("dvs_hw.serial_ptu")

_EXCLUSIVE_OK = ("socket://", "rfc2217://", "loop://", "spy://", "alt://", "hwgrep://")


class EmulatorOptions(BaseModel):
    """The in-process emulator started when ``emulate`` is not ``off``."""

    model_config = ConfigDict(extra="forbid")
    transport: Literal["pty", "tcp"] = "pty"
    faults: list[str] = Field(default_factory=list, description="KIND@N[xK][:ARG] specs")
    echo: bool = Field(True, description="FLIR: echo on at power-up")
    verbose: bool = Field(True, description="FLIR: verbose feedback at power-up")
    banner: bool = Field(True, description="FLIR: banner and reset at power-up")
    reset_s: float = Field(0.3, ge=0, description="FLIR: power-up reset time (s)")
    pan_res: float = Field(185.1428, gt=0, description="FLIR: arc-seconds per position")
    ack: bool = Field(False, description="Pelco: ACK every command")
    rate_max: float = Field(1.0, gt=0, description="Pelco: rad/s at speed byte 0x3F")


class SerialPtuConfig(PluginConfig):
    """Keys shared by the serial actuators."""

    port: str = Field("/dev/ttyUSB0", description="device path or pyserial URL "
                      "(socket://host:port, rfc2217://host:port)")
    baud: int = Field(9600, gt=0)
    timeout_s: float = Field(0.1, gt=0, description="reply time allowed beyond the wire time "
                             "(a PTU answers within milliseconds; also how long a silent unit "
                             "takes to count as a fault: about (2 retries + 1) x this)")
    retries: int = Field(2, ge=0, description="retries of a timed-out or garbled exchange")
    poll_hz: float = Field(30.0, gt=0, description="position polling rate")
    io: Literal["auto", "thread", "sync"] = Field(
        "auto", description="auto: sync on a simulated clock, else a background I/O thread")
    exclusive: bool = Field(True, description="lock the device against other programs")
    pan_sign: Literal[1, -1] = Field(1, description="-1: the unit's pan counts the other way")
    tilt_sign: Literal[1, -1] = Field(1, description="-1: the unit's tilt counts the other way")
    loop_hz: float | None = Field(None, gt=0, description="the loop rate, to check the link "
                                  "budget against (warned about when the baud cannot carry it)")
    emulate: Literal["off", "rig", "standalone"] = Field(
        "off", description="rig: start an emulator on a pty driving context.rig.joints (the "
        "hardware rehearsal); standalone: an emulator with its own joints; `port` is ignored")
    emulator: EmulatorOptions = Field(default_factory=EmulatorOptions)


def describe_open_error(port: str, e: BaseException) -> str:
    """A message that says which of missing / busy / not permitted / refused, and what to do."""
    code = getattr(e, "errno", None)
    text = str(e)
    if code is None:
        for c in (errno.ENOENT, errno.EACCES, errno.EBUSY, errno.EAGAIN, errno.ECONNREFUSED):
            if f"[Errno {c}]" in text:
                code = c
                break
    if code == errno.ENOENT:
        return (f"serial port {port} does not exist: is the unit's USB-serial adapter plugged "
                "in? List candidates with `ls /dev/ttyUSB* /dev/ttyACM* /dev/serial/by-id/`, "
                "then set actuator.port")
    if code in (errno.EACCES, errno.EPERM):
        return (f"serial port {port}: permission denied: add your user to the port's group "
                "(`ls -l` it; usually `sudo usermod -aG dialout $USER`, then log in again) or "
                "fix its udev rule")
    if code in (errno.EBUSY, errno.EAGAIN):
        return (f"serial port {port} is busy: another program holds it (find it with "
                f"`fuser {port}`; close minicom/screen/another driver) or set "
                "actuator.exclusive=false if sharing is intended")
    if code == errno.ECONNREFUSED:
        return (f"{port}: connection refused: is the serial-to-network server running and "
                "listening on that host and port?")
    return f"cannot open serial port {port}: {text}"


def open_port(url: str, baud: int, exclusive: bool = True,
              read_timeout: float = 0.01) -> serial.SerialBase:
    """A pyserial port for a device path or any pyserial URL, 8N1, no flow control."""
    kw: dict[str, Any] = {"baudrate": baud, "timeout": read_timeout, "write_timeout": 1.0}
    if exclusive and not url.startswith(_EXCLUSIVE_OK):
        kw["exclusive"] = True
    try:
        return serial.serial_for_url(url, **kw)
    except (serial.SerialException, OSError, ValueError) as e:
        raise DeviceError(describe_open_error(url, e)) from e


class Transient(Exception):
    """A timed-out, garbled or refused exchange that a retry may fix; ``kind`` names the
    counter."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class SerialPtuBase(PanTiltActuator):
    """Lifecycle, I/O thread, faults and counters; subclasses speak the protocol."""

    Config: ClassVar[type[PluginConfig]] = SerialPtuConfig
    protocol: ClassVar[str] = ""
    halt_text: ClassVar[str] = "H"

    def __init__(self, config: SerialPtuConfig | None = None,
                 context: BuildContext | None = None) -> None:
        cfg: Any = config if config is not None else self.Config.model_validate({})
        super().__init__(cfg, context or BuildContext())
        self.cfg: Any = cfg
        self.ctx: BuildContext = self.context
        self.port: serial.SerialBase | None = None
        self.url = self.cfg.port
        self.emulator: EmulatorServer | None = None
        self._limits = JointLimits()
        self._desired = JointRates.zero()
        self._changed = False
        self._joint_state = JointState(0.0, 0.0)
        self._fault: DeviceError | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._cv = threading.Condition()
        self._io = threading.RLock()
        self._next_poll = 0.0
        self._last_poll: tuple[float, float, float] | None = None
        self.counters: dict[str, int] = {
            "exchanges": 0, "speed_commands": 0, "polls": 0, "bytes_tx": 0, "bytes_rx": 0,
            "timeouts": 0, "garbled": 0, "unit_errors": 0, "stale_replies": 0, "retries": 0,
            "limit_events": 0, "clamped": 0, "coalesced": 0, "faults": 0, "halts": 0}
        self.exchange_ms = RunningStats(2048)
        self.history: deque[str] = deque(maxlen=256)  # what was written, last first to check
        self.budget: dict[str, float] = {}
        self._threaded = False

    # to implement ------------------------------------------------------------------------
    def _make_unit(self, joints: Any) -> Unit:
        raise NotImplementedError

    def _handshake(self) -> None:
        """Sync with the unit, learn its limits; raise DeviceError when it does not answer."""
        raise NotImplementedError

    def _enter_velocity(self) -> None:
        raise NotImplementedError

    def _exchange(self, rates: JointRates | None, poll: bool) -> tuple[float, float] | None:
        """Send the speeds (None: unchanged) and, with ``poll``, return (pan, tilt) rad."""
        raise NotImplementedError

    def _halt_bytes(self) -> bytes:
        raise NotImplementedError

    def _resync(self, kind: str) -> None:
        """After a failed exchange (``kind``: timeouts, garbled, unit_errors): make sure the
        failed try's late replies cannot be taken for the next one's. Here: discard what
        arrives until the line is quiet (enough for a protocol whose replies name what they
        answer); a protocol whose replies do not overrides it."""
        self.drain(quiet_s=max(0.03, 20 * self.byte_s))

    def link_bytes(self) -> tuple[int, int]:
        """Bytes on the line (both ways) of one speed update, and of one position poll."""
        raise NotImplementedError

    # helpers for subclasses -----------------------------------------------------------------
    @property
    def byte_s(self) -> float:
        return 10.0 / self.cfg.baud

    def emit(self, kind: str, message: str, **data: Any) -> None:
        data.setdefault("port", self.url)
        try:
            self.ctx.emit(kind, message, data)
        except Exception:  # the record must never take the device down
            log.exception("emit failed")
        log.info("%s: %s", kind, message)

    def write(self, data: bytes, label: str) -> None:
        assert self.port is not None
        try:
            self.port.write(data)
            self.port.flush()
        except Exception as e:  # SerialException, OSError, termios.error: the port is gone
            raise DeviceError(f"{self.protocol} on {self.url}: write failed ({e}): the unit was "
                              "unplugged or its adapter failed; check the cable") from e
        self.history.append(label)
        self.counters["bytes_tx"] += len(data)

    def read_some(self, deadline: float) -> bytes:
        """Whatever arrives before ``deadline`` (at least one read attempt)."""
        assert self.port is not None
        try:
            n = self.port.in_waiting
            data = self.port.read(n if n else 1)
        except Exception as e:  # SerialException, OSError, termios.error: the port is gone
            raise DeviceError(f"{self.protocol} on {self.url}: read failed ({e}): the unit was "
                              "unplugged or its adapter failed; check the cable") from e
        self.counters["bytes_rx"] += len(data)
        return data

    def drain(self, quiet_s: float = 0.05, max_s: float = 0.5) -> bytes:
        """Read and discard until the line is quiet for ``quiet_s`` (resynchronise)."""
        got = b""
        t_end = time.monotonic() + max_s
        last = time.monotonic()
        while time.monotonic() < t_end:
            d = self.read_some(t_end)
            if d:
                got += d
                last = time.monotonic()
            elif time.monotonic() - last >= quiet_s:
                break
        return got

    def retrying(self, what: str, fn: Any) -> Any:
        """Run one exchange, retrying transient failures; DeviceError once retries run out."""
        last: Transient | None = None
        for attempt in range(self.cfg.retries + 1):
            if attempt:
                self.counters["retries"] += 1
            try:
                t0 = time.perf_counter()
                out = fn()
                self.exchange_ms.add((time.perf_counter() - t0) * 1e3)
                self.counters["exchanges"] += 1
                return out
            except Transient as e:
                last = e
                self.counters[e.kind] += 1
                self.emit("ptu_retry", f"{self.protocol}: {what}: {e} (try {attempt + 1} of "
                          f"{self.cfg.retries + 1})", what=what, cause=e.kind, attempt=attempt + 1)
                if attempt < self.cfg.retries:  # after the last try the fault's halt goes out
                    self._resync(e.kind)
        assert last is not None
        raise DeviceError(f"{self.protocol} on {self.url}: {what}: {last}, "
                          f"{self.cfg.retries + 1} tries. {self._hint(last.kind)}")

    def _hint(self, kind: str) -> str:
        if kind == "timeouts":
            return (f"The unit does not answer: check its power and cable, the baud rate "
                    f"(actuator.baud={self.cfg.baud}) and the unit id/address")
        if kind == "garbled":
            return (f"Replies are garbled: a wrong baud rate (actuator.baud={self.cfg.baud}) or "
                    "electrical noise")
        return "The unit refused the command"

    # lifecycle ------------------------------------------------------------------------------
    def on_configure(self) -> None:
        if self.cfg.emulate != "off":
            self._start_emulator()
        self.port = open_port(self.url, self.cfg.baud, self.cfg.exclusive)
        try:
            self._handshake()
            self._check_budget()
        except BaseException:
            self._release()
            raise

    def _start_emulator(self) -> None:
        joints = None
        if self.cfg.emulate == "rig":
            rig = self.ctx.rig
            if rig is None:
                raise DeviceError(f"{self.name}: emulate=rig needs a `rig:` section whose rig "
                                  "has joints (e.g. planar); use emulate=standalone otherwise")
            if rig.lifecycle.value == "unconfigured":
                rig.configure()
            joints = getattr(rig, "joints", None)
            if joints is None:
                raise DeviceError(f"{self.name}: rig {type(rig).__name__} exposes no `joints` "
                                  "for the emulator to drive")
        o = self.cfg.emulator
        self.emulator = EmulatorServer(self._make_unit(joints), baud=self.cfg.baud,
                                       tcp_port=0 if o.transport == "tcp" else None).start()
        self.url = self.emulator.url
        self.emit("ptu_emulator", f"{self.protocol} emulator serving on {self.url}",
                  emulate=self.cfg.emulate)

    def _check_budget(self) -> None:
        """Bytes per second the loop and the polling need against what the baud carries."""
        upd, poll = self.link_bytes()
        cap = self.cfg.baud / 10.0  # bytes/s, 8N1
        loop_hz = self.cfg.loop_hz or getattr(self.ctx, "loop_rate_hz", None) or 0.0
        need = loop_hz * upd + self.cfg.poll_hz * poll
        self.budget = {"update_bytes": upd, "poll_bytes": poll,
                       "cycle_ms": (upd + poll) / cap * 1e3,
                       "max_rate_hz": cap / (upd + poll), "utilisation": need / cap}
        if need > 0.9 * cap:
            self.emit("ptu_rate_budget",
                      f"{self.protocol} at {self.cfg.baud} baud carries {cap:.0f} bytes/s; "
                      f"speed updates at {loop_hz:g} Hz ({upd} bytes each) plus polls at "
                      f"{self.cfg.poll_hz:g} Hz ({poll} bytes each) need {need:.0f}: raise the "
                      "baud rate or lower poll_hz / the loop rate (updates will be coalesced, "
                      "the state will be older)", **self.budget)

    def on_activate(self) -> None:
        self._fault = None
        with self._io:
            self._enter_velocity()
        self._desired = JointRates.zero()
        mode = self.cfg.io
        if mode == "auto":
            mode = "sync" if getattr(self.ctx.clock, "simulated", False) else "thread"
        self._threaded = mode == "thread"
        if self._threaded:
            self._running = True
            self._thread = threading.Thread(target=self._run, name=f"{self.protocol}-io",
                                            daemon=True)
            self._thread.start()

    def on_command(self, rates: JointRates) -> None:
        if self._fault is not None and rates.is_zero():
            self._safe_halt("zero rate after a fault")  # a stop() must not raise
            return
        self._raise_fault()
        r = self._clamp(rates)
        with self._cv:
            if self._changed:
                self.counters["coalesced"] += 1
            if r != self._desired:
                self._desired = r
                self._changed = True
            self._cv.notify()
        if not self._threaded:
            try:
                self._cycle(self._now())
            except DeviceError as e:
                self._on_fault(e)
                raise

    def on_state(self) -> JointState:
        if self.lifecycle.value == "active":
            self._raise_fault()
        return self._joint_state

    def on_deactivate(self) -> None:
        self._stop_thread()
        self._safe_halt("deactivate")

    def on_close(self) -> None:
        self._stop_thread()
        self._release()

    def _release(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:
                log.exception("closing %s", self.url)
            self.port = None
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator = None

    def _stop_thread(self) -> None:
        self._running = False
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None

    # I/O ------------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.ctx.clock.now() if not self._threaded else time.monotonic()

    def _clamp(self, r: JointRates) -> JointRates:
        lim = self._limits
        p = max(-lim.pan_rate_max, min(lim.pan_rate_max, r.pan))
        t = max(-lim.tilt_rate_max, min(lim.tilt_rate_max, r.tilt))
        if (p, t) != (r.pan, r.tilt):
            self.counters["clamped"] += 1
        if not (math.isfinite(p) and math.isfinite(t)):
            p, t = 0.0, 0.0
        return JointRates(p, t)

    def _cycle(self, now: float) -> None:
        with self._cv:
            rates = self._desired if self._changed else None
            self._changed = False
        poll = now >= self._next_poll
        if rates is None and not poll:
            return
        if poll:
            self._next_poll = max(self._next_poll + 1.0 / self.cfg.poll_hz, now - 0.5)
            if self._next_poll <= now:
                self._next_poll = now + 1.0 / self.cfg.poll_hz
        with self._io:
            pos = self._exchange(rates, poll)
        if rates is not None:
            self.counters["speed_commands"] += 1
        if pos is not None:
            self.counters["polls"] += 1
            self._update_state(pos)

    def _update_state(self, pos: tuple[float, float]) -> None:
        t = self._now()  # the clock the stamps are on (simulated in lockstep runs)
        stamp = self.ctx.clock.now_ns()
        pr = tr = 0.0
        if self._last_poll is not None and t - self._last_poll[0] > 1e-4:
            t0, p0, q0 = self._last_poll
            pr, tr = (pos[0] - p0) / (t - t0), (pos[1] - q0) / (t - t0)
        self._last_poll = (t, pos[0], pos[1])
        self._joint_state = JointState(pos[0], pos[1], pr, tr, stamp)

    def _run(self) -> None:
        period = 1.0 / self.cfg.poll_hz
        while self._running:
            with self._cv:
                if not self._changed:
                    self._cv.wait(timeout=max(0.0, min(period,
                                                       self._next_poll - time.monotonic())))
            if not self._running:
                break
            try:
                self._cycle(time.monotonic())
            except DeviceError as e:
                self._on_fault(e)
                return
            except Exception as e:  # a bug must still end in a halt
                self._on_fault(DeviceError(f"{self.protocol}: I/O thread failed: "
                                           f"{type(e).__name__}: {e}"))
                return

    def _on_fault(self, e: DeviceError) -> None:
        """Refuse further commands at once, halt, then count the fault as handled.

        The counter moves last so that whoever sees ``faults`` go up also sees the halt
        attempted (``history``, ``ptu_halt``/``ptu_halt_failed``): the fault is handled then.
        """
        self._fault = e
        self.emit("ptu_fault", str(e), counters={**self.counters,
                                                  "faults": self.counters["faults"] + 1})
        self._safe_halt("fault")
        self.counters["faults"] += 1

    def _raise_fault(self) -> None:
        if self._fault is not None:
            raise self._fault

    def _safe_halt(self, why: str) -> None:
        """Send the halt; never raises (the port may be gone)."""
        if self.port is None:
            return
        with self._io:
            try:
                self.write(self._halt_bytes(), self.halt_text)
                self.counters["halts"] += 1
            except DeviceError as e:
                self.history.append(self.halt_text + " (failed)")
                self.emit("ptu_halt_failed", f"{self.protocol}: halt ({why}) not delivered: {e}",
                          why=why)
                return
        self._desired = JointRates.zero()
        self.emit("ptu_halt", f"{self.protocol}: halt sent ({why})", why=why)

    @property
    def limits(self) -> JointLimits:
        return self._limits

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        ex = self.exchange_ms.summary()
        out["exchange_ms_p50"] = ex.get("p50")
        out["exchange_ms_p99"] = ex.get("p99")
        out["link_utilisation"] = self.budget.get("utilisation")
        out["link_max_hz"] = self.budget.get("max_rate_hz")
        out["port"] = self.url
        out["baud"] = self.cfg.baud
        out["last_written"] = self.history[-1] if self.history else None
        return out

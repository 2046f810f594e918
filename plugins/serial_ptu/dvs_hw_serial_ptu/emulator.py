"""Byte-faithful emulators of a FLIR PTU (ASCII) and a Pelco-D pan-tilt, on a pty or TCP.

An emulator is a protocol model (:class:`FlirUnit`, :class:`PelcoUnit`: bytes in, timed bytes
out, joint motion in real time) served by :class:`EmulatorServer` on a pseudo-terminal
(``os.openpty``; the client opens the slave path with pyserial) or a TCP socket (the client
opens ``socket://127.0.0.1:PORT``). The server paces output at the configured baud rate (10
bits a byte, 8N1), so round-trip times are those of a real line, not of a pty. On a pty it also
reads the client's line settings: a client at another baud rate gets garbage, as on a wire.

The unit either integrates its own joints (acceleration, speed bounds, limits) or is attached to
a rig's ``joints`` object (``command(JointRates)``, ``state()``, ``limits``; e.g.
``PlanarRig.joints``), so the whole loop runs through serial bytes.

Faults are scheduled by command index (``KIND@N[xK][:ARG]``; ``xK`` repeats over K commands,
``x*`` forever) or injected at run time with :meth:`Unit.inject`: ``silence`` (no reply),
``garbage`` (random bytes instead of the reply), ``error`` (``! ...`` reply; FLIR), ``delay:S``
(reply S seconds late), ``limit:P|T`` (a stray ``!P``/``!T`` before the reply; FLIR),
``disconnect`` (the port goes away, like a pulled USB cable).
"""

from __future__ import annotations

import contextlib
import heapq
import math
import os
import random
import re
import select
import socket
import termios
import threading
import time
import tty
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from dvs_hw.types import JointLimits, JointRates, JointState

ARCSEC = math.pi / 180.0 / 3600.0
FAULT_KINDS = ("silence", "garbage", "error", "delay", "limit", "disconnect")
DISCONNECT = b"\x00__disconnect__"


class Joints(Protocol):
    """What an emulator drives: a rig's two joints (``PlanarRig.joints``)."""

    limits: JointLimits

    def command(self, rates: JointRates) -> None: ...

    def state(self) -> JointState: ...


@dataclass
class Fault:
    kind: str
    start: int
    count: int | None = 1  # None: forever
    arg: str | None = None

    def covers(self, index: int) -> bool:
        return index >= self.start and (self.count is None or index < self.start + self.count)


_FAULT_RE = re.compile(r"^(?P<kind>[a-z]+)(?:@(?P<start>\d+))?(?:x(?P<count>\d+|\*))?"
                       r"(?::(?P<arg>[^,]+))?$")


def parse_faults(spec: str | list[str] | tuple[str, ...]) -> list[Fault]:
    """``"garbage@20,delay@30x2:0.5,silence@100x*,limit@40:P,disconnect@200"``."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out = []
    for raw in (s.strip() for s in items):
        if not raw:
            continue
        m = _FAULT_RE.match(raw)
        if not m or m["kind"] not in FAULT_KINDS:
            raise ValueError(f"bad fault {raw!r}: expected KIND@N[xK][:ARG] with KIND one of "
                             f"{', '.join(FAULT_KINDS)} (e.g. garbage@20, silence@50x*, "
                             "delay@30:0.5, limit@40:P)")
        count: int | None = 1
        if m["count"] == "*":
            count = None
        elif m["count"]:
            count = int(m["count"])
        if m["kind"] == "delay":
            float(m["arg"] or "0.5")
        out.append(Fault(m["kind"], int(m["start"] or 0), count, m["arg"]))
    return out


@dataclass
class Output:
    """Bytes a unit sends in answer to a command, ``delay`` s after the command arrived."""

    data: bytes
    delay: float = 0.0


class Unit(ABC):
    """A protocol model: fed the bytes the client wrote, returns what the unit answers."""

    def __init__(self, faults: list[Fault] | None = None, seed: int = 0) -> None:
        self.faults: list[Fault] = list(faults or [])
        self.commands = 0  # commands received (the fault schedule's index)
        self.log: list[str] = []  # every command received, decoded, for tests
        self.lock = threading.RLock()
        self.rng = random.Random(seed)
        self.baud_ok = True
        self.buf = b""  # bytes received, not yet a complete command
        self.t_last = time.monotonic()  # motion integrated up to here

    def inject(self, kind: str, count: int | None = 1, arg: str | None = None,
               after: int = 0) -> None:
        """Apply fault ``kind`` to the next ``count`` commands, ``after`` commands from now."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}")
        with self.lock:
            self.faults.append(Fault(kind, self.commands + after, count, arg))

    def clear_faults(self) -> None:
        with self.lock:
            self.faults.clear()

    def _reply(self, reply: bytes) -> list[Output]:
        """Apply the faults scheduled for this command to its reply."""
        idx = self.commands
        self.commands += 1
        active = [f for f in self.faults if f.covers(idx)]
        delay = 0.0
        pre = b""
        for f in active:
            if f.kind == "disconnect":
                return [Output(DISCONNECT)]
            if f.kind == "silence":
                return []
            if f.kind == "garbage":
                reply = self.garbage()
            elif f.kind == "error":
                reply = self.error_reply(reply)
            elif f.kind == "delay":
                delay += float(f.arg or 0.5)
            elif f.kind == "limit":
                pre += self.limit_event(f.arg or "P")
        if not self.baud_ok:
            reply = self.garbage()
        out = []
        if pre:
            out.append(Output(pre))
        if reply:
            out.append(Output(reply, delay))
        return out

    def garbage(self) -> bytes:
        n = self.rng.randint(3, 9)
        return bytes(self.rng.choice(b"\x8f\xfe#~?\x13\xa5&%") for _ in range(n)) + b"\r\n"

    def error_reply(self, reply: bytes) -> bytes:
        return reply

    def limit_event(self, axis: str) -> bytes:
        return b""

    def power_up(self) -> list[tuple[float, bytes]]:
        """(delay from power-up, bytes) the unit prints when it powers up."""
        return []

    def feed(self, data: bytes) -> list[Output]:
        """Bytes the client wrote; what the unit answers to the commands they complete."""
        with self.lock:
            self.tick()
            self.buf += data
            return self._parse()

    @abstractmethod
    def _parse(self) -> list[Output]:
        """Execute the complete commands at the head of ``buf`` (consumed); their replies."""

    def _elapsed(self) -> float:
        """Seconds since the motion was last advanced (and mark it advanced to now)."""
        now = time.monotonic()
        dt, self.t_last = now - self.t_last, now
        return dt

    @staticmethod
    def _substeps(dt_total: float, step: float = 0.002) -> Iterator[float]:
        """``dt_total`` cut into integration steps of at most ``step``."""
        while dt_total > 1e-9:
            dt = min(step, dt_total)
            dt_total -= dt
            yield dt

    def segments(self, data: bytes) -> list[bytes]:
        """``data`` cut where commands may end, so each is fed when its last byte arrives."""
        return [data]

    def tick(self) -> bytes:
        """Advance motion to now; returns asynchronous output (limit events)."""
        return b""


# --------------------------------------------------------------------------------------------
# FLIR / Directed Perception PTU
# --------------------------------------------------------------------------------------------

@dataclass
class Axis:
    """One FLIR axis in positions (steps): bounds, profile and motion state."""

    name: str  # "Pan" / "Tilt"
    res: float  # arc-seconds per position
    pmin: int
    pmax: int
    lower: int = 31  # PL: lowest speed in CI mode
    upper: int = 2902  # PU
    base: int = 1000  # PB
    accel: int = 2000  # PA (pos/s^2)
    speed: int = 1000  # PS: desired speed (signed in CV)
    pos: float = 0.0
    vel: float = 0.0
    target: float | None = None  # CI position target

    @property
    def letter(self) -> str:
        return self.name[0]

    @property
    def rad(self) -> float:
        return self.res * ARCSEC


_CMD_RE = re.compile(r"^([A-Za-z_]+?)(-?\d+(?:\.\d+)?)?$")


def _fmt_res(r: float) -> str:
    return (f"{r:.6f}").rstrip("0").rstrip(".")


class FlirUnit(Unit):
    """A PTU-D46-like controller: echo on and verbose feedback at power-up, CI mode, limits
    enforced; ``*``/``* value``/``! text`` replies ended by CR LF; asynchronous ``!P``/``!T``
    when an axis runs into a limit; real-time trapezoidal motion."""

    BANNER = (b"Pan-Tilt Controller v3.2.1, (C)1988-2009 Directed Perception, Inc., "
              b"All Rights Reserved\r\nInitializing...\r\n")

    def __init__(self, *, joints: Joints | None = None, pan_res: float = 185.1428,
                 tilt_res: float | None = None, pan_limits: tuple[int, int] = (-3090, 3090),
                 tilt_limits: tuple[int, int] = (-907, 604), upper: int = 2902,
                 lower: int = 31, accel: int = 2000, echo: bool = True, verbose: bool = True,
                 banner: bool = True, reset_s: float = 0.3, faults: list[Fault] | None = None,
                 seed: int = 0) -> None:
        super().__init__(faults, seed)
        tilt_res = pan_res if tilt_res is None else tilt_res
        self.joints = joints
        if joints is not None:  # the attached mechanism defines limits and speed bounds
            lim = joints.limits
            pan_limits = (math.ceil(lim.pan_min / (pan_res * ARCSEC)),
                          math.floor(lim.pan_max / (pan_res * ARCSEC)))
            tilt_limits = (math.ceil(lim.tilt_min / (tilt_res * ARCSEC)),
                           math.floor(lim.tilt_max / (tilt_res * ARCSEC)))
            upper = int(min(lim.pan_rate_max / (pan_res * ARCSEC),
                            lim.tilt_rate_max / (tilt_res * ARCSEC)))
        self.pan = Axis("Pan", pan_res, *pan_limits, lower=lower, upper=upper, accel=accel)
        self.tilt = Axis("Tilt", tilt_res, *tilt_limits, lower=lower, upper=upper, accel=accel)
        self.echo = echo
        self.verbose = verbose
        self.banner = banner
        self.reset_s = reset_s
        self.mode = "I"  # CI independent / CV pure velocity
        self.exec_mode = "I"  # I immediate / S slaved / A await pending
        self.limits_on = True
        self.awaiting = 0  # pending 'A' replies
        self._async = b""
        self._sent_rates = (math.nan, math.nan)

    # motion --------------------------------------------------------------------------------
    def _axes(self) -> tuple[Axis, Axis]:
        return self.pan, self.tilt

    def _vcmd(self, ax: Axis) -> float:
        if ax.target is not None:
            d = ax.target - ax.pos
            vmax = abs(ax.speed) if ax.speed else ax.base
            v = math.copysign(min(vmax, math.sqrt(2.0 * ax.accel * abs(d))), d)
            return v
        return float(ax.speed) if self.mode == "V" else 0.0

    def _limit_hit(self, ax: Axis) -> None:
        ax.vel = 0.0
        ax.target = None
        if self.mode == "V":
            ax.speed = 0
        self._async += b"!" + ax.letter.encode()

    def tick(self) -> bytes:
        with self.lock:
            dt_total = self._elapsed()
            if self.joints is not None:
                self._tick_attached()
            else:
                for dt in self._substeps(dt_total):
                    for ax in self._axes():
                        self._step(ax, dt)
            if self.awaiting and all(a.target is None for a in self._axes()):
                self._async += b"*\r\n" * self.awaiting
                self.awaiting = 0
            out, self._async = self._async, b""
            return out

    def _step(self, ax: Axis, dt: float) -> None:
        v_cmd = self._vcmd(ax)
        dv = max(-ax.accel * dt, min(ax.accel * dt, v_cmd - ax.vel))
        ax.vel += dv
        ax.pos += ax.vel * dt
        if ax.target is not None and abs(ax.target - ax.pos) < 0.5 and abs(ax.vel) < ax.lower:
            ax.pos, ax.vel, ax.target = float(ax.target), 0.0, None
        if self.limits_on and (ax.pos > ax.pmax or ax.pos < ax.pmin):
            ax.pos = float(min(ax.pmax, max(ax.pmin, ax.pos)))
            self._limit_hit(ax)

    def _tick_attached(self) -> None:
        assert self.joints is not None
        st = self.joints.state()
        self.pan.pos = st.pan / self.pan.rad
        self.tilt.pos = st.tilt / self.tilt.rad
        for ax in self._axes():
            if ax.target is not None and abs(ax.target - ax.pos) < 1.0:
                ax.target = None
            v = self._vcmd(ax)
            if self.limits_on and ((ax.pos >= ax.pmax - 0.5 and v > 0)
                                   or (ax.pos <= ax.pmin + 0.5 and v < 0)):
                self._limit_hit(ax)
        rates = (self._vcmd(self.pan) * self.pan.rad, self._vcmd(self.tilt) * self.tilt.rad)
        if rates != self._sent_rates:
            self.joints.command(JointRates(*rates))
            self._sent_rates = rates

    # protocol ------------------------------------------------------------------------------
    def segments(self, data: bytes) -> list[bytes]:
        return [p for p in re.split(rb"(?<=[ \r\n])", data) if p]

    def power_up(self) -> list[tuple[float, bytes]]:
        if not self.banner:
            return []
        return [(0.05, self.BANNER), (self.reset_s, b"!T!T!P!P*\r\n")]

    def limit_event(self, axis: str) -> bytes:
        return b"!" + axis.upper()[:1].encode()

    def error_reply(self, reply: bytes) -> bytes:
        return b"! Illegal Command Entered\r\n"

    def _parse(self) -> list[Output]:
        out: list[Output] = []
        while True:
            m = re.search(rb"[ \r\n]", self.buf)
            if m is None:
                break
            tok = self.buf[: m.start()]
            self.buf = self.buf[m.end():]
            if not tok:
                continue
            text = tok.decode("latin-1")
            self.log.append(text)
            echo = tok + b" " if self.echo else b""  # echoed as it arrives, before ED acts
            body = self._execute(text)
            if body is None:  # 'A' await: the '*' comes when motion ends
                self.awaiting += 1
                continue
            out += self._reply(echo + body)
            pre = self.tick()
            if pre:
                out.append(Output(pre))
        return out

    def _q(self, verbose: str, terse: Any) -> bytes:
        return (f"* {verbose}" if self.verbose else f"* {terse}").encode() + b"\r\n"

    def _execute(self, text: str) -> bytes | None:
        m = _CMD_RE.match(text)
        if not m:
            return b"! Illegal Command Entered\r\n"
        cmd, arg = m[1].upper(), m[2]
        ok = b"*\r\n"
        if cmd[0] in "PT" and len(cmd) >= 2:
            ax = self.pan if cmd[0] == "P" else self.tilt
            rest = cmd[1:]
            r = self._axis_cmd(ax, rest, arg)
            if r is not None:
                return r
        n = None if arg is None else arg
        if cmd == "C" and n is None:
            return self._q("Control mode is " + ("pure velocity" if self.mode == "V"
                                                 else "independent"), "V" if self.mode == "V"
                           else "I")
        if cmd in ("CI", "CV") and n is None:
            self.mode = cmd[1]
            if self.mode == "V":
                for ax in self._axes():
                    ax.target = None
                    ax.speed = 0
            else:
                for ax in self._axes():
                    ax.speed = ax.base
            return ok
        if cmd in ("ED", "EE") and n is None:
            self.echo = cmd == "EE"
            return ok
        if cmd == "E" and n is None:
            return self._q("Echoing " + ("enabled" if self.echo else "disabled"),
                           "E" if self.echo else "D")
        if cmd in ("FT", "FV") and n is None:
            self.verbose = cmd == "FV"
            return ok
        if cmd == "F" and n is None:
            return self._q("Verbose mode" if self.verbose else "Terse mode",
                           "V" if self.verbose else "T")
        if cmd in ("LE", "LD") and n is None:
            self.limits_on = cmd == "LE"
            return ok
        if cmd == "L" and n is None:
            return self._q("Limit bounds are " + ("ENABLED" if self.limits_on else "DISABLED"),
                           "E" if self.limits_on else "D")
        if cmd in ("H", "HP", "HT") and n is None:
            for ax in self._axes():  # decelerate at PA to a stop
                if cmd == "H" or cmd[1] == ax.letter:
                    ax.target = None
                    if self.mode == "V":
                        ax.speed = 0
            return ok
        if cmd in ("I", "S") and n is None:
            self.exec_mode = cmd
            return ok
        if cmd == "A" and n is None:
            return None if any(a.target is not None for a in self._axes()) else ok
        if cmd in ("R", "RP", "RT") and n is None:
            for ax in self._axes():
                ax.target = 0.0
            return ok
        if cmd in ("DS", "DR", "DF", "RE", "RD") and n is None:
            return ok
        if cmd == "V" and n is None:
            return b"* " + self.BANNER.split(b"\r\n")[0] + b"\r\n"
        if cmd == "O" and n is None:
            return self._q("30.1 volts, 33C controller, 35C pan motor, 34C tilt motor",
                           "30.1 33 35 34")
        if cmd in ("_", "U") and n is not None:
            return ok
        return b"! Illegal Command Entered\r\n"

    def _axis_cmd(self, ax: Axis, rest: str, arg: str | None) -> bytes | None:
        name = ax.name
        ok = b"*\r\n"
        if arg is not None and "." in arg:
            return b"! Illegal Command Entered\r\n"
        n = None if arg is None else int(arg)
        if rest == "P":
            if n is None:
                return self._q(f"Current {name} position is {round(ax.pos)}", round(ax.pos))
            if self.limits_on and n > ax.pmax:
                return f"! Maximum allowable {name} position is {ax.pmax}\r\n".encode()
            if self.limits_on and n < ax.pmin:
                return f"! Minimum allowable {name} position is {ax.pmin}\r\n".encode()
            ax.target = float(n)
            if self.mode == "V" and ax.speed == 0:
                ax.speed = ax.base
            return ok
        if rest == "O":
            if n is None:
                t = 0 if ax.target is None else round(ax.target - ax.pos)
                return self._q(f"Target {name} position offset is {t}", t)
            return self._axis_cmd(ax, "P", str(round(ax.pos) + n))
        if rest == "S":
            if n is None:
                return self._q(f"Desired {name} speed is {ax.speed} positions/sec", ax.speed)
            if abs(n) > ax.upper:
                return f"! {name} speed cannot exceed {ax.upper} positions/sec\r\n".encode()
            if self.mode == "I" and n < ax.lower:
                return (f"! {name} speed cannot be less than {ax.lower} positions/sec\r\n"
                        .encode())
            ax.speed = n
            if self.mode == "V":
                ax.target = None
            return ok
        if rest == "R" and n is None:
            return self._q(f"{_fmt_res(ax.res)} seconds arc per {name} position",
                           _fmt_res(ax.res))
        bounds = {"N": ("Minimum", "pmin"), "X": ("Maximum", "pmax")}
        if rest in bounds and n is None:
            word, attr = bounds[rest]
            v = getattr(ax, attr)
            return self._q(f"{word} {name} position is {v}", v)
        settable = {"L": ("lower speed limit", "lower", "positions/sec"),
                    "U": ("upper speed limit", "upper", "positions/sec"),
                    "B": ("base speed", "base", "positions/sec"),
                    "A": ("acceleration", "accel", "positions/sec^2")}
        if rest in settable:
            word, attr, unit = settable[rest]
            if n is None:
                v = getattr(ax, attr)
                return self._q(f"{name} {word} is {v} {unit}", v)
            if n <= 0:
                return f"! {name} {word} must be positive\r\n".encode()
            setattr(ax, attr, n)
            return ok
        return None

    def sample(self) -> tuple[float, float, float]:
        """(time integrated to, pan, tilt) in positions: speeds measured from two samples are
        exact whatever the machine's load."""
        with self.lock:
            self.tick()
            return self.t_last, self.pan.pos, self.tilt.pos


# --------------------------------------------------------------------------------------------
# Pelco-D
# --------------------------------------------------------------------------------------------

def pelco_checksum(body: bytes) -> int:
    """Sum of address, c1, c2, d1, d2 modulo 256."""
    return sum(body) & 0xFF


def pelco_frame(addr: int, c1: int, c2: int, d1: int, d2: int) -> bytes:
    body = bytes((addr, c1, c2, d1, d2))
    return b"\xff" + body + bytes((pelco_checksum(body),))


class PelcoUnit(Unit):
    """A Pelco-D receiver: 7-byte frames, silent on a bad checksum or another address; speed
    bytes 0x00-0x3F map linearly to ``rate_max * byte / 63`` (0xFF: turbo, ``turbo`` x); pan
    and tilt position queries 0x51/0x53 answered 0x59/0x5B in hundredths of a degree
    (0-35999, negative angles wrapped); optional 4-byte ACK to other commands. Direction bits:
    left = +pan, down = +tilt (the joints' own signs)."""

    def __init__(self, *, joints: Joints | None = None, address: int = 1,
                 rate_max: float = 1.0, turbo: float = 1.5, accel: float = 20.0,
                 ack: bool = False, queries: bool = True,
                 pan_limits_deg: tuple[float, float] | None = None,
                 tilt_limits_deg: tuple[float, float] = (-90.0, 30.0),
                 faults: list[Fault] | None = None, seed: int = 0) -> None:
        super().__init__(faults, seed)
        self.joints = joints
        self.address = address
        self.rate_max = rate_max
        self.turbo = turbo
        self.accel = accel
        self.ack = ack
        self.queries = queries
        if joints is not None:
            lim = joints.limits
            self.lo = [lim.pan_min, lim.tilt_min]
            self.hi = [lim.pan_max, lim.tilt_max]
        else:
            p = pan_limits_deg or (-1e9, 1e9)
            self.lo = [math.radians(p[0]), math.radians(tilt_limits_deg[0])]
            self.hi = [math.radians(p[1]), math.radians(tilt_limits_deg[1])]
        self.q = [0.0, 0.0]
        self.qd = [0.0, 0.0]
        self.cmd = [0.0, 0.0]
        self._sent = (math.nan, math.nan)

    def segments(self, data: bytes) -> list[bytes]:
        return [data[i:i + 7] for i in range(0, len(data), 7)]

    def step_rate(self, byte: int) -> float:
        if byte == 0xFF:
            return self.rate_max * self.turbo
        return self.rate_max * min(byte, 0x3F) / 63.0

    def tick(self) -> bytes:
        with self.lock:
            dt_total = self._elapsed()
            if self.joints is not None:
                st = self.joints.state()
                self.q = [st.pan, st.tilt]
                cmd = list(self.cmd)
                for i in range(2):
                    if (self.q[i] >= self.hi[i] - 1e-4 and cmd[i] > 0) or \
                            (self.q[i] <= self.lo[i] + 1e-4 and cmd[i] < 0):
                        cmd[i] = 0.0
                if tuple(cmd) != self._sent:
                    self.joints.command(JointRates(*cmd))
                    self._sent = (cmd[0], cmd[1])
                return b""
            for dt in self._substeps(dt_total):
                for i in range(2):
                    dv = max(-self.accel * dt, min(self.accel * dt, self.cmd[i] - self.qd[i]))
                    self.qd[i] += dv
                    self.q[i] += self.qd[i] * dt
                    if self.q[i] > self.hi[i] or self.q[i] < self.lo[i]:
                        self.q[i] = min(self.hi[i], max(self.lo[i], self.q[i]))
                        self.qd[i] = 0.0
            return b""

    def _parse(self) -> list[Output]:
        out: list[Output] = []
        while True:
            i = self.buf.find(b"\xff")
            if i < 0:
                self.buf = b""
                break
            if i:
                self.buf = self.buf[i:]
            if len(self.buf) < 7:
                break
            frame = self.buf[:7]
            if pelco_checksum(frame[1:6]) != frame[6]:
                self.buf = self.buf[1:]  # resync on the next 0xFF
                continue
            self.buf = self.buf[7:]
            addr = frame[1]
            self.log.append(frame.hex(" "))
            if addr != self.address:
                continue
            reply = self._execute(frame)
            out += self._reply(reply)
            self.tick()
        return out

    def _execute(self, frame: bytes) -> bytes:
        addr, _c1, c2, d1, d2 = frame[1:6]  # c1: camera, iris, focus (ignored)
        alarm = 0x00  # no alarm inputs: the ACK's checksum is the frame's plus the alarm byte
        ack = bytes((0xFF, addr, alarm, (frame[6] + alarm) & 0xFF)) if self.ack else b""
        if c2 & 0x01:  # extended command
            if c2 in (0x51, 0x53):
                if not self.queries:
                    return b""
                self.tick()
                i = 0 if c2 == 0x51 else 1
                v = round(math.degrees(self.q[i]) * 100.0) % 36000
                return pelco_frame(addr, 0x00, c2 + 0x08, v >> 8, v & 0xFF)
            if c2 in (0x4B, 0x4D):
                return ack  # absolute moves are accepted but this receiver does not move
            return ack
        pan = tilt = 0.0
        if c2 & 0x02:  # right
            pan = -self.step_rate(d1)
        elif c2 & 0x04:  # left
            pan = self.step_rate(d1)
        if c2 & 0x08:  # up
            tilt = -self.step_rate(d2)
        elif c2 & 0x10:  # down
            tilt = self.step_rate(d2)
        self.cmd = [pan, tilt]
        self.tick()
        return ack

    def garbage(self) -> bytes:
        n = self.rng.randint(3, 7)
        return bytes(self.rng.choice(b"\x8f\xfe\x59\x13\xa5\x00") for _ in range(n))

    def sample(self) -> tuple[float, float, float]:
        """(time integrated to, pan, tilt) in rad."""
        with self.lock:
            self.tick()
            return self.t_last, self.q[0], self.q[1]


# --------------------------------------------------------------------------------------------
# transport
# --------------------------------------------------------------------------------------------

_BAUD_CONST = {getattr(termios, f"B{b}"): b for b in
               (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)
               if hasattr(termios, f"B{b}")}


@dataclass(order=True)
class _Event:
    t: float
    seq: int
    data: bytes = field(compare=False)
    feed: bool = field(default=False, compare=False)  # input arriving, not output to write


class EmulatorServer:
    """Serves a :class:`Unit` on a pseudo-terminal (``tcp_port=None``) or on TCP
    (``tcp_port=0`` picks a free port on 127.0.0.1). ``url`` is what a client opens.
    ``baud`` paces output (0: unpaced); on a pty a client at another baud gets garbage."""

    def __init__(self, unit: Unit, baud: int = 9600, tcp_port: int | None = None,
                 check_baud: bool = True) -> None:
        self.unit = unit
        self.baud = baud
        self.byte_s = 10.0 / baud if baud > 0 else 0.0
        self.check_baud = check_baud
        self.tcp_port = tcp_port
        self.url = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._events: list[_Event] = []
        self._seq = 0
        self._out_free = 0.0
        self._in_free = 0.0
        self._master: int | None = None
        self._slave: int | None = None
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._termios0: list[Any] | None = None
        self.powered = False
        self.disconnected = threading.Event()
        self.connections = 0

    # lifecycle -----------------------------------------------------------------------------
    def start(self) -> EmulatorServer:
        if self.tcp_port is None:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)  # no line discipline before the client configures it
            self._termios0 = termios.tcgetattr(self._master)
            self.url = os.ttyname(self._slave)
        else:
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind(("127.0.0.1", self.tcp_port))
            ls.listen(1)
            self._listener = ls
            self.url = f"socket://127.0.0.1:{ls.getsockname()[1]}"
        self._thread = threading.Thread(target=self._serve, name="ptu-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_port()
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def __enter__(self) -> EmulatorServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close_port(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    # serving -------------------------------------------------------------------------------
    def _schedule(self, t: float, data: bytes, feed: bool = False) -> None:
        self._seq += 1
        heapq.heappush(self._events, _Event(t, self._seq, data, feed))

    def _emit(self, data: bytes, ready: float) -> None:
        """Send ``data`` no earlier than ``ready``, after what is already on the line."""
        t = max(ready, self._out_free) + len(data) * self.byte_s
        if data == DISCONNECT:
            t = ready
        else:
            self._out_free = t
        self._schedule(t, data)

    def _power_up(self, now: float) -> None:
        self.powered = True
        self.connections += 1
        for delay, data in self.unit.power_up():
            self._emit(data, now + delay)

    def _fd_write(self, data: bytes) -> bool:
        try:
            if self._conn is not None:
                self._conn.sendall(data)
            elif self._master is not None:
                os.write(self._master, data)
            return True
        except OSError:
            return False

    def _poll_termios(self, now: float) -> None:
        """Power up when the client configures the pty; check its baud rate."""
        if self._master is None:
            return
        try:
            attrs = termios.tcgetattr(self._master)
        except termios.error:
            return
        if not self.powered and attrs != self._termios0:
            self._power_up(now)
        if self.powered and self.check_baud and self.baud > 0:
            client = _BAUD_CONST.get(attrs[4])
            self.unit.baud_ok = client is None or client == self.baud

    def _serve(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self._listener is not None and self._conn is None:
                r, _, _ = select.select([self._listener], [], [], 0.02)
                if r:
                    self._conn, _ = self._listener.accept()
                    self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._events.clear()
                    self._out_free = self._in_free = time.monotonic()
                    self._power_up(time.monotonic())
                continue
            if self._master is None and self._conn is None:
                time.sleep(0.01)
                continue
            self._poll_termios(now)
            while self._events and self._events[0].t <= now:
                ev = heapq.heappop(self._events)
                if ev.feed:  # a command's last byte has arrived: the unit acts on it now
                    for o in self.unit.feed(ev.data):
                        self._emit(o.data, ev.t + o.delay)
                    continue
                if ev.data == DISCONNECT:
                    self._disconnect()
                    break
                if not self._fd_write(ev.data):
                    self._drop_conn()
                    break
            if self._master is None and self._conn is None:
                continue
            fd: Any = self._conn if self._conn is not None else self._master
            wait = 0.005
            if self._events:
                wait = max(0.0, min(wait, self._events[0].t - time.monotonic()))
            try:
                r, _, _ = select.select([fd], [], [], wait)
            except (OSError, ValueError):
                self._drop_conn()
                continue
            if r:
                try:
                    data = self._conn.recv(4096) if self._conn is not None \
                        else os.read(self._master, 4096)  # type: ignore[arg-type]
                except OSError:
                    data = b""
                if not data:
                    self._drop_conn()
                    continue
                t_read = time.monotonic()
                self._poll_termios(t_read)  # the line settings the bytes were sent with
                # bytes the client wrote at once arrive one by one at the line rate: each
                # command takes effect, and is answered, when its last byte is in
                base = max(t_read, self._in_free)
                off = 0
                for seg in self.unit.segments(data):
                    off += len(seg)
                    self._schedule(base + off * self.byte_s, seg, feed=True)
                self._in_free = base + len(data) * self.byte_s
            asyn = self.unit.tick()
            if asyn:
                self._emit(asyn, time.monotonic())

    def _drop_conn(self) -> None:
        """The TCP client went away: wait for the next one (a pty never drops this way)."""
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None
            self.powered = False

    def _disconnect(self) -> None:
        """An injected unplug: the device disappears."""
        self.disconnected.set()
        self._events.clear()
        if self._conn is not None:
            self._drop_conn()
            return
        self._close_port()


def make_unit(protocol: str, joints: Joints | None = None, faults: str | list[str] = "",
              **kw: Any) -> Unit:
    fl = parse_faults(faults) if faults else []
    if protocol == "flir":
        return FlirUnit(joints=joints, faults=fl, **kw)
    if protocol == "pelco":
        return PelcoUnit(joints=joints, faults=fl, **kw)
    raise ValueError(f"unknown protocol {protocol!r}: flir or pelco")

"""FLIR / Directed Perception PTU (D46/E46/D48E) over its ASCII protocol, in pure velocity mode.

Configure: wait out the power-up banner and reset, send ``ED FT`` (echo off, terse), flush,
then query resolution ``PR TR`` (arc-seconds per position, fractional), limits ``PN PX TN
TX``, speed bounds ``PL PU TL TU``, set ``CV`` and read the position. Run: signed ``PS``/``TS``
(positions/s, ``round(omega / resolution)``) only when they change, ``PP TP`` at ``poll_hz``,
several commands per write with one reply each in order. Replies: ``*``, ``* value``,
``! text``; asynchronous ``!P``/``!T`` (limit hit) and ``!D`` (cable) may appear anywhere and
are taken out before parsing. Verbose replies (``* Current Pan position is 12``) and echoed
commands (``PP * 12``) parse too, so a unit whose ``FT``/``ED`` did not take still works; with
``echo: true`` the driver keeps echo on and matches each reply to its command's echo, the
exact way to stay in step (MRPT's), at twice the bytes.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any, ClassVar, Literal

from pydantic import Field

from dvs_hw.interfaces import DeviceError
from dvs_hw.types import JointLimits, JointRates

from .common import SerialPtuBase, SerialPtuConfig, Transient
from .emulator import ARCSEC, FlirUnit, Unit, parse_faults

_ASYNC = re.compile(r"!([PTD])(?![a-z])")
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


class FlirPtuConfig(SerialPtuConfig):
    plugin: Literal["flir_ptu"] = "flir_ptu"
    echo: bool = Field(False, description="keep echo on and match replies to their command")
    acceleration: int | None = Field(None, gt=0, description="PA/TA to set (positions/s^2); "
                                     "None keeps the unit's")
    max_rate: float | None = Field(None, gt=0, description="rad/s cap below the unit's PU")
    reset_timeout_s: float = Field(30.0, gt=0, description="wait for a power-up reset to end")
    sync_quiet_s: float = Field(0.25, gt=0, description="silence that ends the power-up text")


def parse_reply(line: str) -> tuple[str, str, str]:
    """``(echo, status, text)`` of one reply line, status ``*``, ``!`` or ``''`` (not a reply)."""
    i_ok = line.find("*")
    i_err = line.find("!")
    idx = [i for i in (i_ok, i_err) if i >= 0]
    if not idx:
        return line.strip(), "", ""
    i = min(idx)
    return line[:i].strip(), line[i], line[i + 1:].strip()


def first_number(text: str) -> float | None:
    m = _NUMBER.search(text)
    return float(m.group()) if m else None


class FlirPtu(SerialPtuBase):
    """The FLIR PTU as a :class:`PanTiltActuator` (entry point ``flir_ptu``)."""

    Config = FlirPtuConfig
    protocol: ClassVar[str] = "FLIR PTU"

    def __init__(self, config: FlirPtuConfig | None = None, context: Any = None) -> None:
        super().__init__(config, context)
        self._rx = b""
        self.res = (185.1428, 185.1428)  # arc-seconds per position (pan, tilt)
        self.pos_limits = (-3090, 3090, -907, 604)
        self.speed_bounds = (31, 2902, 31, 2902)
        self.mode = "?"
        self._sent: list[int | None] = [None, None]
        self.info: dict[str, Any] = {}
        self._threaded = False
        self._hit: set[int] = set()
        # queries whose answers the handshake learnt: each retry after a lost reply starts
        # with another of them, so the replies to it are told from any earlier try's
        self._markers: list[tuple[tuple[str, str], tuple[float, float]]] = []
        self._marker_next: int | None = None  # the marker the next write starts with
        self._markers_used = 0  # since the last exchange that came back in step

    # units ---------------------------------------------------------------------------------
    def rad_per_pos(self, axis: int) -> float:
        return self.res[axis] * ARCSEC

    def speed_to_pos(self, omega: float, axis: int) -> int:
        """Signed positions/s for ``omega`` rad/s, clamped to the unit's upper bound."""
        sign = self.cfg.pan_sign if axis == 0 else self.cfg.tilt_sign
        n = round(sign * omega / self.rad_per_pos(axis))
        upper = self.speed_bounds[1 if axis == 0 else 3]
        if abs(n) > upper:
            self.counters["clamped"] += 1
            n = int(math.copysign(upper, n))
        return n

    def pos_to_rad(self, pos: float, axis: int) -> float:
        sign = self.cfg.pan_sign if axis == 0 else self.cfg.tilt_sign
        return sign * pos * self.rad_per_pos(axis)

    # emulator ------------------------------------------------------------------------------
    def _make_unit(self, joints: Any) -> Unit:
        o = self.cfg.emulator
        return FlirUnit(joints=joints, pan_res=o.pan_res, echo=o.echo, verbose=o.verbose,
                        banner=o.banner, reset_s=o.reset_s, faults=parse_faults(o.faults))

    # line I/O ------------------------------------------------------------------------------
    def _async_tokens(self, line: str) -> str:
        for m in _ASYNC.finditer(line):
            axis = m.group(1)
            if axis == "D":
                raise DeviceError(f"{self.protocol} on {self.url}: the unit reports a cable "
                                  "disconnect (!D): check the cable between controller and "
                                  "head")
            self.counters["limit_events"] += 1
            i = 0 if axis == "P" else 1
            self._sent[i] = None  # the unit stopped that axis: resend the next speed
            self._hit.add(i)
            self.emit("ptu_limit", f"{self.protocol}: {'pan' if i == 0 else 'tilt'} axis hit "
                      "its limit (!" + axis + ")", axis="pan" if i == 0 else "tilt")
        return _ASYNC.sub("", line)

    def _next_line(self, what: str, deadline: float) -> str:
        """The next non-empty reply line, asynchronous ``!P``/``!T`` events taken out; Transient
        ``timeouts`` when none is complete by ``deadline``."""
        while True:
            while b"\n" in self._rx:
                raw, self._rx = self._rx.split(b"\n", 1)
                line = self._async_tokens(raw.decode("latin-1")).strip()
                if line:
                    return line
            if time.monotonic() >= deadline:
                got = f", got {self._rx!r}" if self._rx else ""
                raise Transient("timeouts", f"{what}: no reply in time{got}")
            self._rx += self.read_some(deadline)

    def _next_reply(self, cmd: str, deadline: float) -> tuple[str, str]:
        """(status, text) of the next reply line; stale echoed replies are skipped."""
        while True:
            line = self._next_line(cmd, deadline)
            echo, status, text = parse_reply(line)
            if not status:
                raise Transient("garbled", f"{cmd}: unexpected reply {line!r}")
            if self.cfg.echo and echo.upper().split()[-1:] != [cmd.upper()]:
                self.counters["stale_replies"] += 1
                continue
            return status, text

    def transact(self, cmds: list[str]) -> list[str]:
        """Send ``cmds`` in one write; the text after ``*`` of each reply. Raises Transient.
        After a resync (:meth:`_resync`) the write starts with a marker query pair."""
        marker = self._markers[self._marker_next] if self._marker_next is not None else None
        self._marker_next = None
        out = (" ".join(marker[0]) + " " if marker else "") + " ".join(cmds) + " "
        self._rx = b""
        self.write(out.encode("ascii"), out.strip())
        n_replies = len(cmds) + (2 if marker else 0)
        expect = len(out) * (2 if self.cfg.echo else 1) + 12 * n_replies
        deadline = time.monotonic() + expect * self.byte_s + self.cfg.timeout_s
        if marker:
            self._skip_to_marker(marker, deadline)
        texts, errors = [], []
        for c in cmds:
            status, text = self._next_reply(c, deadline)
            if status == "!":
                errors.append(f"{c}: ! {text}")
            texts.append(text)
        if errors:
            raise Transient("unit_errors", "; ".join(errors))
        for c, t in zip(cmds, texts, strict=True):
            is_query = not any(ch.isdigit() for ch in c)
            if not is_query and t and _NUMBER.fullmatch(t):
                raise Transient("garbled", f"{c}: got a value {t!r} for a command (out of step)")
        self._markers_used = 0  # in step again
        return texts

    def _skip_to_marker(self, marker: tuple[tuple[str, str], tuple[float, float]],
                        deadline: float) -> None:
        """Read reply lines until the marker's two known answers come back in a row; the lines
        before them answered earlier, failed tries (counted ``stale_replies``)."""
        (q0, q1), (v0, v1) = marker
        seen: list[float | None] = []
        try:
            while True:
                _, status, text = parse_reply(self._next_line(f"{q0} {q1} (resync)", deadline))
                seen.append(first_number(text) if status == "*" else None)
                a, b = seen[-2:] if len(seen) >= 2 else (None, None)
                if (a is not None and b is not None and math.isclose(a, v0)
                        and math.isclose(b, v1)):
                    self.counters["stale_replies"] += len(seen) - 2
                    return
        except Transient:
            self.counters["stale_replies"] += len(seen)
            raise

    def numbers(self, cmds: list[str]) -> list[float]:
        texts = self.transact(cmds)
        vals = []
        for c, t in zip(cmds, texts, strict=True):
            v = first_number(t)
            if v is None:
                raise Transient("garbled", f"{c}: reply {t!r} carries no number (out of step)")
            vals.append(v)
        return vals

    # protocol ------------------------------------------------------------------------------
    def _sync(self) -> None:
        """Wait out the power-up banner/reset, turn echo and verbose feedback off, flush."""
        c = self.cfg
        text = self.drain(quiet_s=c.sync_quiet_s, max_s=c.reset_timeout_s)
        if b"Initializing" in text and b"*" not in text.rsplit(b"Initializing", 1)[1]:
            self.emit("ptu_sync", f"{self.protocol}: unit is resetting, waiting up to "
                      f"{c.reset_timeout_s:g} s")
            t_end = time.monotonic() + c.reset_timeout_s
            while time.monotonic() < t_end and b"*" not in text.rsplit(b"Initializing", 1)[1]:
                text += self.read_some(t_end)
        self.info["power_up_text"] = text.decode("latin-1").strip()
        self.write(b"EE FT " if c.echo else b"ED FT ", "EE FT" if c.echo else "ED FT")
        self.drain(quiet_s=max(0.1, 40 * self.byte_s), max_s=2.0)
        self._rx = b""

    def _handshake(self) -> None:
        self._sync()
        pr, tr = self.retrying("resolution (PR TR)", lambda: self.numbers(["PR", "TR"]))
        if pr <= 0 or tr <= 0:
            raise DeviceError(f"{self.protocol}: nonsensical resolution {pr}, {tr}")
        self.res = (pr, tr)
        pn, px, tn, tx = (int(v) for v in self.retrying(
            "limits (PN PX TN TX)", lambda: self.numbers(["PN", "PX", "TN", "TX"])))
        self.pos_limits = (pn, px, tn, tx)
        pl, pu, tl, tu = (int(v) for v in self.retrying(
            "speed bounds (PL PU TL TU)", lambda: self.numbers(["PL", "PU", "TL", "TU"])))
        self.speed_bounds = (pl, pu, tl, tu)
        known = [(("PR", "TR"), (pr, tr)), (("PN", "PX"), (pn, px)), (("TN", "TX"), (tn, tx)),
                 (("PU", "TU"), (pu, tu)), (("PL", "TL"), (pl, tl))]
        self._markers = [m for i, m in enumerate(known)  # answers told apart from each other
                         if all(m[1] != o[1] for o in known[:i])]
        if self.cfg.acceleration:
            a = self.cfg.acceleration
            self.retrying("acceleration", lambda: self.transact([f"PA{a}", f"TA{a}"]))
        self.retrying("velocity mode (CV)", lambda: self.transact(["CV"]))
        self.mode = "CV"
        pos = self.retrying("position (PP TP)", lambda: self.numbers(["PP", "TP"]))
        self._update_state((self.pos_to_rad(pos[0], 0), self.pos_to_rad(pos[1], 1)))
        self._limits = self._joint_limits()
        self.info.update(resolution_arcsec=self.res, position_limits=self.pos_limits,
                         speed_bounds=self.speed_bounds, mode=self.mode,
                         position_steps=(int(pos[0]), int(pos[1])))
        self.emit("ptu_ready", f"{self.protocol} on {self.url}: {pr:g}/{tr:g} arcsec per "
                  f"position, pan {pn}..{px}, tilt {tn}..{tx}, speed <= {pu}/{tu} pos/s",
                  **{k: v for k, v in self.info.items() if k != "power_up_text"})

    def _joint_limits(self) -> JointLimits:
        pn, px, tn, tx = self.pos_limits
        p = sorted((self.pos_to_rad(pn, 0), self.pos_to_rad(px, 0)))
        t = sorted((self.pos_to_rad(tn, 1), self.pos_to_rad(tx, 1)))
        pr = self.speed_bounds[1] * self.rad_per_pos(0)
        tr = self.speed_bounds[3] * self.rad_per_pos(1)
        if self.cfg.max_rate:
            pr, tr = min(pr, self.cfg.max_rate), min(tr, self.cfg.max_rate)
        return JointLimits(p[0], p[1], t[0], t[1], pr, tr)

    def _enter_velocity(self) -> None:
        self.retrying("velocity mode (CV PS0 TS0)",
                      lambda: self.transact(["CV", "PS0", "TS0"]))
        self._sent = [0, 0]

    def _exchange(self, rates: JointRates | None, poll: bool) -> tuple[float, float] | None:
        cmds: list[str] = []
        new = list(self._sent)
        if rates is not None:
            for i, w in enumerate((rates.pan, rates.tilt)):
                n = self.speed_to_pos(w, i)
                if n != self._sent[i]:
                    cmds.append(f"{'PT'[i]}S{n}")
                    new[i] = n
        if poll:
            cmds += ["PP", "TP"]
        if not cmds:
            return None
        nset = len(cmds) - (2 if poll else 0)

        def go() -> list[float | None]:
            texts = self.transact(cmds)
            vals = [first_number(t) for t in texts[nset:]]
            if None in vals:
                raise Transient("garbled", f"position reply {texts[nset:]} carries no number")
            return vals

        self._hit.clear()
        vals = self.retrying("speed/position exchange", go)
        for i in range(2):
            self._sent[i] = None if i in self._hit else new[i]
        if not poll:
            return None
        return self.pos_to_rad(vals[0], 0), self.pos_to_rad(vals[1], 1)

    def _halt_bytes(self) -> bytes:
        self._sent = [0, 0]
        return b"H "

    def _resync(self, kind: str) -> None:
        """FLIR replies do not say what they answer (``* 1234`` could be any position): a
        reply to a timed-out try that came late would be taken for the next exchange's, one
        poll behind, for good. So after a timeout the line must stay quiet as long as a reply
        was allowed (what comes late by less is drained), and the retry starts with a query
        pair whose answers the handshake learnt (``PR TR``, then ``PN PX``, ``TN TX``, ...: a
        different one for each retry in a row, since the try that carried the last one may be
        late itself) and discards every line until they come back in a row. The unit answers
        in order, so what precedes them is stale. A ``!`` reply came in step."""
        if kind == "timeouts":
            t = self.cfg.timeout_s
            self.drain(quiet_s=max(0.03, 20 * self.byte_s, t), max_s=2 * t + 0.1)
        else:
            super()._resync(kind)
        if kind != "unit_errors" and self._markers:
            self._marker_next = self._markers_used % len(self._markers)
            self._markers_used += 1

    def link_bytes(self) -> tuple[int, int]:
        d = len(str(max(self.speed_bounds[1], self.speed_bounds[3]))) + 1
        w = len(str(max(abs(v) for v in self.pos_limits))) + 1
        echo = 2 if self.cfg.echo else 1
        update = echo * 2 * (2 + d + 1) + 2 * 3  # "PS-1114 TS-1114 " + 2x "*\r\n"
        poll = echo * 6 + 2 * (2 + w + 2)  # "PP TP " + 2x "* -3090\r\n"
        return update, poll

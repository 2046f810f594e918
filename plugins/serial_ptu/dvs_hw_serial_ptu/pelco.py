"""Pelco-D pan-tilt over RS-485/RS-232: open-loop velocity, position feedback where the
receiver answers the 0x51/0x53 queries.

Frame ``FF addr c1 c2 d1 d2 ck`` with ``ck = (addr + c1 + c2 + d1 + d2) & 0xFF``. Direction
bits in c2: b1 right, b2 left, b3 up, b4 down; d1 pan speed, d2 tilt speed, 0x00-0x3F. The
speed-byte scale is vendor-specific and non-linear: ``rad_s_per_step`` must be calibrated
(``dvs-hw ptu-probe --protocol pelco --move`` measures it where queries work). A rate maps to
``clamp(round(|omega| / rad_s_per_step), 1, 63)``; zero sends the stop frame. Mapping: left =
+pan, down = +tilt in the joints' signs (flip with ``pan_sign``/``tilt_sign``). Receivers stay
silent on a bad checksum or another address, so a missing answer is only an error where one is
expected (queries, or every command with ``ack: true``); without both the link is blind and
the driver dead-reckons the position from what it commanded.
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar, Literal

from pydantic import Field

from dvs_hw.interfaces import DeviceError
from dvs_hw.types import JointLimits, JointRates

from .common import SerialPtuBase, SerialPtuConfig, Transient
from .emulator import PelcoUnit, Unit, parse_faults, pelco_checksum, pelco_frame


class PelcoDConfig(SerialPtuConfig):
    plugin: Literal["pelco_d"] = "pelco_d"
    baud: int = Field(2400, gt=0, description="2400 is the usual default; 4800/9600 common")
    poll_hz: float = Field(10.0, gt=0)
    address: int = Field(1, ge=1, le=255, description="receiver address (1-based)")
    rad_s_per_step: float = Field(1.0 / 63.0, gt=0, description="calibrated rad/s per speed "
                                  "step (0x3F = 63 steps)")
    query_position: bool = Field(True, description="poll 0x51/0x53 (false: dead reckoning)")
    ack: bool = Field(False, description="the receiver answers each command with a 4-byte ACK")
    pan_min_deg: float = -180.0
    pan_max_deg: float = 180.0
    tilt_min_deg: float = -90.0
    tilt_max_deg: float = 30.0


def parse_frames(buf: bytes) -> tuple[list[bytes], bytes, int]:
    """Valid 7-byte frames in ``buf``, the unconsumed tail, and the count of bytes skipped
    while resynchronising on 0xFF (noise, echo on a 2-wire bus, bad checksums)."""
    frames: list[bytes] = []
    skipped = 0
    while True:
        i = buf.find(b"\xff")
        if i < 0:
            return frames, b"", skipped + len(buf)
        skipped += i
        buf = buf[i:]
        if len(buf) < 7:
            return frames, buf, skipped
        if pelco_checksum(buf[1:6]) == buf[6]:
            frames.append(buf[:7])
            buf = buf[7:]
        else:
            buf = buf[1:]
            skipped += 1


def angle_from_hundredths(v: int) -> float:
    """0..35999 hundredths of a degree to radians in (-pi, pi]."""
    deg = (v % 36000) / 100.0
    if deg > 180.0:
        deg -= 360.0
    return math.radians(deg)


class PelcoD(SerialPtuBase):
    """A Pelco-D receiver as a :class:`PanTiltActuator` (entry point ``pelco_d``)."""

    Config = PelcoDConfig
    protocol: ClassVar[str] = "Pelco-D"
    halt_text: ClassVar[str] = "STOP"

    def __init__(self, config: PelcoDConfig | None = None, context: Any = None) -> None:
        super().__init__(config, context)
        self._rx = b""
        self._sent: tuple[int, int, int] | None = None  # (c2, d1, d2) last sent
        self._dead = [0.0, 0.0]
        self._dead_t: float | None = None
        self._cmd_rate = (0.0, 0.0)
        self.info: dict[str, Any] = {}

    def _make_unit(self, joints: Any) -> Unit:
        o = self.cfg.emulator
        return PelcoUnit(joints=joints, address=self.cfg.address, rate_max=o.rate_max,
                         ack=o.ack, faults=parse_faults(o.faults))

    # frames --------------------------------------------------------------------------------
    def frame(self, c1: int, c2: int, d1: int, d2: int) -> bytes:
        return pelco_frame(self.cfg.address, c1, c2, d1, d2)

    def speed_byte(self, omega: float) -> int:
        if omega == 0.0:
            return 0
        return max(1, min(0x3F, round(abs(omega) / self.cfg.rad_s_per_step)))

    def motion_bytes(self, rates: JointRates) -> tuple[int, int, int]:
        """(c2, d1, d2) for a rate command; (0, 0, 0) is the stop frame."""
        p = self.cfg.pan_sign * rates.pan
        t = self.cfg.tilt_sign * rates.tilt
        d1, d2 = self.speed_byte(p), self.speed_byte(t)
        c2 = 0
        if d1:
            c2 |= 0x04 if p > 0 else 0x02  # left / right
        if d2:
            c2 |= 0x10 if t > 0 else 0x08  # down / up
        return c2, d1, d2

    def _read_frame(self, deadline: float, what: str, length: int = 7) -> bytes:
        while True:
            if length == 4:
                i = self._rx.find(b"\xff")
                if i >= 0 and len(self._rx) >= i + 4:
                    f, self._rx = self._rx[i:i + 4], self._rx[i + 4:]
                    return f
            else:
                frames, rest, skipped = parse_frames(self._rx)
                if frames:
                    self._rx = b"".join(frames[1:]) + rest
                    if skipped:
                        self.counters["garbled"] += 1
                    return frames[0]
            if time.monotonic() >= deadline:
                got = f", got {self._rx.hex(' ')}" if self._rx else ""
                kind = "garbled" if self._rx else "timeouts"
                raise Transient(kind, f"{what}: no valid reply in time{got}")
            self._rx += self.read_some(deadline)

    def _deadline(self, nbytes: int) -> float:
        return time.monotonic() + nbytes * self.byte_s + self.cfg.timeout_s

    def send(self, frame: bytes, label: str) -> None:
        self._rx = b""
        self.write(frame, label)
        if self.cfg.ack:
            f = self._read_frame(self._deadline(11), f"ACK to {label}", length=4)
            # an ACK carries the checksum of the frame it answers plus its alarm byte
            if f[3] != (frame[6] + f[2]) & 0xFF:
                raise Transient("garbled", f"{label}: ACK {f.hex(' ')} is not for this frame "
                                f"(checksum {frame[6]:#04x} + alarm {f[2]:#04x})")
            if f[1] != self.cfg.address or f[2] != 0:
                raise Transient("unit_errors", f"{label}: ACK {f.hex(' ')} reports alarm "
                                f"{f[2]:#04x}" if f[1] == self.cfg.address else
                                f"{label}: ACK from address {f[1]}")

    def query(self, opcode: int, label: str) -> float:
        self._rx = b""
        self.write(self.frame(0, opcode, 0, 0), label)
        want = opcode + 0x08
        f = self._read_frame(self._deadline(14), label)
        if f[1] != self.cfg.address or f[3] != want:
            raise Transient("garbled", f"{label}: reply {f.hex(' ')} is not opcode {want:#04x} "
                            f"from address {self.cfg.address} (out of step)")
        return angle_from_hundredths((f[4] << 8) | f[5])

    def read_position(self) -> tuple[float, float]:
        pan = self.query(0x51, "query pan (0x51)")
        tilt = self.query(0x53, "query tilt (0x53)")
        return self.cfg.pan_sign * pan, self.cfg.tilt_sign * tilt

    # lifecycle -----------------------------------------------------------------------------
    def _handshake(self) -> None:
        self.drain(quiet_s=0.05, max_s=0.5)
        c = self.cfg
        if c.query_position:
            pos = self.retrying("position query", self.read_position)
            self._update_state(pos)
            self._dead = list(pos)
        elif c.ack:
            self.retrying("stop", lambda: self.send(self.frame(0, 0, 0, 0), "STOP"))
        else:
            self.emit("ptu_blind", "Pelco-D without queries or ACK: the unit's presence cannot "
                      "be checked; positions are dead-reckoned from commands")
        r = math.radians
        rate = 63 * c.rad_s_per_step
        self._limits = JointLimits(r(c.pan_min_deg), r(c.pan_max_deg), r(c.tilt_min_deg),
                                   r(c.tilt_max_deg), rate, rate)
        self.info = {"address": c.address, "feedback": "query" if c.query_position else
                     "dead-reckoning", "rad_s_per_step": c.rad_s_per_step,
                     "rate_max": rate, "position_rad": self._joint_state.position().tolist()}
        self.emit("ptu_ready", f"Pelco-D address {c.address} on {self.url}: feedback "
                  f"{self.info['feedback']}, {rate:.3f} rad/s at 0x3F", **self.info)

    def _enter_velocity(self) -> None:
        self.retrying("stop", lambda: self.send(self.frame(0, 0, 0, 0), "STOP"))
        self._sent = (0, 0, 0)
        self._dead_t = self._now()

    def _exchange(self, rates: JointRates | None, poll: bool) -> tuple[float, float] | None:
        if rates is not None:
            mb = self.motion_bytes(rates)
            if mb != self._sent:
                label = "STOP" if mb == (0, 0, 0) else f"MOVE c2={mb[0]:#04x} {mb[1]} {mb[2]}"
                self.retrying(label, lambda: self.send(self.frame(0, *mb), label))
                self._sent = mb
                self._dead_reckon()
                step = self.cfg.rad_s_per_step
                sp = (1 if mb[0] & 0x04 else -1) * mb[1] * step
                st = (1 if mb[0] & 0x10 else -1) * mb[2] * step
                self._cmd_rate = (self.cfg.pan_sign * sp, self.cfg.tilt_sign * st)
        if not poll:
            return None
        if self.cfg.query_position:
            return self.retrying("position query", self.read_position)
        self._dead_reckon()
        return self._dead[0], self._dead[1]

    def _dead_reckon(self) -> None:
        now = self._now()  # the loop's clock in lockstep runs, as the unit's motion is
        if self._dead_t is not None:
            dt = now - self._dead_t
            lim = self._limits
            self._dead[0] = min(lim.pan_max, max(lim.pan_min, self._dead[0] +
                                                 self._cmd_rate[0] * dt))
            self._dead[1] = min(lim.tilt_max, max(lim.tilt_min, self._dead[1] +
                                                  self._cmd_rate[1] * dt))
        self._dead_t = now

    def _halt_bytes(self) -> bytes:
        self._dead_reckon()
        self._sent = (0, 0, 0)
        self._cmd_rate = (0.0, 0.0)
        return self.frame(0, 0, 0, 0)

    def link_bytes(self) -> tuple[int, int]:
        update = 7 + (4 if self.cfg.ack else 0)
        poll = 28 if self.cfg.query_position else 0  # 2 x (7 out + 7 back)
        return update, poll


__all__ = ["DeviceError", "PelcoD", "PelcoDConfig", "angle_from_hundredths", "parse_frames"]

"""The safety layer between the controller and the actuator (DESIGN.md section 5).

Rules, in order: rate limit (direction-preserving: the whole vector is scaled), acceleration
limit (the change from the last command is scaled, so the direction of the change holds),
position-aware bound (a joint rate never carries a joint past its soft limit within one
period: ``[(q_min - q)/dt, (q_max - q)/dt]``), then the watchdog (no fresh frame or no fresh
track within a timeout: zero). A lost target holds (zero rate). Each rule reports when it
starts and stops intervening, so the record shows every intervention as an event without one
event per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .types import Event, FloatArray, JointLimits, JointRates, JointState


class SafetyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rate_max: tuple[float, float] | None = Field(
        None, description="pan, tilt rate limits (rad/s); None: the actuator's limits")
    accel_max: tuple[float, float] = Field((20.0, 20.0), description="pan, tilt (rad/s^2)")
    soft_limits_deg: tuple[float, float, float, float] | None = Field(
        None, description="pan_min, pan_max, tilt_min, tilt_max (deg), within the device's")
    limit_margin_deg: float = Field(0.5, ge=0, description="stay this far inside soft limits")
    frame_timeout_s: float = Field(0.5, gt=0, description="watchdog: max age of the last frame")
    track_timeout_s: float = Field(0.5, gt=0, description="watchdog: max age of the last good "
                                   "track before the hold becomes a watchdog stop")
    on_lost: Literal["hold", "abort"] = Field(
        "hold", description="hold: zero rate and keep trying to re-acquire; abort: end the run "
        "after lost_abort_s")
    lost_abort_s: float = Field(5.0, gt=0, description="with on_lost=abort: lost this long ends"
                                " the run")


@dataclass
class SafetyResult:
    rates: JointRates
    active: tuple[str, ...] = ()
    abort: str | None = None


@dataclass
class _Episode:
    since_ns: int
    ticks: int = 0


@dataclass
class Safety:
    """Stateful filter; call :meth:`filter` once per tick with the loop's time."""

    config: SafetyConfig
    limits: JointLimits
    events: list[Event] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = self.config
        lim = self.limits
        if c.rate_max is not None:
            lim = lim.intersect(JointLimits(-math.inf, math.inf, -math.inf, math.inf,
                                            c.rate_max[0], c.rate_max[1]))
        if c.soft_limits_deg is not None:
            a, b, d, e = (math.radians(x) for x in c.soft_limits_deg)
            if a >= b or d >= e:
                raise ValueError(f"safety.soft_limits_deg {c.soft_limits_deg}: each min must be"
                                 " below its max")
            lim = lim.intersect(JointLimits(a, b, d, e, math.inf, math.inf))
        m = math.radians(c.limit_margin_deg)
        self.lower = lim.lower() + m
        self.upper = lim.upper() - m
        self.rate_max = lim.rate_max()
        self.accel_max = np.asarray(c.accel_max, float)
        self.last = np.zeros(2)
        self._episodes: dict[str, _Episode] = {}
        self._last_frame_ns: int | None = None
        self._last_track_ns: int | None = None
        self._lost_since_ns: int | None = None

    # bookkeeping ----------------------------------------------------------------------
    def _note(self, kind: str, now_ns: int, active: bool, message: str = "",
              data: dict[str, object] | None = None) -> None:
        ep = self._episodes.get(kind)
        if active and ep is None:
            self._episodes[kind] = _Episode(now_ns, 1)
            self.counts[kind] = self.counts.get(kind, 0) + 1
            self.events.append(Event(f"safety.{kind}", now_ns, message, dict(data or {})))
        elif active and ep is not None:
            ep.ticks += 1
        elif not active and ep is not None:
            del self._episodes[kind]
            self.events.append(Event(f"safety.{kind}.end", now_ns,
                                     f"{kind} released after {ep.ticks} ticks",
                                     {"ticks": ep.ticks,
                                      "duration_s": (now_ns - ep.since_ns) * 1e-9}))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    def saw_frame(self, stamp_ns: int) -> None:
        self._last_frame_ns = stamp_ns

    # the filter -----------------------------------------------------------------------
    def filter(self, desired: JointRates | None, state: JointState, now_ns: int, dt: float,
               track_ok: bool) -> SafetyResult:
        """``desired`` None means the controller has nothing to say (lost target): hold."""
        active: list[str] = []
        abort = None
        if track_ok:
            self._last_track_ns = now_ns
            if self._lost_since_ns is not None:
                self._lost_since_ns = None
        elif self._lost_since_ns is None:
            self._lost_since_ns = now_ns

        lost = desired is None or not track_ok
        self._note("target_lost", now_ns, lost, "target lost: holding (zero rate)")
        v = np.zeros(2) if lost else desired.as_array()  # type: ignore[union-attr]
        if lost:
            active.append("target_lost")
            since = self._lost_since_ns if self._lost_since_ns is not None else now_ns
            lost_for = (now_ns - since) * 1e-9
            if self.config.on_lost == "abort" and lost_for >= self.config.lost_abort_s:
                abort = f"target lost for {lost_for:.2f} s (safety.on_lost=abort)"

        # 1. rate limit, direction-preserving
        over = np.max(np.abs(v) / self.rate_max)
        tripped = bool(over > 1.0)
        if tripped:
            v = v / over
            active.append("rate_limit")
        self._note("rate_limit", now_ns, tripped, f"rate limited by factor {over:.3g}",
                   {"factor": float(over)})

        # 2. acceleration limit: scale the change
        if dt > 0:
            dv = v - self.last
            a_over = np.max(np.abs(dv) / (self.accel_max * dt))
            tripped = bool(a_over > 1.0)
            if tripped:
                v = self.last + dv / a_over
                active.append("accel_limit")
            self._note("accel_limit", now_ns, tripped, f"acceleration limited by {a_over:.3g}",
                       {"factor": float(a_over)})

        # 3. position-aware bound
        q = state.position()
        if dt > 0:
            lo = (self.lower - q) / dt
            hi = (self.upper - q) / dt
            clamped = np.clip(v, np.minimum(lo, 0.0), np.maximum(hi, 0.0))
            # inside the limits: never cross within one period; outside: only move back in
            clamped = np.where(q < self.lower, np.maximum(v, 0.0),
                               np.where(q > self.upper, np.minimum(v, 0.0), clamped))
            tripped = bool(np.any(np.abs(clamped - v) > 1e-12))
            if tripped:
                v = clamped
                active.append("position_limit")
            self._note("position_limit", now_ns, tripped, "joint at its soft limit",
                       {"q": q.tolist()})

        # 4. watchdog: stale frame or stale track -> zero
        stale_frame = (self._last_frame_ns is None
                       or (now_ns - self._last_frame_ns) * 1e-9 > self.config.frame_timeout_s)
        stale_track = (self._last_track_ns is not None
                       and (now_ns - self._last_track_ns) * 1e-9 > self.config.track_timeout_s)
        tripped = stale_frame or stale_track
        if tripped:
            v = np.zeros(2)
            active.append("watchdog")
        self._note("watchdog", now_ns, tripped,
                   "no fresh frame" if stale_frame else "no fresh track", {})

        self.last = v
        return SafetyResult(JointRates.from_array(v), tuple(active), abort)

    def reset_motion(self, rates: FloatArray | None = None) -> None:
        """After an external stop, the next acceleration limit starts from ``rates``."""
        self.last = np.zeros(2) if rates is None else np.asarray(rates, float)

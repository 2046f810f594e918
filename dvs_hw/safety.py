"""The safety layer between the controller and the actuator (DESIGN.md section 5).

Rules, in order: rate limit (direction-preserving: the whole vector is scaled), acceleration
limit (the change from the last command is scaled, so the direction of the change holds),
position-aware bound (a joint rate never carries a joint past its soft limit within one
period: ``[(q_min - q)/dt, (q_max - q)/dt]``), then the watchdog (no fresh frame or no fresh
track within a timeout: zero). A lost target, or a non-finite desired rate, holds at zero at
once: stopping is never rate- or acceleration-limited. Each rule reports when it starts and
stops intervening, so the record shows every intervention as an event without one event per
tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, model_validator

from .types import Event, JointLimits, JointRates, JointState


class SafetyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rate_max: tuple[PositiveFloat, PositiveFloat] | None = Field(
        None, description="pan, tilt rate limits (rad/s); None: the actuator's limits")
    accel_max: tuple[PositiveFloat, PositiveFloat] = Field(
        (20.0, 20.0), description="pan, tilt (rad/s^2)")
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
    reset_after_s: float | None = Field(
        1.0, gt=0, description="re-acquire: lost this long, the tracker forgets its motion "
        "history and searches the whole image (tracker.reset()); null: never")

    @model_validator(mode="after")
    def _soft_limits(self) -> SafetyConfig:
        sl = self.soft_limits_deg
        if sl is not None and (sl[0] >= sl[1] or sl[2] >= sl[3]):
            raise ValueError(f"soft_limits_deg {list(sl)}: each min must be below its max "
                             "(order: pan_min, pan_max, tilt_min, tilt_max)")
        return self


def _bound(v: float, q: float, lo: float, hi: float, dt: float) -> float:
    if q < lo:
        return max(v, 0.0)
    if q > hi:
        return min(v, 0.0)
    return min(max(v, (lo - q) / dt), (hi - q) / dt)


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
            lim = lim.intersect(JointLimits(a, b, d, e, math.inf, math.inf))
        m = math.radians(c.limit_margin_deg)
        self._lower = (lim.pan_min + m, lim.tilt_min + m)
        self._upper = (lim.pan_max - m, lim.tilt_max - m)
        self._rate_max = (lim.pan_rate_max, lim.tilt_rate_max)
        for i, joint in enumerate(("pan", "tilt")):
            if self._lower[i] >= self._upper[i]:
                raise ValueError(
                    f"safety: no room for the {joint} joint: the device's limits "
                    f"[{math.degrees((self.limits.lower())[i]):.1f}, "
                    f"{math.degrees((self.limits.upper())[i]):.1f}] deg, safety.soft_limits_deg"
                    f" and limit_margin_deg {c.limit_margin_deg} leave an empty range")
            if self._rate_max[i] <= 0:
                raise ValueError(f"safety: the {joint} rate limit must be positive")
        self._accel_max = (float(c.accel_max[0]), float(c.accel_max[1]))
        self._last = (0.0, 0.0)
        self._episodes: dict[str, _Episode] = {}
        self._last_frame_ns: int | None = None
        self._last_track_ns: int | None = None
        self._lost_since_ns: int | None = None

    # bookkeeping ----------------------------------------------------------------------
    def _note(self, kind: str, now_ns: int, active: bool,
              describe: Callable[[], tuple[str, dict[str, object]]] | None = None) -> None:
        """Episode bookkeeping; ``describe`` builds the event's text only on a transition."""
        ep = self._episodes.get(kind)
        if not active and ep is None:
            return
        if active and ep is None:
            self._episodes[kind] = _Episode(now_ns, 1)
            self.counts[kind] = self.counts.get(kind, 0) + 1
            message, data = describe() if describe is not None else (kind, {})
            self.events.append(Event(f"safety.{kind}", now_ns, message, dict(data)))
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
        """``desired`` None means the controller has nothing to say (lost target): hold.

        Plain floats, not numpy: on 2-vectors numpy's call overhead would dominate the tick."""
        active: list[str] = []
        abort = None
        if track_ok:
            self._last_track_ns = now_ns
            self._lost_since_ns = None
        elif self._lost_since_ns is None:
            self._lost_since_ns = now_ns

        nonfinite = desired is not None and not (math.isfinite(desired.pan)
                                                 and math.isfinite(desired.tilt))
        bad = [desired.pan, desired.tilt] if nonfinite and desired is not None else []
        self._note("nonfinite", now_ns, nonfinite, lambda: (
            "non-finite rate from the controller: holding", {"desired": bad}))
        lost = desired is None or not track_ok
        self._note("target_lost", now_ns, lost, lambda: ("target lost: holding (zero rate)", {}))
        hold = lost or nonfinite
        if lost:
            active.append("target_lost")
            since = self._lost_since_ns if self._lost_since_ns is not None else now_ns
            lost_for = (now_ns - since) * 1e-9
            if self.config.on_lost == "abort" and lost_for >= self.config.lost_abort_s:
                abort = f"target lost for {lost_for:.2f} s (safety.on_lost=abort)"
        if nonfinite:
            active.append("nonfinite")

        v0, v1 = (0.0, 0.0) if hold or desired is None else (desired.pan, desired.tilt)
        if not hold:  # a stop is never rate-, acceleration- or position-limited
            v0, v1 = self._limit(v0, v1, state, now_ns, dt, active)
        else:
            for kind in ("rate_limit", "accel_limit", "position_limit"):
                self._note(kind, now_ns, False)

        # 4. watchdog: stale frame or stale track -> zero
        stale_frame = (self._last_frame_ns is None
                       or (now_ns - self._last_frame_ns) * 1e-9 > self.config.frame_timeout_s)
        stale_track = (self._last_track_ns is not None
                       and (now_ns - self._last_track_ns) * 1e-9 > self.config.track_timeout_s)
        tripped = stale_frame or stale_track
        if tripped:
            v0, v1 = 0.0, 0.0
            active.append("watchdog")
        self._note("watchdog", now_ns, tripped, lambda: (
            "no fresh frame" if stale_frame else "no fresh track", {}))

        self._last = (v0, v1)
        return SafetyResult(JointRates(v0, v1), tuple(active), abort)

    def _limit(self, v0: float, v1: float, state: JointState, now_ns: int, dt: float,
               active: list[str]) -> tuple[float, float]:
        """Rules 1-3 on a finite command."""
        # 1. rate limit, direction-preserving
        rm0, rm1 = self._rate_max
        over = max(abs(v0) / rm0, abs(v1) / rm1)
        tripped = over > 1.0
        if tripped:
            v0, v1 = v0 / over, v1 / over
            active.append("rate_limit")
        self._note("rate_limit", now_ns, tripped, lambda: (
            f"rate limited by factor {over:.3g}", {"factor": over}))
        if dt <= 0:
            return v0, v1
        # 2. acceleration limit: scale the change, so its direction holds
        l0, l1 = self._last
        d0, d1 = v0 - l0, v1 - l1
        a_over = max(abs(d0) / (self._accel_max[0] * dt), abs(d1) / (self._accel_max[1] * dt))
        tripped = a_over > 1.0
        if tripped:
            v0, v1 = l0 + d0 / a_over, l1 + d1 / a_over
            active.append("accel_limit")
        self._note("accel_limit", now_ns, tripped, lambda: (
            f"acceleration limited by factor {a_over:.3g}", {"factor": a_over}))
        # 3. position-aware bound: never cross a soft limit within one period; outside a
        #    limit (after a config change), only motion back inside is allowed
        q0, q1 = state.pan, state.tilt
        c0 = _bound(v0, q0, self._lower[0], self._upper[0], dt)
        c1 = _bound(v1, q1, self._lower[1], self._upper[1], dt)
        tripped = c0 != v0 or c1 != v1
        if tripped:
            v0, v1 = c0, c1
            active.append("position_limit")
        self._note("position_limit", now_ns, tripped, lambda: (
            "joint at its soft limit", {"q": [q0, q1]}))
        return v0, v1

    def lost_for(self, now_ns: int) -> float:
        """Seconds the target has been lost (0 while tracked)."""
        return 0.0 if self._lost_since_ns is None else (now_ns - self._lost_since_ns) * 1e-9

"""Clocks for the loop: the wall clock for hardware, a simulated clock for lockstep simulation.

Both give time in seconds (float) and stamps in ns (int). The loop only ever asks a clock for
``now()`` and to ``sleep_until(deadline)``; with a :class:`SimClock` that call advances the
simulated world instead of waiting, so a CI run is deterministic and may run faster than real
time.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Clock:
    simulated: bool = False

    def now(self) -> float:
        raise NotImplementedError

    def now_ns(self) -> int:
        return round(self.now() * 1e9)

    def sleep_until(self, deadline: float) -> None:
        raise NotImplementedError


class WallClock(Clock):
    """``time.monotonic`` with a hybrid sleep: ``time.sleep`` until ``spin_s`` before the
    deadline, then a busy wait, because the kernel's sleep overshoots by 50-100 us."""

    def __init__(self, spin_s: float = 0.0005) -> None:
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.monotonic() < deadline:
            pass


class SimClock(Clock):
    """Simulated time that advances only when the loop sleeps; listeners (a simulated rig) are
    called with the new time so the world is stepped up to it before the next tick."""

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = start
        self._listeners: list[Callable[[float], None]] = []

    def add_listener(self, fn: Callable[[float], None]) -> None:
        self._listeners.append(fn)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        self.sleep_until(self._t + dt)

    def sleep_until(self, deadline: float) -> None:
        if deadline <= self._t:
            return
        self._t = deadline
        for fn in self._listeners:
            fn(deadline)

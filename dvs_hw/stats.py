"""Online statistics: Welford mean/std/min/max plus percentiles from a bounded window."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np


class RunningStats:
    """Welford's online mean and variance, min, max; p50/p99 over the last ``window`` samples."""

    __slots__ = ("_m2", "_window", "count", "last", "max", "mean", "min")

    def __init__(self, window: int = 4096) -> None:
        self.count = 0
        self.mean = 0.0
        self._m2 = 0.0
        self.min = math.inf
        self.max = -math.inf
        self.last = math.nan
        self._window: deque[float] = deque(maxlen=window)

    def add(self, x: float) -> None:
        self.count += 1
        d = x - self.mean
        self.mean += d / self.count
        self._m2 += d * (x - self.mean)
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x
        self.last = x
        self._window.append(x)

    @property
    def std(self) -> float:
        return math.sqrt(self._m2 / (self.count - 1)) if self.count > 1 else 0.0

    @property
    def rms(self) -> float:
        """Root mean square of all samples: sqrt(variance + mean^2), online."""
        if self.count == 0:
            return math.nan
        return math.sqrt(self._m2 / self.count + self.mean * self.mean)

    def percentiles(self, *qs: float) -> list[float]:
        """Percentiles over the window, in one pass."""
        if not self._window:
            return [math.nan] * len(qs)
        return [float(x) for x in np.percentile(np.fromiter(self._window, float), qs)]

    def percentile(self, q: float) -> float:
        return self.percentiles(q)[0]

    def summary(self, scale: float = 1.0, *keys: str) -> dict[str, Any]:
        """count, mean, std, min, max, p50, p99 (times ``scale``; None before any sample), or
        only ``keys`` of them."""
        if self.count == 0:
            out: dict[str, Any] = {"count": 0, "mean": None, "std": None, "min": None,
                                   "max": None, "p50": None, "p99": None}
        else:
            p50, p99 = self.percentiles(50, 99)
            out = {"count": self.count, "mean": self.mean * scale, "std": self.std * scale,
                   "min": self.min * scale, "max": self.max * scale,
                   "p50": p50 * scale, "p99": p99 * scale}
        return {k: out[k] for k in keys} if keys else out


class StageTimer:
    """Per-stage wall-time sections of one loop tick (after LeRobot's CycleTimer)."""

    def __init__(self, stages: tuple[str, ...], window: int = 4096) -> None:
        self.stats = {s: RunningStats(window) for s in stages}
        self.last: dict[str, float] = dict.fromkeys(stages, 0.0)

    @contextmanager
    def section(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.last[stage] = dt
            self.stats[stage].add(dt)

    def summary_ms(self, *keys: str) -> dict[str, dict[str, Any]]:
        return {s: st.summary(1e3, *keys) for s, st in self.stats.items()}


def throttled(interval_s: float) -> Callable[[], bool]:
    """A predicate that is true at most once per ``interval_s`` of wall time."""
    last = [-math.inf]

    def ready() -> bool:
        now = time.monotonic()
        if now - last[0] >= interval_s:
            last[0] = now
            return True
        return False

    return ready

"""A dry-run pan-tilt: accepts rate commands, integrates them into a virtual joint position
within limits, and moves nothing. Use it to check a camera and tracker on a real scene before
the unit is plugged in; it is also the smallest complete example of an actuator plugin.
"""

from __future__ import annotations

import math
import time
from typing import Literal

from pydantic import Field

from dvs_hw.interfaces import PanTiltActuator, PluginConfig
from dvs_hw.types import JointLimits, JointRates, JointState


class DryRunConfig(PluginConfig):
    plugin: Literal["dryrun"] = "dryrun"
    pan_limits_deg: tuple[float, float] = (-170.0, 170.0)
    tilt_limits_deg: tuple[float, float] = (-45.0, 45.0)
    rate_max: float = Field(2.0, gt=0, description="rad/s, both joints")


class DryRunActuator(PanTiltActuator):
    Config = DryRunConfig

    def __init__(self, config: DryRunConfig | None = None, context: object = None) -> None:
        super().__init__(config or DryRunConfig(), context)
        self.cfg: DryRunConfig = self.config  # type: ignore[assignment]
        self._q = [0.0, 0.0]
        self._rate = [0.0, 0.0]
        self._t = time.monotonic()
        self.commands = 0

    @property
    def limits(self) -> JointLimits:
        c = self.cfg
        r = math.radians
        return JointLimits(r(c.pan_limits_deg[0]), r(c.pan_limits_deg[1]),
                           r(c.tilt_limits_deg[0]), r(c.tilt_limits_deg[1]),
                           c.rate_max, c.rate_max)

    def _integrate(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        lim = self.limits
        lo, hi = lim.lower(), lim.upper()
        for i in range(2):
            self._q[i] = min(max(self._q[i] + self._rate[i] * dt, lo[i]), hi[i])

    def on_activate(self) -> None:
        self._t = time.monotonic()

    def on_command(self, rates: JointRates) -> None:
        self._integrate()
        m = self.cfg.rate_max
        self._rate = [min(max(rates.pan, -m), m), min(max(rates.tilt, -m), m)]
        self.commands += 1

    def on_deactivate(self) -> None:
        self._integrate()
        self._rate = [0.0, 0.0]

    def on_state(self) -> JointState:
        self._integrate()
        return JointState(self._q[0], self._q[1], self._rate[0], self._rate[1],
                          time.monotonic_ns())

    def stats(self) -> dict[str, int]:
        return {"commands": self.commands}

"""What a plugin receives besides its config when it is built."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .clock import Clock, WallClock
from .interfaces import Rig

log = logging.getLogger("dvs_hw")


def _log_event(kind: str, message: str, data: dict[str, Any]) -> None:
    log.info("%s: %s", kind, message)


@dataclass
class BuildContext:
    """``clock``: the loop's clock (simulated in lockstep runs); ``rig``: the shared-world
    backend when the config has one (cameras and actuators of a rig reach it here);
    ``config_dir``: relative paths in a config resolve against it; ``emit(kind, message,
    data)``: put an event in the run record (device faults, retries, reconnects; safe to call
    from a plugin's own thread); ``loop_rate_hz``: the control rate, for link budgets."""

    clock: Clock = field(default_factory=WallClock)
    rig: Rig | None = None
    config_dir: Path = field(default_factory=Path.cwd)
    emit: Callable[[str, str, dict[str, Any]], None] = _log_event
    loop_rate_hz: float | None = None

    def resolve(self, path: str | Path) -> Path:
        p = Path(path).expanduser()
        return p if p.is_absolute() else (self.config_dir / p).resolve()

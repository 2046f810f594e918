"""Fixtures for the serial PTU tests: emulators on real pseudo-terminals, cleaned up always."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from dvs_hw_serial_ptu.emulator import EmulatorServer, FlirUnit, PelcoUnit

from dvs_hw.context import BuildContext


def wait_until(pred: Callable[[], Any], timeout: float = 5.0, step: float = 0.01) -> bool:
    """Poll ``pred`` until true or ``timeout`` s pass (bounded; never asserts on timing)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


@pytest.fixture(name="wait_until")
def wait_until_fixture() -> Callable[..., bool]:
    return wait_until


class Events:
    def __init__(self) -> None:
        self.items: list[tuple[str, str, dict[str, Any]]] = []

    def __call__(self, kind: str, message: str, data: dict[str, Any]) -> None:
        self.items.append((kind, message, data))

    def kinds(self) -> list[str]:
        return [k for k, _, _ in self.items]

    def messages(self, kind: str) -> list[str]:
        return [m for k, m, _ in self.items if k == kind]


@pytest.fixture
def events() -> Events:
    return Events()


@pytest.fixture
def ctx(events: Events) -> BuildContext:
    return BuildContext(emit=events)


@pytest.fixture
def serve() -> Iterator[Callable[..., tuple[Any, EmulatorServer]]]:
    """``serve("flir"|"pelco", baud=..., tcp=False, **unit_kwargs) -> (unit, server)``."""
    servers: list[EmulatorServer] = []

    def make(protocol: str = "flir", baud: int = 115200, tcp: bool = False,
             **kw: Any) -> tuple[Any, EmulatorServer]:
        unit = FlirUnit(**kw) if protocol == "flir" else PelcoUnit(**kw)
        srv = EmulatorServer(unit, baud=baud, tcp_port=0 if tcp else None).start()
        servers.append(srv)
        return unit, srv

    yield make
    for s in servers:
        s.stop()


@pytest.fixture
def closing() -> Iterator[Callable[[Any], Any]]:
    """Register components to close at teardown, whatever the test did."""
    comps: list[Any] = []

    def add(c: Any) -> Any:
        comps.append(c)
        return c

    yield add
    for c in reversed(comps):
        with contextlib.suppress(Exception):
            c.close()

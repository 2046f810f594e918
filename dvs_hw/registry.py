"""Plugin discovery through ``importlib.metadata`` entry points.

Groups: ``dvs_hw.cameras``, ``dvs_hw.actuators``, ``dvs_hw.trackers``, ``dvs_hw.rigs``. An entry
point names a :class:`~dvs_hw.interfaces.Component` subclass whose ``Config`` is its pydantic
model. The core's own pieces are registered in its ``pyproject.toml`` exactly like a third
party's, so there is one discovery path for all.
"""

from __future__ import annotations

import importlib.metadata as md
import traceback
from dataclasses import dataclass
from typing import Any

from .interfaces import Camera, Component, PanTiltActuator, Rig, Tracker

KINDS: dict[str, tuple[str, type[Component]]] = {
    "camera": ("dvs_hw.cameras", Camera),
    "actuator": ("dvs_hw.actuators", PanTiltActuator),
    "tracker": ("dvs_hw.trackers", Tracker),
    "rig": ("dvs_hw.rigs", Rig),
}


class PluginError(RuntimeError):
    """A plugin is unknown, failed to import, or failed to build; the message names it."""


@dataclass
class PluginInfo:
    kind: str
    name: str
    value: str
    distribution: str
    version: str
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _entry_points(kind: str) -> list[md.EntryPoint]:
    if kind not in KINDS:
        raise PluginError(f"unknown plugin kind {kind!r}; kinds are {', '.join(KINDS)}")
    return sorted(md.entry_points(group=KINDS[kind][0]), key=lambda e: e.name)


def names(kind: str) -> list[str]:
    return [ep.name for ep in _entry_points(kind)]


def _find(kind: str, name: str) -> md.EntryPoint:
    found = [ep for ep in _entry_points(kind) if ep.name == name]
    if len({ep.value for ep in found}) > 1:
        dists = ", ".join(f"{ep.dist.name if ep.dist else '?'} ({ep.value})" for ep in found)
        raise PluginError(f"{kind} plugin name {name!r} is registered by more than one "
                          f"distribution: {dists}; uninstall one")
    if found:
        return found[0]
    known = ", ".join(names(kind)) or "none installed"
    raise PluginError(
        f"no {kind} plugin named {name!r} (installed: {known}). Install the distribution that "
        f"provides it (it registers entry point group {KINDS[kind][0]!r}), or fix the name."
    )


def load(kind: str, name: str) -> type[Component]:
    """The plugin class, imported; errors name the plugin, the distribution and the cause."""
    ep = _find(kind, name)
    dist = ep.dist.name if ep.dist else "?"
    try:
        cls = ep.load()
    except Exception as e:  # an import error in a plugin must not look like ours
        raise PluginError(
            f"{kind} plugin {name!r} (from {dist}, {ep.value}) failed to import: "
            f"{type(e).__name__}: {e}"
        ) from e
    base = KINDS[kind][1]
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) is not a {base.__name__} subclass")
    return cls


def build(kind: str, name: str, config: Any, context: Any) -> Component:
    """Instantiate a plugin with its validated config; wraps constructor failures."""
    cls = load(kind, name)
    try:
        return cls(config, context)
    except Exception as e:
        raise PluginError(f"{kind} plugin {name!r} failed to build: {type(e).__name__}: {e}") from e


def discover() -> list[PluginInfo]:
    """Every installed plugin with its import status; never raises for a broken plugin."""
    out: list[PluginInfo] = []
    for kind in KINDS:
        for ep in _entry_points(kind):
            dist = ep.dist.name if ep.dist else "?"
            version = ep.dist.version if ep.dist else "?"
            info = PluginInfo(kind, ep.name, ep.value, dist, version)
            try:
                load(kind, ep.name)
            except PluginError as e:
                cause = e.__cause__
                info.error = (f"{type(cause).__name__}: {cause}" if cause is not None else str(e))
            except Exception:  # pragma: no cover - load() wraps everything
                info.error = traceback.format_exc(limit=1)
            out.append(info)
    return out

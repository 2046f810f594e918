"""Run configuration: pydantic models, YAML files, ``--set key=value`` overrides.

A run config has fixed sections (``controller``, ``kinematics``, ``safety``, ``loop``,
``record``, ``template``) and plugin sections (``rig``, ``camera``, ``actuator``, ``tracker``),
each a mapping whose ``plugin`` key names an installed plugin; the rest of the mapping is
validated against that plugin's own ``Config`` model. Unknown keys are errors everywhere.
Errors name the file, the key path and what is allowed.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from . import registry
from .controller import ControllerConfig
from .interfaces import PluginConfig
from .kinematics import KinematicsConfig
from .safety import SafetyConfig

PLUGIN_SECTIONS = ("rig", "camera", "actuator", "tracker")


class ConfigError(ValueError):
    """A config that cannot run; ``str()`` is the message for the user."""


class PluginSection(BaseModel):
    """A plugin section before its plugin's own model validates it."""

    model_config = ConfigDict(extra="allow")
    plugin: str


class LoopConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rate_hz: float = Field(30.0, gt=0, le=10000, description="control rate")
    trigger: Literal["fixed", "frame"] = Field(
        "fixed", description="fixed: absolute deadlines at rate_hz; frame: one tick per new "
        "frame (the camera's read() must block until one arrives; rate_hz is then a maximum). "
        "On the simulated clock every tick renders its frame: frame acts as fixed there")
    clock: Literal["auto", "wall", "sim"] = Field(
        "auto", description="auto: simulated when the rig is simulated, else the wall clock")
    duration_s: float | None = Field(None, gt=0, description="stop after this long (s)")
    frame_timeout_s: float = Field(1.0, gt=0, description="camera read timeout (s)")
    warn_interval_s: float = Field(2.0, gt=0, description="throttle for overrun warnings")
    stats_window: int = Field(4096, ge=16, description="samples kept for p50/p99")
    progress: bool = Field(True, description="a progress line on stderr during the run")


class RecordConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str | None = Field("runs/{name}-{time}.mcap", description="MCAP record; null: none")
    summary: str | None = Field("runs/{name}-{time}.json", description="summary JSON; null: none")
    frames_every: int = Field(0, ge=0, description="store every Nth frame as JPEG (0: none)")
    jpeg_quality: int = Field(80, ge=10, le=100)
    snapshots: int = Field(0, ge=0, description="PNG snapshots spread over the run (0: none)")
    snapshot_dir: str = Field("runs/{name}-{time}-snapshots")
    video: str | None = Field(None, description="MP4 of the camera view with the track drawn "
                              "(e.g. runs/{name}.mp4); null: none")

    @field_validator("path", "summary", "snapshot_dir", "video")
    @classmethod
    def _placeholders(cls, v: str | None) -> str | None:
        if v is not None:
            try:
                v.format(name="n", time="t")
            except (KeyError, IndexError, ValueError) as e:
                raise ValueError(f"{v!r}: only the placeholders {{name}} and {{time}} are "
                                 f"allowed ({type(e).__name__}: {e})") from None
        return v


class TemplateConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    source: Literal["auto", "rig", "first_frame"] = Field(
        "auto", description="rig: the rig renders the target head-on at its own rig.z0 "
        "(template.z0 is then unused); first_frame: the first frame with `corners`, at "
        "template.z0; auto: rig when it can, else first_frame")
    corners: list[tuple[float, float]] | None = Field(
        None, description="target corners in the first frame (TL, TR, BR, BL; px)")
    z0: float = Field(1.0, gt=0, description="first_frame: distance of the template view "
                      "(m), nominal if unknown: alpha is a ratio, errors in z0 cancel")

    @model_validator(mode="after")
    def _corners(self) -> TemplateConfig:
        if self.corners is not None and len(self.corners) != 4:
            raise ValueError(f"template.corners needs 4 points, got {len(self.corners)}")
        return self


class RunConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "run"
    rig: PluginSection | None = None
    camera: PluginSection | None = None
    actuator: PluginSection | None = None
    tracker: PluginSection = Field(default_factory=lambda: PluginSection(plugin="threshold"))
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    kinematics: KinematicsConfig = Field(default_factory=KinematicsConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    template: TemplateConfig = Field(default_factory=TemplateConfig)
    source: str | None = Field(None, exclude=True, description="the file it came from")

    @model_validator(mode="after")
    def _gain_vs_rate(self) -> RunConfig:
        c = self.controller
        kdt = c.k_max / self.loop.rate_hz
        if kdt >= 1.0:
            raise ValueError(
                f"controller.k_max ({c.k_max:g} 1/s) times the loop period (1/{self.loop.rate_hz:g}"
                f" s) is {kdt:.2f}: the discrete loop overshoots from 1 and diverges from 2; "
                f"lower controller.k_max below {self.loop.rate_hz:g} or raise loop.rate_hz")
        if c.k0 > c.k_max:
            raise ValueError(f"controller.k0 ({c.k0:g}) exceeds controller.k_max ({c.k_max:g}):"
                             " the gain would be capped at k_max at every depth")
        if self.template.source == "rig" and self.rig is None:
            raise ValueError("template.source=rig needs a `rig:` section")
        return self

    @model_validator(mode="after")
    def _devices(self) -> RunConfig:
        if self.rig is None and (self.camera is None or self.actuator is None):
            missing = [s for s in ("camera", "actuator") if getattr(self, s) is None]
            raise ValueError(f"no {' and no '.join(missing)}: give a `rig:` section, or both "
                             "`camera:` and `actuator:` sections")
        return self

    def plugin_config(self, section: str) -> PluginConfig | None:
        """The section validated against its plugin's model (imports the plugin)."""
        raw = getattr(self, section)
        if raw is None:
            return None
        kind = section
        cls = registry.load(kind, raw.plugin)
        data = raw.model_dump()
        try:
            return cls.Config.model_validate(data)
        except ValidationError as e:
            raise ConfigError(format_validation(e, self.source, prefix=section,
                                                model=cls.Config)) from None

    def validate_plugins(self) -> dict[str, PluginConfig]:
        out = {}
        for s in PLUGIN_SECTIONS:
            pc = self.plugin_config(s)
            if pc is not None:
                out[s] = pc
        return out


def _allowed(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> str:
    """The keys a model accepts at ``loc``, for an 'unknown key' message."""
    m: Any = model
    for part in loc[:-1]:
        if m is None or not isinstance(m, type) or not issubclass(m, BaseModel):
            return ""
        f = m.model_fields.get(str(part))
        m = getattr(f, "annotation", None) if f else None
    if isinstance(m, type) and issubclass(m, BaseModel):
        return ", ".join(m.model_fields)
    return ""


def format_validation(e: ValidationError, source: str | None, prefix: str = "",
                      model: type[BaseModel] | None = None) -> str:
    where = source or "<config>"
    lines = [f"{where}: invalid configuration"]
    for err in e.errors():
        loc = tuple(str(p) for p in err["loc"])
        path = ".".join((prefix, *loc) if prefix else loc) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            allowed = _allowed(model or RunConfig, loc)
            msg = "unknown key" + (f"; allowed here: {allowed}" if allowed else "")
        elif err["type"] == "literal_error":
            msg = f"{msg} (got {err.get('input')!r})"
        elif "input" in err and err["type"] not in ("missing",):
            msg = f"{msg} (got {err['input']!r})"
        lines.append(f"  {path}: {msg}")
    return "\n".join(lines)


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """``a.b.c=value``: the value is parsed as YAML (numbers, bools, lists, null)."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE, e.g. controller.k0=3.0")
    key, _, text = assignment.partition("=")
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"--set {assignment!r}: empty key")
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"--set {assignment!r}: value is not valid YAML: {e}") from None
    node = data
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {assignment!r}: {'.'.join(parts[: i + 1])} is not a mapping")
        node = nxt
    node[parts[-1]] = value


def parse_config(data: dict[str, Any], source: str | None = None,
                 overrides: list[str] | tuple[str, ...] = (), check_plugins: bool = True
                 ) -> RunConfig:
    data = copy.deepcopy(data)  # overrides must not leak into the caller's mapping
    for o in overrides:
        apply_override(data, o)
    try:
        cfg = RunConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation(e, source)) from None
    cfg.source = source
    if check_plugins:
        try:
            cfg.validate_plugins()
        except registry.PluginError as e:
            raise ConfigError(f"{source or '<config>'}: {e}") from None
    return cfg


def load_config(path: str | Path, overrides: list[str] | tuple[str, ...] = (),
                check_plugins: bool = True) -> RunConfig:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} not found")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of sections")
    return parse_config(data, str(p), overrides, check_plugins)

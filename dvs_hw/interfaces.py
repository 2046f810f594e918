"""The abstract device interfaces every backend implements.

Each component follows one lifecycle (after ros2_control's hardware components)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE --close()--> CLOSED

``configure`` opens the device and reads its limits, ``activate`` makes it accept commands,
``deactivate`` brings it to a safe stop, ``close`` releases it. Subclasses implement the
``on_*`` hooks; the public methods enforce the order, so commands outside ACTIVE are refused
with :class:`LifecycleError`. Components are context managers that close on every exit path.
"""

from __future__ import annotations

import enum
import threading
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict

from .types import Frame, Intrinsics, JointLimits, JointRates, JointState, TemplateView, Track


class LifecycleError(RuntimeError):
    """A call that the component's current lifecycle state does not allow."""


class DeviceError(RuntimeError):
    """A device failed (timeout, disconnect, protocol error): the loop must stop it safely."""


class PluginConfig(BaseModel):
    """Base of every plugin's config model: unknown keys are errors, values are checked."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)
    plugin: str


class State(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


class Component(ABC):  # noqa: B024 - abstract by intent, hooks have defaults
    """Lifecycle and context-manager plumbing shared by cameras, actuators and trackers.

    ``Config`` is the plugin's pydantic model; the registry validates a config section against it
    and calls ``cls(config, context)``.
    """

    Config: ClassVar[type[PluginConfig]] = PluginConfig
    kind: ClassVar[str] = "component"

    def __init__(self, config: PluginConfig | None = None, context: Any = None) -> None:
        self.config = config
        self.context = context
        self._state = State.UNCONFIGURED
        self._lock = threading.RLock()

    @property
    def lifecycle(self) -> State:
        return self._state

    @property
    def name(self) -> str:
        return getattr(self.config, "plugin", type(self).__name__)

    def configure(self) -> None:
        with self._lock:
            if self._state is not State.UNCONFIGURED:
                raise LifecycleError(f"{self.name}: configure() in state {self._state.value}")
            self.on_configure()
            self._state = State.INACTIVE

    def activate(self) -> None:
        with self._lock:
            if self._state is State.UNCONFIGURED:
                self.configure()
            if self._state is not State.INACTIVE:
                raise LifecycleError(f"{self.name}: activate() in state {self._state.value}")
            self.on_activate()
            self._state = State.ACTIVE

    def deactivate(self) -> None:
        """Safe stop. Idempotent: a no-op unless ACTIVE."""
        with self._lock:
            if self._state is not State.ACTIVE:
                return
            try:
                self.on_deactivate()
            finally:
                self._state = State.INACTIVE

    def close(self) -> None:
        """Deactivate if needed, then release. Idempotent."""
        with self._lock:
            if self._state is State.CLOSED:
                return
            try:
                self.deactivate()
            finally:
                try:
                    if self._state is not State.UNCONFIGURED:
                        self.on_close()
                finally:
                    self._state = State.CLOSED

    def require_active(self, what: str) -> None:
        if self._state is not State.ACTIVE:
            raise LifecycleError(f"{self.name}: {what} refused in state {self._state.value}"
                                 " (activate() first)")

    # Hooks: override what the device needs; the defaults do nothing.
    def on_configure(self) -> None:  # noqa: B027
        """Open the device, read its limits."""

    def on_activate(self) -> None:  # noqa: B027
        """Make the device accept commands."""

    def on_deactivate(self) -> None:  # noqa: B027
        """Bring the device to a safe stop (zero rate, brakes or hold)."""

    def on_close(self) -> None:  # noqa: B027
        """Release the device."""

    def __enter__(self) -> Component:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def stats(self) -> dict[str, Any]:
        """Counters worth a line in the run summary (drops, retries, faults)."""
        return {}


class Camera(Component):
    """A source of :class:`Frame` objects with known intrinsics."""

    kind = "camera"

    @property
    @abstractmethod
    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the frames this camera delivers (valid after configure)."""

    def read(self, timeout: float = 1.0) -> Frame:
        """The next frame newer than the last one returned; waits at most ``timeout`` s.

        Raises :class:`TimeoutError` when none arrives in time.
        """
        self.require_active("read()")
        return self.on_read(timeout)

    @abstractmethod
    def on_read(self, timeout: float) -> Frame: ...


class PanTiltActuator(Component):
    """A two-joint pan-tilt unit commanded in joint rates (rad/s)."""

    kind = "actuator"

    @property
    @abstractmethod
    def limits(self) -> JointLimits:
        """Device position and rate limits (valid after configure)."""

    def command(self, rates: JointRates) -> None:
        """Send a rate command; refused unless ACTIVE."""
        self.require_active("command()")
        self.on_command(rates)

    @abstractmethod
    def on_command(self, rates: JointRates) -> None: ...

    def state(self) -> JointState:
        """Latest measured joint state; allowed once configured."""
        if self._state in (State.UNCONFIGURED, State.CLOSED):
            raise LifecycleError(f"{self.name}: state() in state {self._state.value}")
        return self.on_state()

    @abstractmethod
    def on_state(self) -> JointState: ...

    def stop(self) -> None:
        """Zero rate now, if the device is active. Never raises for an inactive device."""
        if self._state is State.ACTIVE:
            self.on_command(JointRates.zero())


class Tracker(Component):
    """Estimates the target's centroid, area ratio and warp in each frame."""

    kind = "tracker"

    @abstractmethod
    def initialize(self, template: TemplateView) -> None:
        """Learn the target from its template view (head-on at distance ``template.z0``)."""

    def update(self, frame: Frame) -> Track:
        self.require_active("update()")
        return self.on_update(frame)

    @abstractmethod
    def on_update(self, frame: Frame) -> Track: ...

    def reset(self) -> None:
        """Forget motion history (after a long loss), keep the template."""


class Rig(Component):
    """A backend that provides a camera and an actuator sharing one world (a simulator).

    ``simulated`` rigs advance their world on the loop's simulated clock: the clock calls
    :meth:`advance_to` with the new time before the loop's next tick.
    """

    kind = "rig"
    simulated: ClassVar[bool] = False

    @abstractmethod
    def camera(self) -> Camera: ...

    @abstractmethod
    def actuator(self) -> PanTiltActuator: ...

    def template_view(self) -> TemplateView | None:
        """The target head-on at its template distance, if the rig can render one."""
        return None

    def advance_to(self, t: float) -> None:
        """Advance the simulated world to time ``t`` (s)."""

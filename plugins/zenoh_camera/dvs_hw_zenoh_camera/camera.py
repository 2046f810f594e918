"""Network camera: frames from a Zenoh key expression (camera plugin ``zenoh``).

The subscriber uses ``RingChannel(1)``: Zenoh keeps only the newest sample, so the loop never
works through a backlog. A reader thread blocks in the channel's ``recv`` (which releases the
GIL), checks the 72-byte header (:mod:`.wire`) and keeps the newest frame's bytes; the image is
decoded only when the loop reads it. Counters: ``received`` samples, ``dropped`` (sequence gaps
of one source), ``superseded`` (arrived but replaced by a newer one before the loop read it),
``stale`` (older than ``max_age_s`` when read), ``undecodable`` (bad header or image: counted,
skipped, never raised to the loop).

Presence: the publisher holds a liveliness token on the key; its DELETE (the publisher exited,
or its link lease ran out when it hung) emits ``camera.publisher_lost``, a new token
``camera.publisher_back``. Independently, no frame for ``lost_after_s`` emits
``camera.stream_lost`` (a frame still unread then is older than ``lost_after_s`` and is
counted ``stale``, never handed out) and the next one ``camera.stream_resumed``. A restarted
publisher has a new ``source_id``: its sequence numbers start over without counting as a gap
(``camera.source_changed``). While nothing arrives, :meth:`read` raises ``TimeoutError`` and the
loop's watchdog holds the actuator.

Stamps: the header's capture stamp is converted to the loop's clock (REALTIME or MONOTONIC
stamps by the current offset between that clock and the loop's; EXTERNAL stamps pass through),
or, with ``stamps: receive``, replaced by the arrival time for sources whose clock is not
synchronised.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, model_validator

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import Camera, DeviceError, PluginConfig
from dvs_hw.stats import RunningStats
from dvs_hw.types import Frame, Image, Intrinsics

from . import ros2
from .publisher import DEFAULT_ENDPOINT, DEFAULT_KEY, FramePublisher, RigBridge
from .session import SessionConfig, open_session, peers
from .wire import Encoding, FrameHeader, StampClock, WireError, decode_header, decode_image

log = logging.getLogger("dvs_hw.zenoh_camera")


class StaleFrameError(TimeoutError):
    """The newest frame is older than the caller accepts (or there is none yet)."""


class IntrinsicsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float

    def build(self) -> Intrinsics:
        return Intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)


class RigPublisherConfig(BaseModel):
    """Publish the run's rig camera over Zenoh from this process (see :class:`RigBridge`)."""

    model_config = ConfigDict(extra="forbid")
    mode: Literal["auto", "lockstep", "free"] = Field(
        "auto", description="lockstep: one frame per read (auto with a simulated clock); "
        "free: a thread at rate_hz (auto with the wall clock)")
    rate_hz: float = Field(30.0, gt=0, le=1000)
    encoding: Literal["bgr8", "mono8", "jpeg", "png"] = "bgr8"
    jpeg_quality: int = Field(80, ge=10, le=100)
    session: SessionConfig | None = Field(None, description="default: connect to this camera's "
                                          "listen endpoints")


def _default_session() -> SessionConfig:
    return SessionConfig(listen=[DEFAULT_ENDPOINT])


class ZenohCameraConfig(PluginConfig):
    plugin: Literal["zenoh"] = "zenoh"
    key: str = Field(DEFAULT_KEY, description="key expression the frames are published on")
    session: SessionConfig = Field(default_factory=_default_session)
    intrinsics: IntrinsicsConfig | None = Field(None, description="override the frames' own "
                                                "intrinsics (default: from the first frame)")
    first_frame_timeout_s: float = Field(10.0, gt=0, description="configure() waits this long "
                                         "for a first frame when intrinsics are not configured")
    max_age_s: float | None = Field(None, gt=0, description="read() skips frames older than "
                                    "this (counted stale)")
    lost_after_s: float = Field(1.0, gt=0, description="no frame for this long: "
                                "camera.stream_lost event")
    liveliness: bool = Field(True, description="watch the publisher's liveliness token")
    stamps: Literal["source", "receive"] = Field(
        "source", description="source: the capture stamp converted to the loop's clock; "
        "receive: the arrival time (unsynchronised clocks)")
    rig_publisher: RigPublisherConfig | None = Field(
        None, description="publish the run's rig camera on `key` from this process")
    format: Literal["dvs", "ros2_image", "ros2_compressed_image"] = Field(
        "dvs", description="dvs: this project's wire format; ros2_*: sensor_msgs/msg/Image or "
        "CompressedImage in CDR (zenoh-bridge-ros2dds, rmw_zenoh); needs `intrinsics`")

    @model_validator(mode="after")
    def _check(self) -> ZenohCameraConfig:
        if self.format != "dvs" and self.intrinsics is None:
            raise ValueError(f"format {self.format} needs `intrinsics:` (width, height, fx, fy, "
                             "cx, cy): ROS 2 sends them on a separate camera_info topic")
        if self.rig_publisher is not None and self.rig_publisher.session is None \
                and not self.session.listen:
            raise ValueError("rig_publisher without its own session needs session.listen "
                             "endpoints to connect to")
        return self


@dataclass
class _Item:
    header: FrameHeader
    payload: bytes
    rx_ns: int  # arrival on the loop's clock
    image: Image | None = None  # already decoded (ROS 2 raw images)


class ZenohCamera(Camera):
    """Frames from a Zenoh publisher (see the module doc)."""

    Config = ZenohCameraConfig

    def __init__(self, config: ZenohCameraConfig | None = None,
                 context: BuildContext | None = None) -> None:
        super().__init__(config or ZenohCameraConfig(), context or BuildContext())
        self.cfg: ZenohCameraConfig = self.config  # type: ignore[assignment]
        self._session: zenoh.Session | None = None
        self._sub: Any = None
        self._live_sub: Any = None
        self._bridge: RigBridge | None = None
        self._cond = threading.Condition()
        self._item: _Item | None = None
        self._item_read = True
        self._cached: tuple[_Item, Frame] | None = None
        self._last_read: tuple[int, int] | None = None
        self._last_seq: dict[int, int] = {}
        self._source: int | None = None
        self._intr: Intrinsics | None = None
        self._events: deque[tuple[str, str, dict[str, Any]]] = deque(maxlen=256)
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._alive: set[str] = set()
        self._ever_alive = False
        self._streaming = False
        self._last_rx = 0.0
        self.latency_ms = RunningStats(1024)
        self.counts = {"received": 0, "dropped": 0, "superseded": 0, "stale": 0,
                       "undecodable": 0, "out_of_order": 0, "source_changes": 0,
                       "publisher_lost": 0, "stream_lost": 0}
        self._last_error = ""
        self._err_logged = 0.0

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def intrinsics(self) -> Intrinsics:
        if self._intr is None:
            raise DeviceError("zenoh camera: intrinsics are known after configure()")
        return self._intr

    def _resolve(self, p: str) -> Any:
        return self.context.resolve(p)

    def on_configure(self) -> None:
        c = self.cfg
        self._session = open_session(c.session, self._resolve)
        try:
            self._sub = self._session.declare_subscriber(c.key, zenoh.handlers.RingChannel(1))
            if c.liveliness:
                self._live_sub = self._session.liveliness().declare_subscriber(
                    c.key, self._on_liveliness, history=True)
            self._stop.clear()
            for target, name in ((self._reader, "zenoh-camera-rx"),
                                 (self._monitor, "zenoh-camera-watch")):
                t = threading.Thread(target=target, name=name, daemon=True)
                t.start()
                self._threads.append(t)
            if c.rig_publisher is not None:
                self._start_bridge(c.rig_publisher)
            if c.intrinsics is not None:
                self._intr = c.intrinsics.build()
            else:
                self._intr = self._wait_first_intrinsics(c.first_frame_timeout_s)
        except BaseException:
            self.on_close()
            raise

    def _start_bridge(self, rp: RigPublisherConfig) -> None:
        rig = self.context.rig
        if rig is None:
            raise DeviceError("zenoh camera: rig_publisher is set but the run has no `rig:`")
        session = rp.session or SessionConfig(
            connect=[ep.replace("0.0.0.0", "127.0.0.1") for ep in self.cfg.session.listen],
            tls=self.cfg.session.tls, auth=self.cfg.session.auth,
            shared_memory=self.cfg.session.shared_memory)
        mode = rp.mode
        if mode == "auto":
            mode = "lockstep" if self.context.clock.simulated else "free"
        clock = StampClock.EXTERNAL  # the rig stamps on the loop's clock: same process
        pub = FramePublisher(session, self.cfg.key, Encoding.parse(rp.encoding),
                             rp.jpeg_quality, clock, self._resolve)
        self._bridge = RigBridge(rig, pub, mode, rp.rate_hz, self.context.clock.now_ns)
        if rig.lifecycle.value == "unconfigured":
            rig.configure()
        self._bridge.start()
        # the first frame must cross: wait until the publisher has reached this session
        end = time.monotonic() + self.cfg.first_frame_timeout_s
        while pub.peers() == 0 and time.monotonic() < end:
            time.sleep(0.01)

    def _wait_first_intrinsics(self, timeout: float) -> Intrinsics:
        end = time.monotonic() + timeout
        while True:
            if self._bridge is not None and self._bridge.mode == "lockstep":
                self._bridge.trigger()
            with self._cond:
                self._cond.wait_for(lambda: self._item is not None,
                                    min(0.2, max(0.0, end - time.monotonic())))
                item = self._item
            if item is not None:
                if item.header.intrinsics is None:
                    raise DeviceError(
                        f"zenoh camera: frames on {self.cfg.key!r} carry no intrinsics; give "
                        "`intrinsics:` (width, height, fx, fy, cx, cy) in the camera config")
                return item.header.intrinsics
            if time.monotonic() >= end:
                raise DeviceError(
                    f"zenoh camera: no frame on {self.cfg.key!r} within {timeout:g} s to learn "
                    f"the intrinsics ({self._presence()}). Start the publisher, or give "
                    "`intrinsics:` in the config.")

    def on_close(self) -> None:
        self._stop.set()  # also mutes liveliness: our own bridge's exit is no loss
        if self._bridge is not None:
            self._bridge.stop()
            self._bridge = None
        for obj in (self._live_sub, self._sub):
            if obj is not None:
                with contextlib.suppress(zenoh.ZError):
                    obj.undeclare()  # wakes the reader's recv() with "closed"
        self._live_sub = self._sub = None
        if self._session is not None:
            self._session.close()
            self._session = None
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        self._flush_events()

    # -- background -----------------------------------------------------------------------
    def _event(self, kind: str, message: str, **data: Any) -> None:
        """Queued from Zenoh's and our threads; emitted from the loop's thread on read."""
        log.info("%s: %s", kind, message)
        self._events.append((kind, message, data))

    def _flush_events(self) -> None:
        while self._events:
            kind, message, data = self._events.popleft()
            self.context.emit(kind, message, data)

    def _reader(self) -> None:
        handler = self._sub.handler  # recv on the handler: undeclare may run concurrently
        clock = self.context.clock
        ros_parse = {"ros2_image": ros2.parse_image,
                     "ros2_compressed_image": ros2.parse_compressed}.get(self.cfg.format)
        ros_seq = 0
        while not self._stop.is_set():
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return  # the subscriber was undeclared: closing
            rx_ns = clock.now_ns()
            if ros_parse is not None:
                try:
                    msg = ros_parse(sample.payload.to_bytes())
                except WireError as e:
                    self._undecodable(e)
                    continue
                ros_seq += 1  # ROS 2 messages carry no sequence number: count arrivals
                self._accept(FrameHeader(msg.encoding, StampClock.REALTIME, ros_seq,
                                         msg.stamp_ns, 0, msg.width, msg.height, None),
                             msg.data, rx_ns, msg.image)
                continue
            att = sample.attachment
            try:
                header = decode_header(att.to_bytes() if att is not None else None)
            except WireError as e:
                self._undecodable(e)
                continue
            self._accept(header, sample.payload.to_bytes(), rx_ns)

    def _accept(self, h: FrameHeader, payload: bytes, rx_ns: int,
                image: Image | None = None) -> None:
        with self._cond:
            self.counts["received"] += 1
            if self._source is not None and h.source_id != self._source:
                self.counts["source_changes"] += 1
                self._event("camera.source_changed", f"zenoh camera: new source on "
                            f"{self.cfg.key!r} (publisher restarted), seq {h.seq}",
                            source_id=h.source_id, seq=h.seq)
            self._source = h.source_id
            last = self._last_seq.get(h.source_id)
            if last is not None:
                if h.seq <= last:
                    self.counts["out_of_order"] += 1
                    return
                self.counts["dropped"] += h.seq - last - 1
            self._last_seq[h.source_id] = h.seq
            if len(self._last_seq) > 16:
                self._last_seq.pop(next(iter(self._last_seq)))
            if self._item is not None and not self._item_read:
                self.counts["superseded"] += 1
            self._item = _Item(h, payload, rx_ns, image)
            self._item_read = False
            self._last_rx = time.monotonic()
            if not self._streaming:
                self._streaming = True
                if self.counts["stream_lost"]:
                    self._event("camera.stream_resumed", f"zenoh camera: frames on "
                                f"{self.cfg.key!r} again", seq=h.seq)
            if h.clock is not StampClock.EXTERNAL:
                src_now = time.time_ns() if h.clock is StampClock.REALTIME \
                    else time.monotonic_ns()
                self.latency_ms.add((src_now - h.stamp_ns) * 1e-6)
            self._cond.notify_all()

    def _undecodable(self, e: Exception) -> None:
        with self._cond:
            self.counts["undecodable"] += 1
            self._last_error = str(e)
        now = time.monotonic()
        if now - self._err_logged > 2.0:  # throttled: a stream of garbage is one event
            self._err_logged = now
            self._event("camera.undecodable", f"zenoh camera: skipped an undecodable frame on "
                        f"{self.cfg.key!r}: {e}", total=self.counts["undecodable"])

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                was_lost = not self._alive and self._ever_alive
                self._alive.add(key)
                self._ever_alive = True
                if was_lost:
                    self._event("camera.publisher_back", f"zenoh camera: publisher {key!r} is "
                                "back", key=key)
            else:
                self._alive.discard(key)
                if not self._alive and not self._stop.is_set():
                    self.counts["publisher_lost"] += 1
                    self._event("camera.publisher_lost", f"zenoh camera: publisher {key!r} went "
                                "away (exited, or its link lease expired)", key=key)
            self._cond.notify_all()

    def _monitor(self) -> None:
        period = min(0.25, self.cfg.lost_after_s / 4)
        while not self._stop.wait(period):
            with self._cond:
                if self._streaming and time.monotonic() - self._last_rx > self.cfg.lost_after_s:
                    self._streaming = False
                    self.counts["stream_lost"] += 1
                    if self._item is not None and not self._item_read:
                        # older than lost_after_s: not a live frame any more, never handed out
                        self._item_read = True
                        self._last_read = (self._item.header.source_id, self._item.header.seq)
                        self.counts["stale"] += 1
                    self._event("camera.stream_lost", f"zenoh camera: no frame on "
                                f"{self.cfg.key!r} for {self.cfg.lost_after_s:g} s "
                                f"({self._presence()})", lost_after_s=self.cfg.lost_after_s)

    # -- state ------------------------------------------------------------------------------
    @property
    def publisher_alive(self) -> bool | None:
        """Liveliness of the publisher: None when not watched, never seen, or closed."""
        if not self.cfg.liveliness or not self._ever_alive or self._stop.is_set():
            return None
        return bool(self._alive)

    @property
    def streaming(self) -> bool:
        return self._streaming

    def _presence(self) -> str:
        n = peers(self._session) if self._session is not None else 0
        alive = {None: "unknown", True: "alive", False: "gone"}[self.publisher_alive]
        hint = "" if n else ("; no peer connected: check the endpoints, and TLS certificates or "
                             "credentials (Zenoh fails those silently)")
        return f"{n} peer(s), publisher {alive}{hint}"

    # -- reading ---------------------------------------------------------------------------
    def _frame(self, item: _Item) -> Frame:
        """Decode an item into a Frame on the loop's clock (cached per item)."""
        if self._cached is not None and self._cached[0] is item:
            return self._cached[1]
        h = item.header
        img = item.image if item.image is not None else decode_image(h, item.payload)
        if self.cfg.stamps == "receive":
            stamp = item.rx_ns
        elif h.clock is StampClock.EXTERNAL:
            stamp = h.stamp_ns
        else:
            src_now = time.time_ns() if h.clock is StampClock.REALTIME else time.monotonic_ns()
            stamp = h.stamp_ns - (src_now - self.context.clock.now_ns())
        if self.cfg.intrinsics is not None:
            intr = self.intrinsics
            if (intr.width, intr.height) != (h.width, h.height):
                raise WireError(f"frame is {h.width}x{h.height} but the configured intrinsics "
                                f"are for {intr.width}x{intr.height}")
        elif h.intrinsics is not None:
            intr = h.intrinsics
        elif self._intr is not None:
            intr = self._intr.scaled(h.width / self._intr.width, h.height / self._intr.height)
        else:
            raise WireError("frame without intrinsics and none configured")
        truth = self._bridge.truth(h.source_id, h.seq) if self._bridge is not None else None
        frame = Frame(img, stamp, h.seq, intr, truth)
        self._cached = (item, frame)
        return frame

    def on_read(self, timeout: float) -> Frame:
        self._flush_events()
        want: tuple[int, int] | None = None  # lockstep: the frame rendered for this read
        if self._bridge is not None:
            if self._bridge.error is not None:
                raise DeviceError(f"zenoh camera: rig publisher failed: {self._bridge.error}")
            if self._bridge.mode == "lockstep":
                want = (self._bridge.source_id, self._bridge.trigger())
        end = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                item = self._item
                if item is not None and (item.header.source_id, item.header.seq) != \
                        self._last_read and (want is None or (
                            item.header.source_id == want[0] and item.header.seq >= want[1])):
                    self._item_read = True
                    self._last_read = (item.header.source_id, item.header.seq)
                    try:
                        frame = self._frame(item)
                    except WireError as e:
                        self._undecodable(e)  # the condition's lock is re-entrant
                        continue
                    age = (self.context.clock.now_ns() - frame.stamp_ns) * 1e-9
                    if self.cfg.max_age_s is not None and age > self.cfg.max_age_s:
                        self.counts["stale"] += 1
                        continue
                    return frame
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"zenoh camera: no new frame on {self.cfg.key!r} within "
                                       f"{timeout:.3f} s ({self._presence()})")
                self._cond.wait(left)

    def read_latest(self, max_age: float) -> Frame:
        """The newest frame even if returned before; :class:`StaleFrameError` when it is older
        than ``max_age`` s on the loop's clock (or there is none)."""
        self.require_active("read_latest()")
        self._flush_events()
        with self._cond:
            item = self._item
            if item is None:
                raise StaleFrameError(f"zenoh camera: no frame yet on {self.cfg.key!r} "
                                      f"({self._presence()})")
            try:
                frame = self._frame(item)
            except WireError as e:
                self.counts["undecodable"] += 1
                raise StaleFrameError(f"zenoh camera: newest frame undecodable: {e}") from None
            age = (self.context.clock.now_ns() - frame.stamp_ns) * 1e-9
            if age > max_age:
                self.counts["stale"] += 1
                raise StaleFrameError(f"zenoh camera: newest frame is {age * 1e3:.1f} ms old "
                                      f"(max {max_age * 1e3:.1f} ms; {self._presence()})")
            self._item_read = True
            self._last_read = (item.header.source_id, item.header.seq)
            return frame

    def stats(self) -> dict[str, Any]:
        self._flush_events()
        with self._cond:
            out: dict[str, Any] = dict(self.counts)
        lat = self.latency_ms.summary()
        out["latency_ms_p50"] = lat["p50"]
        out["latency_ms_p99"] = lat["p99"]
        out["publisher_alive"] = self.publisher_alive
        if self._session is not None:
            out["peers"] = peers(self._session)
        if self._last_error:
            out["last_error"] = self._last_error
        return out

"""Frame publisher: ``dvs-hw camera-publish`` (or ``python -m dvs_hw_zenoh_camera.publisher``).

Sends frames from an OpenCV capture device, a video file, an image folder (through the
``opencv`` camera plugin) or a rig's camera (``rig:planar``) at a set rate and encoding, in the
wire format of :mod:`dvs_hw_zenoh_camera.wire`. Congestion control DROP and priority REAL_TIME:
on a slow link an old frame is dropped rather than delaying the next. A liveliness token on the
frame key tells subscribers at once when this publisher exits, and after the link lease when it
hangs.
"""

from __future__ import annotations

import argparse
import contextlib
import secrets
import signal
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
import zenoh
from dvs_hw_opencv_camera import EndOfStream

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import Camera, DeviceError, Rig
from dvs_hw.types import Frame, GroundTruth, Image, Intrinsics

from .session import SessionConfig, open_session, peers
from .wire import Encoding, StampClock, encode_frame

DEFAULT_KEY = "dvs/camera/0"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class FramePublisher:
    """One Zenoh session, one publisher and one liveliness token on ``key``."""

    def __init__(self, session: SessionConfig, key: str = DEFAULT_KEY,
                 encoding: Encoding = Encoding.BGR8, jpeg_quality: int = 80,
                 clock: StampClock = StampClock.REALTIME,
                 resolve: Callable[[str], Path] = Path, liveliness: bool = True) -> None:
        self.session_cfg = session
        self.key = key
        self.encoding = encoding
        self.jpeg_quality = jpeg_quality
        self.clock = clock
        self.resolve = resolve
        self.liveliness = liveliness
        self.source_id = secrets.randbits(64)
        self.seq = 0
        self.published = 0
        self._session: zenoh.Session | None = None
        self._pub: zenoh.Publisher | None = None
        self._token: zenoh.LivelinessToken | None = None

    def open(self) -> FramePublisher:
        self._session = open_session(self.session_cfg, self.resolve)
        try:
            self._pub = self._session.declare_publisher(
                self.key, encoding=zenoh.Encoding(self.encoding.mime),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME, express=True)
            if self.liveliness:
                self._token = self._session.liveliness().declare_token(self.key)
        except BaseException:
            self.close()
            raise
        return self

    def peers(self) -> int:
        return peers(self._session) if self._session is not None else 0

    def publish(self, image: Image, stamp_ns: int,
                intrinsics: Intrinsics | None) -> int:
        """Send one frame; returns its sequence number (1, 2, ...)."""
        if self._pub is None:
            raise RuntimeError("FramePublisher.publish() before open()")
        self.seq += 1
        payload, attachment = encode_frame(
            image, stamp_ns=stamp_ns, seq=self.seq, intrinsics=intrinsics,
            encoding=self.encoding, source_id=self.source_id, clock=self.clock,
            jpeg_quality=self.jpeg_quality)
        self._pub.put(payload, attachment=attachment)
        self.published += 1
        return self.seq

    def close(self) -> None:
        """Undeclare the token (subscribers see the DELETE at once) and close the session."""
        for obj in (self._token, self._pub):
            if obj is not None:
                with contextlib.suppress(zenoh.ZError):
                    obj.undeclare()
        self._token = self._pub = None
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> FramePublisher:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


class RigBridge:
    """Publishes a rig's camera over Zenoh from inside the loop's process, so the loop consumes
    the rig's frames through the network camera while the rig's actuator stays in the loop.

    ``lockstep``: each :meth:`trigger` (called by the subscribing camera's read) renders the
    rig's current view and publishes it, so a simulated-clock run stays deterministic and
    every frame crosses Zenoh. ``free``: a thread publishes at ``rate_hz`` on the wall clock,
    like a real camera. Ground truth cannot cross the wire; it is kept here by (source, seq) so
    the camera can hand it back with the frame (the same process, the same capture).
    """

    def __init__(self, rig: Rig, publisher: FramePublisher, mode: str = "lockstep",
                 rate_hz: float = 30.0, now_ns: Callable[[], int] | None = None) -> None:
        self.rig = rig
        self.now_ns = now_ns
        self.publisher = publisher
        self.mode = mode
        self.rate_hz = rate_hz
        self._camera: Camera | None = None
        self._truth: OrderedDict[int, GroundTruth | None] = OrderedDict()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        cam = self.rig.camera()
        if cam.lifecycle.value == "unconfigured":
            cam.configure()
        if cam.lifecycle.value != "active":
            cam.activate()
        self._camera = cam
        self.publisher.open()
        if self.mode == "free":
            self._thread = threading.Thread(target=self._run, name="zenoh-rig-bridge",
                                            daemon=True)
            self._thread.start()

    @property
    def source_id(self) -> int:
        return self.publisher.source_id

    def trigger(self) -> int:
        """Capture the rig's current view and publish it; returns the sequence number."""
        assert self._camera is not None
        with self._lock:
            frame = self._camera.read(1.0)
            # stamped on the loop's clock at capture: in lockstep that is the rig's own stamp
            # (the world was just advanced to now); a free-running bridge renders between the
            # loop's steps, where the rig's stamp is that of the last step (0 before the first)
            stamp = self.now_ns() if self.now_ns is not None else frame.stamp_ns
            seq = self.publisher.publish(frame.image, stamp, frame.intrinsics)
            self._truth[seq] = frame.truth
            while len(self._truth) > 64:
                self._truth.popitem(last=False)
            return seq

    def truth(self, source_id: int, seq: int) -> GroundTruth | None:
        if source_id != self.publisher.source_id:
            return None
        with self._lock:
            return self._truth.get(seq)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        deadline = time.monotonic()
        try:
            while not self._stop.is_set():
                self.trigger()
                deadline = max(deadline + period, time.monotonic() - period)
                if self._stop.wait(max(0.0, deadline - time.monotonic())):
                    return
        except BaseException as e:  # the camera reports it on the next read
            self.error = e

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.publisher.close()
        if self._camera is not None:
            self._camera.close()
            self._camera = None


# -- the command ------------------------------------------------------------------------------
def _source_camera(args: argparse.Namespace, ctx: BuildContext) -> tuple[Camera, Rig | None]:
    """The camera frames come from: an OpenCV source or a rig's camera."""
    src: str = args.source
    if src.startswith("rig:"):
        from dvs_hw import registry

        name = src[4:]
        cls = registry.load("rig", name)
        data: dict[str, Any] = {"plugin": name}
        if args.rig_config:
            loaded = yaml.safe_load(Path(args.rig_config).read_text()) or {}
            section = loaded.get("rig") or loaded
            if not isinstance(section, dict):
                raise ValueError(f"{args.rig_config}: expected a mapping (or a `rig:` section)")
            data.update(section)
            data["plugin"] = name
        rig = cls(cls.Config.model_validate(data), ctx)
        assert isinstance(rig, Rig)
        rig.configure()
        return rig.camera(), rig
    from dvs_hw_opencv_camera import OpenCVCamera, OpenCVCameraConfig

    source: int | str = int(src) if src.isdigit() else src
    kw: dict[str, Any] = {"source": source, "loop": args.loop, "fov_deg": args.fov_deg}
    for k in ("width", "height", "fps", "fourcc"):
        if getattr(args, k) is not None:
            kw[k] = getattr(args, k)
    is_device = isinstance(source, int) or str(source).startswith("/dev/")
    kw["replay"] = "realtime" if is_device else "sequential"  # replays: paced here, in order
    return OpenCVCamera(OpenCVCameraConfig(**kw), ctx), None


def _session_from_args(args: argparse.Namespace) -> SessionConfig:
    if args.session:
        data = yaml.safe_load(Path(args.session).read_text()) or {}
        return SessionConfig.model_validate(data.get("session", data))
    connect = args.connect if args.connect or args.listen else [DEFAULT_ENDPOINT]
    return SessionConfig(listen=args.listen or [], connect=connect or [], lease_s=args.lease)


def publish_loop(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    ctx = BuildContext()
    enc = Encoding.parse(args.encoding)
    session = _session_from_args(args)
    camera, rig = _source_camera(args, ctx)
    intr_override: Intrinsics | None = None
    rt_offset = time.time_ns() - time.monotonic_ns()
    clock = StampClock.REALTIME if args.stamp == "realtime" else StampClock.MONOTONIC
    period = 1.0 / args.rate
    n = 0
    t_start = time.monotonic()
    try:
        camera.activate()
        if args.intrinsics:
            fx, fy, cx, cy = (float(x) for x in args.intrinsics.split(","))
            ci = camera.intrinsics
            intr_override = Intrinsics(ci.width, ci.height, fx, fy, cx, cy)
        with FramePublisher(session, args.key, enc, args.jpeg_quality, clock) as pub:
            print(f"camera-publish: {args.source} -> {args.key!r} at {args.rate:g} Hz "
                  f"({enc.name}), listen {session.listen} connect {session.connect}"
                  f"{' tls' if session.tls else ''}{' auth' if session.auth else ''}",
                  file=sys.stderr,
                  flush=True)
            deadline = time.monotonic()
            while not stop.is_set():
                if args.count and n >= args.count:
                    break
                if args.duration and time.monotonic() - t_start >= args.duration:
                    break
                if rig is not None:
                    rig.advance_to(time.monotonic())
                frame: Frame = camera.read(2.0)
                stamp = frame.stamp_ns + (rt_offset if clock is StampClock.REALTIME else 0)
                image = frame.image
                intr = intr_override or frame.intrinsics
                if (intr.width, intr.height) != (image.shape[1], image.shape[0]):
                    intr = intr.scaled(image.shape[1] / intr.width, image.shape[0] / intr.height)
                pub.publish(image, stamp, intr)
                n += 1
                deadline = max(deadline + period, time.monotonic() - period)
                stop.wait(max(0.0, deadline - time.monotonic()))
    except EndOfStream as e:
        print(f"camera-publish: {e}", file=sys.stderr)
    finally:
        camera.close()
        if rig is not None:
            rig.close()
    dt = time.monotonic() - t_start
    print(f"camera-publish: {n} frames in {dt:.2f} s ({n / dt if dt > 0 else 0:.1f}/s)",
          file=sys.stderr, flush=True)
    return 0


def _handler(args: argparse.Namespace) -> int:
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return publish_loop(args, stop)
    except (DeviceError, ConnectionError, OSError, ValueError) as e:
        print(f"camera-publish: {e}", file=sys.stderr)
        return 2
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default="0", help="device index (0), /dev/videoN, video file, "
                   "image folder, or rig:NAME (a rig plugin's camera, e.g. rig:planar)")
    p.add_argument("--rig-config", help="YAML with the rig's config (a run config's `rig:` "
                   "section or the mapping itself)")
    p.add_argument("--key", default=DEFAULT_KEY, help="Zenoh key expression of the frames")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second")
    p.add_argument("--encoding", default="bgr8", choices=[e.name.lower() for e in Encoding])
    p.add_argument("--jpeg-quality", type=int, default=80)
    p.add_argument("--connect", action="append", help=f"endpoint to connect to (repeatable; "
                   f"default {DEFAULT_ENDPOINT} unless --listen is given)")
    p.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    p.add_argument("--session", help="YAML file with a session mapping (mode, listen, connect, "
                   "tls, auth, ...); overrides --connect/--listen")
    p.add_argument("--lease", type=float, help="link lease (s): subscribers notice a hung "
                   "publisher after this long (Zenoh's default: 10 s)")
    p.add_argument("--count", type=int, default=0, help="stop after N frames (0: never)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: never)")
    p.add_argument("--loop", action="store_true", help="replay a video/folder forever")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--fps", type=float, help="device frame rate to request")
    p.add_argument("--fourcc", help="device pixel format, e.g. MJPG")
    p.add_argument("--fov-deg", type=float, default=60.0, help="intrinsics from this horizontal "
                   "field of view (OpenCV sources without --intrinsics)")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels (calibrated)")
    p.add_argument("--stamp", choices=["realtime", "monotonic"], default="realtime",
                   help="clock of the capture stamps on the wire (realtime: across NTP/PTP-"
                   "synchronised machines; monotonic: same host only)")


def register(subparsers: Any) -> None:
    """``dvs_hw.commands`` entry point: adds ``dvs-hw camera-publish``."""
    p = subparsers.add_parser("camera-publish", help="publish camera frames over Zenoh")
    add_arguments(p)
    p.set_defaults(func=_handler)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="camera-publish", description=__doc__.split("\n")[0])
    add_arguments(p)
    return _handler(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

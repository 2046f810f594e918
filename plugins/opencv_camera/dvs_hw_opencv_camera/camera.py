"""A camera on the loop's own machine through OpenCV: a capture device, a video file or a folder
of images (replay).

A live device delivers frames at its own rate; the loop must always get the newest one, never a
backlog, so a reader thread grabs continuously and keeps only the latest frame with the stamp
taken right after ``grab()`` returned (the capture time on the loop's clock). Replays run the same
way at a set rate (``replay: realtime``) so they behave like a live camera, or hand out every
frame in order on each read (``replay: sequential``), which is deterministic for offline runs.

Errors say what to fix: a missing device, a mode the device refuses (it silently falls back to
another resolution, frame rate or pixel format in OpenCV, so the plugin reads back and checks), a
file that is not a video, an empty folder.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import Camera, DeviceError, PluginConfig
from dvs_hw.types import Frame, Image, Intrinsics

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
_BACKENDS = {"any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG,
             "gstreamer": cv2.CAP_GSTREAMER}


class EndOfStream(DeviceError):
    """A replay reached its last frame and ``loop`` is off."""


log = logging.getLogger(__name__)
_URL = re.compile(r"^(rtsp|rtsps|rtmp|http|https|udp|tcp|srt)://", re.I)


class StaleFrameError(TimeoutError):
    """The newest frame is older than the caller accepts (or there is none yet)."""


class IntrinsicsConfig(BaseModel):
    """Calibrated pinhole intrinsics in pixels for the delivered resolution."""

    model_config = ConfigDict(extra="forbid")
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float


class OpenCVCameraConfig(PluginConfig):
    plugin: Literal["opencv"] = "opencv"
    source: int | str = Field(0, description="device index (0), device path (/dev/video0), "
                              "stream URL (rtsp://, http(s)://, udp://, tcp:// of an IP camera), "
                              "video file or image folder (relative to the config file)")
    kind: Literal["auto", "device", "stream", "video", "images"] = Field(
        "auto", description="what 'source' is; auto: int or /dev/* -> device, URL -> stream, "
        "folder -> images, file -> video")
    backend: Literal["any", "v4l2", "ffmpeg", "gstreamer"] = "any"
    width: int | None = Field(None, ge=1, description="requested width (px); checked")
    height: int | None = Field(None, ge=1, description="requested height (px); checked")
    fps: float | None = Field(None, gt=0, description="device: requested frame rate (checked); "
                              "replay: rate in realtime mode (default: the file's or 30)")
    fourcc: str | None = Field(None, description="device pixel format, e.g. MJPG or YUYV")
    color: Literal["bgr", "mono"] = "bgr"
    replay: Literal["realtime", "sequential"] = Field(
        "realtime", description="video/images: paced reader thread keeping the newest frame, or "
        "every frame in order on each read")
    loop: bool = Field(False, description="replay: start over at the end")
    intrinsics: IntrinsicsConfig | None = Field(None, description="calibrated intrinsics")
    fov_deg: float = Field(60.0, gt=1, lt=170, description="horizontal field of view used when "
                           "no intrinsics are given")
    strict_mode: bool = Field(True, description="refuse a device that does not deliver the "
                              "requested width/height/fps/fourcc (else: event and go on)")
    fps_tolerance: float = Field(0.5, ge=0, description="accepted |fps read back - fps|")
    open_timeout_s: float = Field(5.0, gt=0, description="stream: give up opening it, and "
                                  "reading a frame, after this long (FFmpeg/GStreamer honour it)")

    @field_validator("fourcc")
    @classmethod
    def _fourcc4(cls, v: str | None) -> str | None:
        if v is not None and len(v) != 4:
            raise ValueError(f"fourcc must be 4 characters (e.g. MJPG, YUYV), got {v!r}")
        return v


def _fourcc_str(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))


class _Source:
    """Where frames come from; ``next()`` returns an image or None at the end."""

    description = "source"
    nominal_fps = 30.0
    live = False

    def next(self) -> Image | None:
        raise NotImplementedError

    def rewind(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class _CaptureSource(_Source):
    """cv2.VideoCapture on a device or a file; grab() then retrieve() so the stamp taken in
    between is the capture time, not the decode time."""

    def __init__(self, target: int | str, api: int, live: bool, stream: bool = False,
                 params: list[int] | None = None, timeout_s: float = 0.0) -> None:
        self.target = target
        self.live = live
        self.description = (f"stream {target}" if stream else f"device {target!r}" if live
                            else f"video {target}")
        self.cap = (cv2.VideoCapture(target, api, params) if params
                    else cv2.VideoCapture(target, api))
        if not self.cap.isOpened():
            self.cap.release()
            if stream:
                raise DeviceError(
                    f"opencv camera: cannot open stream {target} within {timeout_s:g} s "
                    "(open_timeout_s): is the camera on and reachable, the URL, port and "
                    "credentials right? Try it with `ffplay URL`.")
            if live:
                raise DeviceError(
                    f"opencv camera: cannot open device {target!r}: missing, busy (another "
                    "program holds it) or no permission (user in group 'video'?). List devices "
                    "with `v4l2-ctl --list-devices` or `ls /dev/video*`.")
            raise DeviceError(f"opencv camera: {target} is not a video OpenCV can decode")
        fps = self.cap.get(cv2.CAP_PROP_FPS)
        self.nominal_fps = float(fps) if fps and fps > 0 and np.isfinite(fps) else 30.0

    def grab(self) -> bool:
        return bool(self.cap.grab())

    def retrieve(self) -> Image | None:
        ok, img = self.cap.retrieve()
        return img if ok else None

    def next(self) -> Image | None:
        return self.retrieve() if self.grab() else None

    def rewind(self) -> None:
        self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)

    def close(self) -> None:
        self.cap.release()


class _FolderSource(_Source):
    def __init__(self, folder: Path) -> None:
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise DeviceError(f"opencv camera: no images ({', '.join(IMAGE_SUFFIXES)}) in "
                              f"{folder}")
        self.description = f"images {folder} ({len(self.files)} files)"
        self.i = 0

    def next(self) -> Image | None:
        if self.i >= len(self.files):
            return None
        path = self.files[self.i]
        self.i += 1
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DeviceError(f"opencv camera: cannot read image {path}")
        return img

    def rewind(self) -> None:
        self.i = 0


class OpenCVCamera(Camera):
    """Frames from a local device, a video file or an image folder (see the module doc)."""

    Config = OpenCVCameraConfig

    def __init__(self, config: OpenCVCameraConfig | None = None,
                 context: BuildContext | None = None) -> None:
        super().__init__(config or OpenCVCameraConfig(), context or BuildContext())
        self.cfg: OpenCVCameraConfig = self.config  # type: ignore[assignment]
        self._src: _Source | None = None
        self._intr: Intrinsics | None = None
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._returned_seq = 0
        self._seq = 0
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._captured = 0
        self._superseded = 0
        self._stale = 0
        self._failures = 0
        self._rewinds = 0
        self._mode: dict[str, Any] = {}
        self._pending_first: Image | None = None

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def intrinsics(self) -> Intrinsics:
        if self._intr is None:
            raise DeviceError("opencv camera: intrinsics are known after configure()")
        return self._intr

    def _kind(self) -> str:
        c = self.cfg
        if c.kind != "auto":
            return c.kind
        if isinstance(c.source, int) or str(c.source).startswith("/dev/"):
            return "device"
        if _URL.match(str(c.source)):
            return "stream"
        path = self.context.resolve(c.source)
        if path.is_dir():
            return "images"
        if path.is_file():
            return "video"
        raise DeviceError(f"opencv camera: source {c.source!r} ({path}) does not exist; give a "
                          "device index, a /dev/video* path, a video file or an image folder")

    def _open(self) -> _Source:
        c = self.cfg
        kind = self._kind()
        api = _BACKENDS[c.backend]
        if kind == "device":
            target: int | str = c.source
            if isinstance(target, str) and target.isdigit():
                target = int(target)
            if isinstance(target, str) and not os.path.exists(target):
                raise DeviceError(f"opencv camera: device {target} does not exist (is the camera "
                                  "plugged in? `ls /dev/video*`)")
            src = _CaptureSource(target, api, live=True)
            self._set_mode(src)
            return src
        if kind == "stream":
            ms = round(c.open_timeout_s * 1000)
            return _CaptureSource(str(c.source), _BACKENDS["ffmpeg"] if c.backend == "any"
                                  else api, live=True, stream=True,
                                  params=[cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms,
                                          cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms],
                                  timeout_s=c.open_timeout_s)
        path = self.context.resolve(c.source)
        if kind == "images":
            if not path.is_dir():
                raise DeviceError(f"opencv camera: image folder {path} does not exist")
            return _FolderSource(path)
        if not path.is_file():
            raise DeviceError(f"opencv camera: video file {path} does not exist")
        return _CaptureSource(str(path), api, live=False)

    def _set_mode(self, src: _CaptureSource) -> None:
        """Ask for the mode, then read it back: OpenCV falls back silently."""
        c = self.cfg
        cap = src.cap
        if c.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*c.fourcc))
        if c.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, c.width)
        if c.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, c.height)
        if c.fps:
            cap.set(cv2.CAP_PROP_FPS, c.fps)
        got_fps = float(cap.get(cv2.CAP_PROP_FPS))
        got_fourcc = _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC))
        self._mode = {"fps": got_fps, "fourcc": got_fourcc}
        problems = []
        if c.fps and abs(got_fps - c.fps) > c.fps_tolerance:
            problems.append(f"fps {got_fps:g} instead of {c.fps:g}")
        if c.fourcc and got_fourcc != c.fourcc:
            problems.append(f"pixel format {got_fourcc!r} instead of {c.fourcc!r}")
        self._mode_problems(problems, src.description)

    def _mode_problems(self, problems: list[str], what: str) -> None:
        if not problems:
            return
        msg = f"opencv camera: {what} refused the requested mode: " + "; ".join(problems)
        if self.cfg.strict_mode:
            raise DeviceError(msg + " (choose a mode the device lists in `v4l2-ctl "
                              "--list-formats-ext`, or set strict_mode: false)")
        self.context.emit("camera.mode_fallback", msg, {"problems": problems})

    def _prepare(self, img: Image) -> Image:
        if img.dtype != np.uint8:
            img = cv2.convertScaleAbs(img, alpha=255.0 / max(1.0, float(img.max())))
        if self.cfg.color == "mono":
            if img.ndim == 3:
                code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
                img = cv2.cvtColor(img, code)
        elif img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        return np.ascontiguousarray(img)

    def on_configure(self) -> None:
        c = self.cfg
        self._src = self._open()
        try:
            first = self._next_image()
            if first is None:
                raise DeviceError(f"opencv camera: {self._src.description} gave no frame")
            h, w = first.shape[:2]
            problems = []
            if c.width and w != c.width:
                problems.append(f"width {w} instead of {c.width}")
            if c.height and h != c.height:
                problems.append(f"height {h} instead of {c.height}")
            self._mode_problems(problems, self._src.description)
            if c.intrinsics is not None:
                i = c.intrinsics
                self._intr = Intrinsics(w, h, i.fx, i.fy, i.cx, i.cy)
            else:
                self._intr = Intrinsics.from_fov(w, h, c.fov_deg)
            # a replay hands its first frame out first; a live one is stale by activate()
            self._pending_first = None if self._src.live else first
        except BaseException:
            self._src.close()
            self._src = None
            raise

    def _next_image(self) -> Image | None:
        """The next raw image; None at the end of a replay (after rewinding if ``loop``)."""
        assert self._src is not None
        img = self._src.next()
        if img is None and not self._src.live and self.cfg.loop:
            self._src.rewind()
            self._rewinds += 1
            img = self._src.next()
        return img

    def _capture(self) -> Frame | None:
        """One frame stamped at capture on the loop's clock; None at the end."""
        assert self._src is not None
        img: Image | None
        if self._pending_first is not None:
            img, self._pending_first = self._pending_first, None
            stamp = self.context.clock.now_ns()
        elif isinstance(self._src, _CaptureSource) and self._src.live:
            if not self._src.grab():
                raise DeviceError(f"opencv camera: {self._src.description} stopped delivering "
                                  "frames (unplugged?)")
            stamp = self.context.clock.now_ns()
            img = self._src.retrieve()
            if img is None:
                raise DeviceError(f"opencv camera: {self._src.description}: retrieve failed")
        else:
            img = self._next_image()
            stamp = self.context.clock.now_ns()
            if img is None:
                return None
        self._seq += 1
        self._captured += 1
        return Frame(self._prepare(img), stamp, self._seq, self.intrinsics)

    def on_activate(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            raise DeviceError("opencv camera: the previous reader is still stuck in grab() "
                              "(a stalled stream); close the camera and open it again")
        self._stop.clear()
        self._error = None
        if self._threaded:
            self._thread = threading.Thread(target=self._reader, name="opencv-camera",
                                            daemon=True)
            self._thread.start()

    @property
    def _threaded(self) -> bool:
        assert self._src is not None
        return self._src.live or self.cfg.replay == "realtime"

    def _reader(self) -> None:
        """Keep the newest frame; replays paced with absolute deadlines at the replay rate."""
        assert self._src is not None
        live = self._src.live
        period = 1.0 / (self.cfg.fps or self._src.nominal_fps)
        deadline = time.monotonic()
        try:
            while not self._stop.is_set():
                if not live:
                    delay = deadline - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        return
                    deadline = max(deadline + period, time.monotonic() - period)
                frame = self._capture()
                with self._cond:
                    if frame is None:
                        self._error = EndOfStream(
                            f"opencv camera: end of {self._src.description}")
                        self._cond.notify_all()
                        return
                    if self._latest is not None and self._latest.seq > self._returned_seq:
                        self._superseded += 1
                    self._latest = frame
                    self._cond.notify_all()
        except BaseException as e:  # the loop must see the device fault, not a dead thread
            with self._cond:
                self._failures += 1
                self._error = e if isinstance(e, DeviceError) else DeviceError(
                    f"opencv camera: reader failed: {type(e).__name__}: {e}")
                self._cond.notify_all()

    def on_deactivate(self) -> None:
        self._stop.set()
        if self._thread is not None:
            # a stalled stream's grab() returns after its read timeout (open_timeout_s)
            self._thread.join(timeout=2.0 + self.cfg.open_timeout_s)
            if not self._thread.is_alive():
                self._thread = None

    def on_close(self) -> None:
        self.on_deactivate()
        if self._thread is not None:  # still inside the capture: releasing it under the
            log.warning("opencv camera: reader thread still in grab(); capture not released")
            return                    # thread would be a use-after-free in OpenCV
        if self._src is not None:
            self._src.close()
            self._src = None

    # -- reading ---------------------------------------------------------------------------
    def on_read(self, timeout: float) -> Frame:
        if not self._threaded:
            frame = self._capture()
            if frame is None:
                assert self._src is not None
                raise EndOfStream(f"opencv camera: end of {self._src.description}")
            with self._cond:
                self._latest = frame
                self._returned_seq = frame.seq
            return frame
        end = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                if self._latest is not None and self._latest.seq > self._returned_seq:
                    self._returned_seq = self._latest.seq
                    return self._latest
                if self._error is not None:
                    raise self._error
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"opencv camera: no new frame within {timeout:.3f} s")
                self._cond.wait(left)

    def read_latest(self, max_age: float) -> Frame:
        """The newest frame even if returned before, refused when older than ``max_age`` s on
        the loop's clock (:class:`StaleFrameError`)."""
        self.require_active("read_latest()")
        with self._cond:
            frame = self._latest
            if frame is None:
                if self._error is not None:
                    raise self._error
                raise StaleFrameError("opencv camera: no frame yet")
            age = (self.context.clock.now_ns() - frame.stamp_ns) * 1e-9
            if age > max_age:
                self._stale += 1
                raise StaleFrameError(f"opencv camera: newest frame is {age * 1e3:.1f} ms old "
                                      f"(max {max_age * 1e3:.1f} ms)")
            self._returned_seq = max(self._returned_seq, frame.seq)
            return frame

    def stats(self) -> dict[str, Any]:
        with self._cond:
            return {"captured": self._captured, "superseded": self._superseded,
                    "stale": self._stale, "failures": self._failures, "rewinds": self._rewinds,
                    "source": self._src.description if self._src else None, **self._mode}

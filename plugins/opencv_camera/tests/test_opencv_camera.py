"""The local OpenCV camera on files the tests write: a video (cv2.VideoWriter) and PNG folders.

Each frame encodes its index in 8 black/white cells, so content survives MJPEG compression and
tells which frame a read returned.
"""

from __future__ import annotations

import contextlib
import http.server
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from dvs_hw_opencv_camera import EndOfStream, OpenCVCamera, OpenCVCameraConfig
from dvs_hw_opencv_camera.camera import StaleFrameError

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import DeviceError, LifecycleError

W, H, N = 160, 120, 20


def pattern(i: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * 20:(b + 1) * 20] = 255
    return img


def index_of(img: np.ndarray) -> int:
    g = img if img.ndim == 2 else img.mean(axis=2)
    return sum(1 << b for b in range(8) if g[10:-10, b * 20 + 5:(b + 1) * 20 - 5].mean() > 127)


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("vid") / "clip.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (W, H))
    assert wr.isOpened()
    for i in range(N):
        wr.write(pattern(i))
    wr.release()
    return path


def make(tmp: Path | None = None, events: list | None = None, **kw) -> OpenCVCamera:
    ctx = BuildContext(config_dir=tmp or Path.cwd())
    if events is not None:
        ctx.emit = lambda kind, msg, data: events.append((kind, msg, data))
    return OpenCVCamera(OpenCVCameraConfig(**kw), ctx)


def test_sequential_replay_every_frame_in_order(video: Path) -> None:
    with make(source=str(video), replay="sequential") as cam:
        cam.activate()
        assert cam.intrinsics.width == W and cam.intrinsics.height == H
        assert cam.intrinsics.fx == pytest.approx(0.5 * W / np.tan(np.radians(30)))
        seen = []
        for _ in range(N):
            f = cam.read(0.5)
            assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
            seen.append((f.seq, index_of(f.image)))
        assert seen == [(i + 1, i) for i in range(N)]
        with pytest.raises(EndOfStream):
            cam.read(0.5)
        assert cam.stats()["captured"] == N


def test_relative_source_resolves_against_config_dir_and_loops(video: Path) -> None:
    with make(tmp=video.parent, source=video.name, replay="sequential", loop=True) as cam:
        cam.activate()
        idx = [index_of(cam.read(0.5).image) for _ in range(N + 5)]
        assert idx == list(range(N)) + list(range(5))
        assert cam.stats()["rewinds"] == 1


def test_realtime_replay_slow_consumer_gets_newest(video: Path) -> None:
    with make(source=str(video), fps=400.0, loop=True) as cam:
        cam.activate()
        reads = []
        for _ in range(6):
            time.sleep(0.03)  # a slow loop: ~12 frames are captured between reads
            reads.append(cam.read(1.0))
        seqs = [f.seq for f in reads]
        assert seqs == sorted(set(seqs))
        # the newest frame, not the next in a queue: reads skip frames
        assert max(np.diff(seqs)) > 1
        assert cam.stats()["superseded"] > 0
        for f in reads:  # the content is the frame the sequence number says
            assert index_of(f.image) == (f.seq - 1) % N
        stamps = [f.stamp_ns for f in reads]
        assert stamps == sorted(stamps) and stamps[-1] <= time.monotonic_ns()


def test_realtime_replay_ends_with_end_of_stream(video: Path) -> None:
    with make(source=str(video), fps=500.0) as cam:
        cam.activate()
        with pytest.raises(EndOfStream):
            for _ in range(200):
                cam.read(1.0)


def test_read_latest_refuses_stale(video: Path) -> None:
    with make(source=str(video), replay="sequential") as cam:
        cam.activate()
        with pytest.raises(StaleFrameError):
            cam.read_latest(1.0)  # nothing captured yet in sequential mode
        f = cam.read(0.5)
        assert cam.read_latest(10.0).seq == f.seq
        time.sleep(0.02)
        with pytest.raises(StaleFrameError, match="old"):
            cam.read_latest(0.001)
        assert cam.stats()["stale"] == 1


def test_image_folder_mono(tmp_path: Path) -> None:
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), pattern(i * 3))
    (tmp_path / "notes.txt").write_text("ignored")
    with make(source=str(tmp_path), color="mono", replay="sequential") as cam:
        cam.activate()
        frames = [cam.read(0.5) for _ in range(5)]
        assert all(f.image.shape == (H, W) for f in frames)
        assert [index_of(f.image) for f in frames] == [0, 3, 6, 9, 12]


def test_clear_errors(tmp_path: Path, video: Path) -> None:
    with pytest.raises(DeviceError, match="does not exist"):
        make(source=str(tmp_path / "nope.avi")).configure()
    with pytest.raises(DeviceError, match="does not exist"):
        make(source="/dev/video97").configure()
    with pytest.raises(DeviceError, match="cannot open device 97"):
        make(source=97).configure()
    with pytest.raises(DeviceError, match="no images"):
        make(source=str(tmp_path), kind="images").configure()
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"this is not a video" * 10)
    with pytest.raises(DeviceError, match="not a video"):
        make(source=str(bad)).configure()
    with pytest.raises(DeviceError, match="refused the requested mode: width 160 instead of 320"):
        make(source=str(video), width=320).configure()
    with pytest.raises(ValueError, match="fourcc"):
        OpenCVCameraConfig(fourcc="MJPEG")
    with pytest.raises(ValueError, match="extra"):
        OpenCVCameraConfig(sourc=0)


def test_mode_fallback_event_when_not_strict(video: Path) -> None:
    events: list = []
    with make(events=events, source=str(video), width=320, strict_mode=False,
              replay="sequential") as cam:
        cam.activate()
        assert cam.read(0.5).image.shape == (H, W, 3)
    assert events and events[0][0] == "camera.mode_fallback"


def test_lifecycle_and_calibrated_intrinsics(video: Path) -> None:
    cam = make(source=str(video), replay="sequential",
               intrinsics={"fx": 200.0, "fy": 201.0, "cx": 80.0, "cy": 60.0})
    with pytest.raises(LifecycleError):
        cam.read(0.1)
    cam.configure()
    assert (cam.intrinsics.fx, cam.intrinsics.fy, cam.intrinsics.cx) == (200.0, 201.0, 80.0)
    cam.close()
    with pytest.raises(LifecycleError):
        cam.read(0.1)


def test_registered_entry_point() -> None:
    from dvs_hw import registry

    assert registry.load("camera", "opencv") is OpenCVCamera


@contextlib.contextmanager
def _serve(handler: type) -> Iterator[str]:
    """An HTTP server on 127.0.0.1 in a thread; yields its base URL, stops it afterwards."""
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    srv.daemon_threads = True
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()
        t.join(timeout=5)


@pytest.fixture
def http_server(video: Path) -> Iterator[str]:
    """An HTTP server serving the video's folder."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args: Any, **kw: Any) -> None:
            super().__init__(*args, directory=str(video.parent), **kw)

        def log_message(self, *args: object) -> None:
            pass

    with _serve(Quiet) as url:
        yield url


@pytest.fixture
def mjpeg_camera() -> Iterator[str]:
    """An IP camera: an HTTP MJPEG stream (multipart/x-mixed-replace) of the pattern frames at
    30 frames/s, at most 10 s per client."""

    class Stream(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            pass

        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
            self.end_headers()
            try:
                for i in range(300):
                    _, buf = cv2.imencode(".jpg", pattern(i % 256))
                    self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                     + str(len(buf)).encode() + b"\r\n\r\n" + buf.tobytes()
                                     + b"\r\n")
                    time.sleep(1 / 30)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the camera closed the stream

    with _serve(Stream) as url:
        yield f"{url}/video.mjpg"


def test_network_stream_url_is_a_live_camera(mjpeg_camera: str) -> None:
    """A URL source (rtsp://, http://, ...) opens through FFmpeg as a live stream: its frames
    are the camera's, in order, stamped at capture; the first frame grabbed while configuring
    is not handed out later as if fresh."""
    cam = OpenCVCamera(OpenCVCameraConfig(source=mjpeg_camera, open_timeout_s=5.0),
                       BuildContext())
    with cam:
        cam.configure()
        assert cam.stats()["source"] == f"stream {mjpeg_camera}"
        t0 = cam.context.clock.now_ns()  # the reader thread starts grabbing at activate()
        cam.activate()
        frames = [cam.read(5.0) for _ in range(4)]
    idx = [index_of(f.image) for f in frames]
    assert idx == sorted(set(idx)) and idx[0] >= 1, idx  # frame 0 went to the mode check
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and stamps[0] >= t0


def test_network_stream_errors_name_the_url_and_the_timeout(http_server: str) -> None:
    import socket

    with pytest.raises(DeviceError, match=r"cannot open stream http://127\.0\.0\.1:\d+/none"
                       r"\.avi within 0\.5 s"):
        OpenCVCamera(OpenCVCameraConfig(source=f"{http_server}/none.avi", open_timeout_s=0.5),
                     BuildContext()).configure()
    # a camera that accepts the connection and never answers: open_timeout_s bounds the wait
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        url = f"http://127.0.0.1:{silent.getsockname()[1]}/stream"
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match="cannot open stream"):
            OpenCVCamera(OpenCVCameraConfig(source=url, open_timeout_s=0.5),
                         BuildContext()).configure()
        assert time.monotonic() - t0 < 10.0  # gave up (FFmpeg's own default waits forever)

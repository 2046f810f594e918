"""Publisher and subscriber in separate processes over tcp/127.0.0.1 (and tls/) on free ports.

The publisher is the real command (``python -m dvs_hw_zenoh_camera.publisher``) replaying a
folder of PNGs the test writes; each image encodes its index in 8 black/white cells, so a frame's
content can be checked against its sequence number. Every wait is bounded; child processes are
killed in ``finally``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from dvs_hw_zenoh_camera import ZenohCamera, ZenohCameraConfig
from dvs_hw_zenoh_camera.camera import StaleFrameError

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import DeviceError

W, H, N = 160, 120, 16


def pattern(i: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * 20:(b + 1) * 20] = 255
    img[:4, :4] = (0, 0, 255)
    return img


def index_of(img: np.ndarray) -> int:
    g = img if img.ndim == 2 else img.mean(axis=2)
    return sum(1 << b for b in range(8) if g[10:-10, b * 20 + 5:(b + 1) * 20 - 5].mean() > 127)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("frames")
    for i in range(N):
        cv2.imwrite(str(d / f"{i:03d}.png"), pattern(i))
    return d


class Procs:
    """Child processes of one test; all killed at the end whatever happens."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def publisher(self, *args: str) -> subprocess.Popen[bytes]:
        p = subprocess.Popen([sys.executable, "-m", "dvs_hw_zenoh_camera.publisher", *args],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.procs.append(p)
        return p

    def script(self, path: Path, code: str, *args: str) -> subprocess.Popen[bytes]:
        path.write_text(textwrap.dedent(code))
        p = subprocess.Popen([sys.executable, str(path), *args], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
        self.procs.append(p)
        return p

    def kill_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    try:
        yield ps
    finally:
        ps.kill_all()


def camera(events: list | None = None, **kw: Any) -> ZenohCamera:
    ctx = BuildContext()
    if events is not None:
        ctx.emit = lambda kind, msg, data: events.append(kind)
    kw.setdefault("first_frame_timeout_s", 20.0)
    return ZenohCamera(ZenohCameraConfig(**kw), ctx)


def wait_for(cond: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.mark.parametrize("encoding", ["bgr8", "jpeg", "mono8"])
def test_frames_arrive_with_stamps_and_content(folder: Path, procs: Procs, encoding: str
                                               ) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with camera(key="test/cam", session={"listen": [ep]}) as cam:
        procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key", "test/cam",
                        "--connect", ep, "--encoding", encoding, "--fov-deg", "90")
        cam.activate()  # configure() waited for the first frame: intrinsics from the wire
        assert (cam.intrinsics.width, cam.intrinsics.height) == (W, H)
        assert cam.intrinsics.fx == pytest.approx(W / 2)  # 90 deg field of view
        frames = [cam.read(5.0) for _ in range(12)]
        now = time.monotonic_ns()
        seqs = [f.seq for f in frames]
        assert seqs == sorted(set(seqs))
        for f in frames:
            assert f.image.shape == ((H, W) if encoding == "mono8" else (H, W, 3))
            assert index_of(f.image) == (f.seq - 1) % N
            if encoding == "bgr8":
                np.testing.assert_array_equal(f.image, pattern((f.seq - 1) % N))
            assert f.intrinsics == cam.intrinsics
        stamps = [f.stamp_ns for f in frames]
        assert stamps == sorted(stamps)
        # capture stamps are on this process's monotonic clock, in the past, and recent
        assert all(0 < now - s < 10e9 for s in stamps)
        # at 50 Hz the stamps are about 20 ms apart per sequence step
        dt = (stamps[-1] - stamps[0]) / (seqs[-1] - seqs[0]) * 1e-9
        assert 0.005 < dt < 0.2
        st = cam.stats()
        assert st["received"] >= 12 and st["undecodable"] == 0 and st["peers"] == 1
        assert st["latency_ms_p50"] is not None and st["publisher_alive"] is True


def test_slow_consumer_sees_only_newest(folder: Path, procs: Procs) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with camera(key="test/slow", session={"listen": [ep]}) as cam:
        procs.publisher("--source", str(folder), "--loop", "--rate", "200", "--key", "test/slow",
                        "--connect", ep)
        cam.activate()
        first = cam.read(5.0)
        time.sleep(0.4)  # the loop is busy: ~80 frames are published meanwhile
        nxt = cam.read(5.0)
        assert nxt.seq - first.seq >= 5, "a backlog would hand out the next frame in line"
        assert index_of(nxt.image) == (nxt.seq - 1) % N
        third = cam.read(5.0)  # and nothing queued behind it: the one after is newer again
        assert third.seq > nxt.seq
        st = cam.stats()
        assert st["dropped"] + st["superseded"] >= 4


def test_killed_publisher_detected_and_restart_picked_up(folder: Path, procs: Procs) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    events: list[str] = []
    lost_after = 0.5
    with camera(events, key="test/live", session={"listen": [ep]},
                lost_after_s=lost_after) as cam:
        p1 = procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key",
                             "test/live", "--connect", ep)
        cam.activate()
        first = cam.read(5.0)
        assert wait_for(lambda: cam.publisher_alive is True, 5.0)
        p1.kill()
        p1.wait(timeout=10)
        t_kill = time.monotonic()
        # liveliness notices at once; the frame watchdog after lost_after_s
        assert wait_for(lambda: cam.publisher_alive is False and not cam.streaming,
                        lost_after + 3.0), cam.stats()
        detected = time.monotonic() - t_kill
        assert detected < lost_after + 2.0, f"detected after {detected:.2f} s"
        with pytest.raises(TimeoutError, match="publisher gone"):
            cam.read(0.2)
        cam.stats()
        assert "camera.publisher_lost" in events and "camera.stream_lost" in events
        # a restarted publisher: new source, sequence numbers restart without a fake gap
        procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key", "test/live",
                        "--connect", ep)
        again = cam.read(20.0)
        assert index_of(again.image) == (again.seq - 1) % N
        assert again.seq < first.seq + 200
        assert wait_for(lambda: cam.publisher_alive is True, 5.0)
        for _ in range(3):
            cam.read(5.0)
        st = cam.stats()
        for kind in ("camera.publisher_back", "camera.source_changed", "camera.stream_resumed"):
            assert kind in events
        assert st["source_changes"] == 1 and st["publisher_lost"] == 1
        assert st["dropped"] < 50, "the restart must not count as a gap"
        print(f"killed publisher detected after {detected * 1e3:.0f} ms")


CORRUPT = """
import sys, time, zenoh, numpy as np
from dvs_hw_zenoh_camera.session import SessionConfig, open_session
from dvs_hw_zenoh_camera.wire import Encoding, encode_frame
from dvs_hw.types import Intrinsics
ep, rounds = sys.argv[1], int(sys.argv[2])
intr = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
with open_session(SessionConfig(connect=[ep])) as s:
    pub = s.declare_publisher("test/bad")
    time.sleep(0.5)
    seq = 0
    def frame(value, encoding=Encoding.BGR8):
        global seq
        seq += 1
        img = np.full((24, 32, 3), value, np.uint8)
        return encode_frame(img, stamp_ns=time.time_ns(), seq=seq, intrinsics=intr,
                            encoding=encoding, source_id=1)
    for r in range(rounds):
        p, a = frame(100)
        pub.put(p, attachment=a)
        time.sleep(0.03)
        kind = r % 5
        p, a = frame(0, Encoding.JPEG if kind == 3 else Encoding.BGR8)
        if kind == 0:
            pub.put(p, attachment=a[:20])              # truncated header
        elif kind == 1:
            pub.put(p, attachment=b"JUNK" + a[4:])     # bad magic
        elif kind == 2:
            pub.put(p[:-7], attachment=a)              # raw payload of the wrong size
        elif kind == 3:
            pub.put(b"not a jpeg at all", attachment=a)  # undecodable image
        else:
            pub.put(p)                                  # no attachment
        time.sleep(0.03)
    p, a = frame(200)
    for _ in range(20):  # the end marker, until the reader has it
        pub.put(p, attachment=a)
        time.sleep(0.05)
"""


OLD_STAMPS = """
import sys, time, numpy as np
from dvs_hw_zenoh_camera.publisher import FramePublisher
from dvs_hw_zenoh_camera.session import SessionConfig
from dvs_hw_zenoh_camera.wire import Encoding
from dvs_hw.types import Intrinsics
ep, age_s = sys.argv[1], float(sys.argv[2])
intr = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
with FramePublisher(SessionConfig(connect=[ep]), "test/old", Encoding.BGR8) as pub:
    end = time.monotonic() + 60
    k = 0
    while time.monotonic() < end:  # frames stamped age_s before they are sent (a lagging
        k += 1                      # source clock or a queue upstream)
        pub.publish(np.full((24, 32, 3), k % 256, np.uint8), time.time_ns() - int(age_s * 1e9),
                    intr)
        time.sleep(0.02)
"""


def test_stale_frames_refused_and_receive_stamps(procs: Procs, tmp_path: Path) -> None:
    """Frames stamped 1 s before they are sent: ``max_age_s`` makes read() skip them (counted
    stale), ``read_latest(max_age)`` refuses them or returns the newest, and ``stamps:
    receive`` re-stamps them on arrival for a source whose clock cannot be trusted."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with camera(key="test/old", session={"listen": [ep]}) as cam:
        procs.script(tmp_path / "old.py", OLD_STAMPS, ep, "1.0")
        cam.activate()
        f = cam.read(10.0)
        age = (cam.context.clock.now_ns() - f.stamp_ns) * 1e-9
        assert 0.95 < age < 3.0  # the source's stamp, on this clock
        with pytest.raises(StaleFrameError, match="old"):
            cam.read_latest(0.5)
        assert cam.read_latest(5.0).seq >= f.seq
        assert cam.stats()["stale"] >= 1
    with camera(key="test/old", session={"listen": [ep]}, max_age_s=0.5) as cam:
        cam.activate()
        with pytest.raises(TimeoutError, match="no new frame"):
            cam.read(0.5)
        assert cam.stats()["stale"] >= 5  # every frame came in too old and was skipped
    with camera(key="test/old", session={"listen": [ep]}, max_age_s=0.5,
                stamps="receive") as cam:
        cam.activate()
        f = cam.read(5.0)
        assert (cam.context.clock.now_ns() - f.stamp_ns) * 1e-9 < 0.5
        assert cam.stats()["stale"] == 0


def test_corrupt_payloads_counted_and_skipped(procs: Procs, tmp_path: Path) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    rounds = 15
    events: list[str] = []
    with camera(events, key="test/bad", session={"listen": [ep]}) as cam:
        procs.script(tmp_path / "corrupt.py", CORRUPT, ep, str(rounds))
        cam.activate()
        values = []
        end = time.monotonic() + 30
        while time.monotonic() < end:
            f = cam.read(10.0)  # never raises for a corrupt frame: skips it
            values.append(int(f.image[0, 0, 0]))
            if values[-1] == 200:
                break
        assert values[-1] == 200 and set(values) == {100, 200}
        st = cam.stats()
        # every corrupt frame that reached the reader is counted; with a slow reader a few may
        # be superseded before their image is decoded, never more than that
        assert st["undecodable"] >= rounds // 2
        assert st["undecodable"] + st["superseded"] + st["dropped"] >= rounds - 1
        assert "camera.undecodable" in events and st["last_error"]


def test_no_publisher_clear_errors() -> None:
    port = free_port()
    cam = camera(key="test/none", session={"listen": [f"tcp/127.0.0.1:{port}"]},
                 first_frame_timeout_s=0.3)
    with pytest.raises(DeviceError, match=r"no frame on 'test/none' within 0\.3 s.*no peer"):
        cam.configure()
    cam.close()
    with camera(key="test/none", session={"listen": [f"tcp/127.0.0.1:{port}"]},
                intrinsics={"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 32,
                            "cy": 24}) as cam:
        cam.activate()
        assert cam.intrinsics.width == 64
        with pytest.raises(TimeoutError, match="0 peer"):
            cam.read(0.1)


# -- TLS and authentication ----------------------------------------------------------------
def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Throwaway CAs ('ca', 'evil') and leaf certificates for localhost signed by them."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is needed to make test certificates")
    d = tmp_path_factory.mktemp("certs")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for ca in ("ca", "evil"):
        _openssl("req", "-x509", *ec, "-keyout", str(d / f"{ca}.key"), "-out",
                 str(d / f"{ca}.pem"), "-days", "2", "-subj", f"/CN=test {ca}", "-addext",
                 "basicConstraints=critical,CA:TRUE", "-addext",
                 "keyUsage=critical,keyCertSign,cRLSign")
    ext = d / "leaf.ext"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=critical,"
                   "CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    for leaf, ca in (("server", "ca"), ("client", "ca"), ("intruder", "evil")):
        _openssl("req", *ec, "-keyout", str(d / f"{leaf}.key"), "-out", str(d / f"{leaf}.csr"),
                 "-subj", "/CN=localhost")
        _openssl("x509", "-req", "-in", str(d / f"{leaf}.csr"), "-CA", str(d / f"{ca}.pem"),
                 "-CAkey", str(d / f"{ca}.key"), "-CAcreateserial", "-out",
                 str(d / f"{leaf}.pem"), "-days", "2", "-extfile", str(ext))
    (d / "users.txt").write_text("camera:s3cret\n")
    return d


def _session_file(path: Path, data: dict[str, Any]) -> str:
    path.write_text(yaml.safe_dump({"session": data}))
    return str(path)


def _tls_server(certs: Path, port: int, auth: bool = False) -> dict[str, Any]:
    s: dict[str, Any] = {"listen": [f"tls/localhost:{port}"],
                         "tls": {"root_ca": str(certs / "ca.pem"),
                                 "cert": str(certs / "server.pem"),
                                 "key": str(certs / "server.key"), "mtls": True}}
    if auth:
        s["auth"] = {"dictionary_file": str(certs / "users.txt")}
    return s


def _tls_client(certs: Path, port: int, leaf: str = "client", ca: str = "ca",
                password: str | None = None) -> dict[str, Any]:
    s: dict[str, Any] = {"connect": [f"tls/localhost:{port}"],
                         "tls": {"root_ca": str(certs / f"{ca}.pem"),
                                 "cert": str(certs / f"{leaf}.pem"),
                                 "key": str(certs / f"{leaf}.key"), "mtls": True}}
    if password is not None:
        s["auth"] = {"user": "camera", "password": password}
    return s


def test_tls_pair_connects_with_auth(folder: Path, certs: Path, procs: Procs,
                                     tmp_path: Path) -> None:
    port = free_port()
    with camera(key="test/tls", session=_tls_server(certs, port, auth=True)) as cam:
        sess = _session_file(tmp_path / "pub.yaml",
                             _tls_client(certs, port, password="s3cret"))
        procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key", "test/tls",
                        "--session", sess)
        cam.activate()
        f = cam.read(5.0)
        assert index_of(f.image) == (f.seq - 1) % N
        assert cam.stats()["peers"] == 1


@pytest.mark.parametrize("who", ["wrong_password", "untrusted_client_certificate"])
def test_wrong_credential_refused(folder: Path, certs: Path, procs: Procs, tmp_path: Path,
                                  who: str) -> None:
    port = free_port()
    client = (_tls_client(certs, port, password="guess") if who == "wrong_password"
              else _tls_client(certs, port, leaf="intruder", ca="ca", password="s3cret"))
    sess = _session_file(tmp_path / "pub.yaml", client)
    cam = camera(key="test/tls", session=_tls_server(certs, port, auth=True),
                 first_frame_timeout_s=3.0)
    try:
        pub = procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key",
                              "test/tls", "--session", sess)
        # the refusal must not be a publisher that had not started yet: its session is open
        # (it prints its banner then) and it keeps trying while the camera waits 3 s
        assert _banner(pub, 30.0), "the publisher never started"
        with pytest.raises(DeviceError, match=r"no peer connected.*TLS certificates or "
                                              r"credentials"):
            cam.configure()
        assert pub.poll() is None, "the publisher keeps running, unheard"
    finally:
        cam.close()
    # the same server with the right credential: connects (the refusal was the credential)
    good = _session_file(tmp_path / "good.yaml", _tls_client(certs, port, password="s3cret"))
    with camera(key="test/tls", session=_tls_server(certs, port, auth=True)) as cam:
        procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key", "test/tls",
                        "--session", good)
        cam.activate()
        assert index_of(cam.read(5.0).image) >= 0


def _banner(p: subprocess.Popen[bytes], timeout: float) -> bool:
    """Wait (bounded) for the publisher's ``camera-publish:`` line on stderr."""
    import select

    assert p.stderr is not None
    end = time.monotonic() + timeout
    buf = b""
    while time.monotonic() < end and p.poll() is None:
        ready, _, _ = select.select([p.stderr], [], [], 0.1)
        if ready:
            buf += os.read(p.stderr.fileno(), 4096)
            if b"camera-publish:" in buf:
                return True
    return False


def test_cli_command_publishes_and_stops(folder: Path, tmp_path: Path) -> None:
    """``dvs-hw camera-publish`` (the dvs_hw.commands entry point) ends after --count frames."""
    exe = Path(sys.executable).parent / "dvs-hw"
    if not exe.exists():
        pytest.skip("dvs-hw is not installed in this environment")
    port = free_port()
    r = subprocess.run([str(exe), "camera-publish", "--source", str(folder), "--count", "5",
                        "--rate", "100", "--encoding", "jpeg", "--connect",
                        f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "5 frames" in r.stderr
    r = subprocess.run([str(exe), "camera-publish", "--source", str(tmp_path / "missing")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "does not exist" in r.stderr


def test_hung_publisher_dropped_after_its_lease(folder: Path, procs: Procs) -> None:
    """SIGSTOP: no socket closes; the frame watchdog fires, then the publisher's lease expires
    and its liveliness token goes."""
    import signal

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with camera(key="test/hung", session={"listen": [ep]}, lost_after_s=0.3) as cam:
        p = procs.publisher("--source", str(folder), "--loop", "--rate", "50", "--key",
                            "test/hung", "--connect", ep, "--lease", "1.0")
        cam.activate()
        cam.read(5.0)
        assert wait_for(lambda: cam.publisher_alive is True, 5.0)
        p.send_signal(signal.SIGSTOP)
        try:
            assert wait_for(lambda: not cam.streaming, 3.0)
            assert wait_for(lambda: cam.publisher_alive is False, 6.0), cam.stats()
        finally:
            p.send_signal(signal.SIGCONT)

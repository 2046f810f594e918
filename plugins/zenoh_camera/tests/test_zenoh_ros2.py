"""ROS 2 sensor_msgs Image / CompressedImage in CDR: parsing, refusals, and a camera fed by a
ROS-style publisher in another process.

The CDR here is written field by field by :func:`cdr` (its own alignment bookkeeping, big- or
little-endian), independently of the reader under test.
"""

from __future__ import annotations

import itertools
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from dvs_hw_zenoh_camera import ZenohCamera, ZenohCameraConfig
from dvs_hw_zenoh_camera.ros2 import parse_compressed, parse_image
from dvs_hw_zenoh_camera.wire import Encoding, WireError

from dvs_hw.context import BuildContext


def cdr(fields: list[tuple[str, object]], big: bool = False) -> bytes:
    """Serialise (type, value) fields: 'i32', 'u32', 'u8', 'str', 'bytes'."""
    e = ">" if big else "<"
    out = bytearray(b"\x00\x00\x00\x00" if big else b"\x00\x01\x00\x00")

    def align(n: int) -> None:
        while (len(out) - 4) % n:
            out.append(0)

    for kind, v in fields:
        if kind in ("i32", "u32"):
            align(4)
            out += struct.pack(e + ("i" if kind == "i32" else "I"), v)
        elif kind == "u8":
            out += struct.pack("B", v)
        elif kind == "str":
            b = str(v).encode() + b"\x00"
            align(4)
            out += struct.pack(e + "I", len(b)) + b
        elif kind == "bytes":
            b = bytes(v)  # type: ignore[call-overload]
            align(4)
            out += struct.pack(e + "I", len(b)) + b
    return bytes(out)


def image_msg(img: np.ndarray, encoding: str, sec: int = 1700000000, nsec: int = 123456789,
              pad: int = 0, frame_id: str = "cam", big: bool = False) -> bytes:
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else img.shape[2]
    step = w * ch + pad
    rows = np.zeros((h, step), np.uint8)
    rows[:, :w * ch] = img.reshape(h, w * ch)
    return cdr([("i32", sec), ("u32", nsec), ("str", frame_id), ("u32", h), ("u32", w),
                ("str", encoding), ("u8", 0), ("u32", step), ("bytes", rows.tobytes())], big)


def compressed_msg(data: bytes, fmt: str, frame_id: str = "odd") -> bytes:
    return cdr([("i32", 5), ("u32", 7), ("str", frame_id), ("str", fmt), ("bytes", data)])


def scene() -> np.ndarray:
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (30, 41, 3), dtype=np.uint8)


@pytest.mark.parametrize("big", [False, True])
def test_image_encodings_and_padding(big: bool) -> None:
    bgr = scene()
    m = parse_image(image_msg(bgr, "bgr8", pad=3, big=big, frame_id="a"))
    assert (m.stamp_ns, m.frame_id, m.width, m.height) == (1700000000123456789, "a", 41, 30)
    assert m.encoding is Encoding.BGR8
    np.testing.assert_array_equal(m.image, bgr)
    rgb = parse_image(image_msg(bgr[..., ::-1].copy(), "rgb8", frame_id="ab", big=big))
    np.testing.assert_array_equal(rgb.image, bgr)
    bgra = np.dstack([bgr, np.full(bgr.shape[:2], 255, np.uint8)])
    np.testing.assert_array_equal(parse_image(image_msg(bgra, "bgra8", pad=1)).image, bgr)
    mono = parse_image(image_msg(bgr[..., 0].copy(), "mono8", pad=2, frame_id="xyz"))
    assert mono.encoding is Encoding.MONO8
    np.testing.assert_array_equal(mono.image, bgr[..., 0])
    assert mono.image is not None and mono.image.flags.writeable


def test_compressed_jpeg_and_png_sizes() -> None:
    _, jpg = cv2.imencode(".jpg", scene())
    m = parse_compressed(compressed_msg(jpg.tobytes(), "bgr8; jpeg compressed bgr8"))
    assert (m.encoding, m.width, m.height, m.stamp_ns) == (Encoding.JPEG, 41, 30, 5_000_000_007)
    assert m.image is None and m.data == jpg.tobytes()
    _, png = cv2.imencode(".png", scene())
    m = parse_compressed(compressed_msg(png.tobytes(), "png"))
    assert (m.encoding, m.width, m.height) == (Encoding.PNG, 41, 30)


def test_refusals() -> None:
    good = image_msg(scene(), "bgr8")
    with pytest.raises(WireError, match=r"truncated|runs past"):
        parse_image(good[:60])
    with pytest.raises(WireError, match="encapsulation"):
        parse_image(b"\x00\x02\x00\x00" + good[4:])
    with pytest.raises(WireError, match="no encapsulation"):
        parse_image(b"\x00")
    with pytest.raises(WireError, match="'16UC1' not supported"):
        parse_image(image_msg(scene()[..., :2].copy(), "16UC1"))
    bad_step = cdr([("i32", 0), ("u32", 0), ("str", ""), ("u32", 30), ("u32", 41),
                    ("str", "bgr8"), ("u8", 0), ("u32", 10), ("bytes", b"")])
    with pytest.raises(WireError, match="inconsistent"):
        parse_image(bad_step)
    short = cdr([("i32", 0), ("u32", 0), ("str", ""), ("u32", 30), ("u32", 41),
                 ("str", "bgr8"), ("u8", 0), ("u32", 123), ("bytes", b"\x00" * 100)])
    with pytest.raises(WireError, match="expected step"):
        parse_image(short)
    with pytest.raises(WireError, match="not supported"):
        parse_compressed(compressed_msg(b"abc", "tiff"))
    with pytest.raises(WireError, match="not a JPEG"):
        parse_compressed(compressed_msg(b"abcdefghijkl", "jpeg"))
    no_nul = bytearray(good)
    no_nul[4 + 8 + 4 + 3] = 1  # the frame_id's NUL ("cam\0")
    with pytest.raises(WireError, match="NUL"):
        parse_image(bytes(no_nul))


def test_config_needs_intrinsics_for_ros2() -> None:
    with pytest.raises(ValueError, match="needs `intrinsics:`"):
        ZenohCameraConfig(format="ros2_image")


CHILD = """
import struct, sys, time
import numpy as np
import zenoh
from dvs_hw_zenoh_camera.session import SessionConfig, open_session
ep, key = sys.argv[1], sys.argv[2]
def cdr(fields):
    out = bytearray(b"\\x00\\x01\\x00\\x00")
    for kind, v in fields:
        if kind != "u8":
            while (len(out) - 4) % 4:
                out.append(0)
        if kind == "u32":
            out += struct.pack("<I", v)
        elif kind == "i32":
            out += struct.pack("<i", v)
        elif kind == "u8":
            out += bytes([v])
        else:
            b = v.encode() + b"\\x00" if kind == "str" else v
            out += struct.pack("<I", len(b)) + b
    return bytes(out)
with open_session(SessionConfig(connect=[ep])) as s:
    pub = s.declare_publisher(key)
    for i in range(400):
        img = np.full((24, 32, 3), (i % 200, 0, 255), np.uint8)  # RGB: red counts, blue 255
        t = time.time_ns()
        pub.put(cdr([("i32", t // 10**9), ("u32", t % 10**9), ("str", "cam"), ("u32", 24),
                     ("u32", 32), ("str", "rgb8"), ("u8", 0), ("u32", 96),
                     ("bytes", img.tobytes())]))
        if i % 7 == 3:
            pub.put(b"\\x00\\x01\\x00\\x00garbage")
        time.sleep(0.02)
"""


def test_camera_reads_ros2_images_from_another_process(tmp_path: Path) -> None:
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    script = tmp_path / "ros_pub.py"
    script.write_text(textwrap.dedent(CHILD))
    cfg = ZenohCameraConfig(key="camera/image_raw", format="ros2_image",
                            session={"listen": [ep]},
                            intrinsics={"width": 32, "height": 24, "fx": 30, "fy": 30,
                                        "cx": 15.5, "cy": 11.5})
    p = subprocess.Popen([sys.executable, str(script), ep, "camera/image_raw"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        with ZenohCamera(cfg, BuildContext()) as cam:
            cam.activate()
            frames = [cam.read(20.0) for _ in range(8)]
            now = time.monotonic_ns()
            for f in frames:
                assert f.image.shape == (24, 32, 3)
                assert f.image[0, 0, 0] == 255 and f.image[0, 0, 1] == 0  # RGB -> BGR
                assert 0 < now - f.stamp_ns < 10e9  # ROS time -> this process's clock
            reds = [int(f.image[0, 0, 2]) for f in frames]
            # each read a newer message (the value counts messages modulo 200)
            assert all(1 <= (b - a) % 200 <= 100 for a, b in itertools.pairwise(reds))
            assert [f.seq for f in frames] == sorted({f.seq for f in frames})
            deadline = time.monotonic() + 10
            while cam.stats()["undecodable"] == 0 and time.monotonic() < deadline:
                cam.read(5.0)
            assert cam.stats()["undecodable"] >= 1
    finally:
        p.kill()
        p.wait(timeout=10)

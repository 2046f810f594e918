"""ROS 2 images on Zenoh: ``sensor_msgs/msg/Image`` and ``sensor_msgs/msg/CompressedImage`` in
CDR, as zenoh-bridge-ros2dds (key = the topic name) and rmw_zenoh (key
``<domain>/<topic>/<type>/<hash>``) carry them, so a ROS 2 camera driver can feed the loop.

The CDR layout is fixed for these two types, so a small reader does (no ROS installation, no
CDR library): a 4-byte encapsulation header (``00 01``: little-endian CDR, ``00 00``: big), then
the fields aligned to their size relative to the end of that header:

* ``std_msgs/Header``: ``int32 sec``, ``uint32 nanosec``, ``string frame_id``
  (``uint32`` length counting the terminating NUL, the bytes, the NUL);
* ``Image``: header, ``uint32 height``, ``uint32 width``, ``string encoding``,
  ``uint8 is_bigendian``, ``uint32 step``, ``sequence<uint8> data`` (``uint32`` length, bytes);
* ``CompressedImage``: header, ``string format`` (``jpeg``, ``png``, or e.g.
  ``bgr8; jpeg compressed bgr8``), ``sequence<uint8> data``.

ROS 2 has no sequence number: the subscriber numbers messages as they arrive (so no gap count),
the stamp is ``header.stamp`` (ROS time, taken as REALTIME), and the intrinsics come from the
camera's config (ROS sends them on a separate ``camera_info`` topic).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from dvs_hw.types import Image

from .wire import Encoding, WireError

# encoding -> (channels, conversion to BGR/mono or None)
_RAW: dict[str, tuple[int, int | None]] = {
    "bgr8": (3, None), "8UC3": (3, None), "mono8": (1, None), "8UC1": (1, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR), "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR), "8UC4": (4, cv2.COLOR_BGRA2BGR),
}


@dataclass(frozen=True)
class RosImage:
    """A parsed message: ``image`` for raw images, ``data`` + ``encoding`` for compressed."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    encoding: Encoding
    image: Image | None
    data: bytes


class _Reader:
    def __init__(self, buf: bytes) -> None:
        if len(buf) < 4:
            raise WireError(f"CDR message of {len(buf)} bytes: no encapsulation header")
        kind = buf[1]
        if buf[0] != 0 or kind not in (0, 1):
            raise WireError(f"unsupported CDR encapsulation {buf[:2].hex()} (expected 0000 or "
                            "0001: plain CDR)")
        self.e = "<" if kind == 1 else ">"
        self.buf = buf
        self.pos = 4

    def _take(self, fmt: str, size: int) -> int:
        self.pos += (-(self.pos - 4)) % size
        end = self.pos + size
        if end > len(self.buf):
            raise WireError(f"CDR message truncated at byte {self.pos} of {len(self.buf)}")
        (v,) = struct.unpack_from(self.e + fmt, self.buf, self.pos)
        self.pos = end
        return int(v)

    def u8(self) -> int:
        return self._take("B", 1)

    def i32(self) -> int:
        return self._take("i", 4)

    def u32(self) -> int:
        return self._take("I", 4)

    def raw(self) -> bytes:
        n = self.u32()
        if self.pos + n > len(self.buf):
            raise WireError(f"CDR sequence of {n} bytes runs past the end of the message")
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        b = self.raw()
        if not b or b[-1] != 0:
            raise WireError("CDR string without its terminating NUL")
        try:
            return b[:-1].decode()
        except UnicodeDecodeError:
            raise WireError("CDR string is not UTF-8") from None

    def header(self) -> tuple[int, str]:
        sec, nsec = self.i32(), self.u32()
        if nsec >= 1_000_000_000:
            raise WireError(f"header.stamp.nanosec {nsec} out of range")
        return sec * 1_000_000_000 + nsec, self.string()


def parse_image(buf: bytes) -> RosImage:
    """``sensor_msgs/msg/Image`` (8-bit encodings) to a BGR8 or MONO8 image."""
    r = _Reader(buf)
    stamp, frame_id = r.header()
    h, w = r.u32(), r.u32()
    enc = r.string()
    r.u8()  # is_bigendian: irrelevant for 8-bit channels
    step = r.u32()
    data = r.raw()
    if enc not in _RAW:
        raise WireError(f"Image encoding {enc!r} not supported (8-bit: {', '.join(_RAW)})")
    ch, conv = _RAW[enc]
    if not (0 < w <= 16384 and 0 < h <= 16384) or step < w * ch:
        raise WireError(f"Image {w}x{h} with step {step} is inconsistent ({enc})")
    if len(data) < step * h:
        raise WireError(f"Image data is {len(data)} bytes, expected step*height = {step * h}")
    rows = np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)[:, :w * ch]
    view = rows.reshape((h, w, ch)) if ch > 1 else rows
    img: Image = cv2.cvtColor(view, conv) if conv is not None else view.copy()
    return RosImage(stamp, frame_id, w, h, Encoding.BGR8 if img.ndim == 3 else Encoding.MONO8,
                    img, b"")


def parse_compressed(buf: bytes) -> RosImage:
    """``sensor_msgs/msg/CompressedImage``: the data stays compressed until it is read; the
    size is read from the JPEG/PNG header."""
    r = _Reader(buf)
    stamp, frame_id = r.header()
    fmt = r.string().lower()
    data = r.raw()
    if "jpeg" in fmt or "jpg" in fmt:
        enc = Encoding.JPEG
    elif "png" in fmt:
        enc = Encoding.PNG
    else:
        raise WireError(f"CompressedImage format {fmt!r} not supported (jpeg, png)")
    w, h = _compressed_size(data, enc)
    return RosImage(stamp, frame_id, w, h, enc, None, data)


def _compressed_size(data: bytes, enc: Encoding) -> tuple[int, int]:
    if enc is Encoding.PNG:
        if data[:8] != b"\x89PNG\r\n\x1a\n" or len(data) < 24:
            raise WireError("CompressedImage data is not a PNG")
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] != b"\xff\xd8":
        raise WireError("CompressedImage data is not a JPEG")
    i = 2
    while i + 9 < len(data):  # walk the segments to the start-of-frame marker
        if data[i] != 0xFF:
            raise WireError("CompressedImage JPEG: bad segment marker")
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                      0xCF):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return int(w), int(h)
        i += 2 + length
    raise WireError("CompressedImage JPEG: no frame header found")

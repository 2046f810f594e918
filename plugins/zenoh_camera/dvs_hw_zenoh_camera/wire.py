"""Wire format of one camera frame on Zenoh: payload = image bytes, attachment = a fixed header.

Keeping the image alone in the payload lets Zenoh move it without a copy into a bigger buffer
(and through shared memory between local processes); the header is small and fixed-size, so a
subscriber can read the sequence number and stamp without touching the image.

Attachment, 72 bytes, little-endian (``struct`` format ``<4sBBBBQqQIIdddd``):

=========  ======  ==========================================================================
field      type    meaning
=========  ======  ==========================================================================
magic      4s      ``b"DVSF"``
version    u8      1
encoding   u8      0 BGR8 (raw HxWx3), 1 MONO8 (raw HxW), 2 JPEG, 3 PNG
clock      u8      clock of ``stamp_ns``: 0 REALTIME (ns since the Unix epoch, comparable across
                   NTP/PTP-synchronised machines), 1 MONOTONIC (CLOCK_MONOTONIC of the
                   publisher's host), 2 EXTERNAL (already on the consumer's clock, e.g. a
                   simulator's time in a lockstep run)
flags      u8      bit 0: intrinsics present (else fx..cy are 0 and the consumer's config gives
                   them)
seq        u64     frame counter of this source, +1 per captured frame: a gap is a drop
stamp_ns   i64     capture time (ns) on ``clock``
source_id  u64     random per publisher start: a change means a new source (seq restarts)
width      u32     image width (px)
height     u32     image height (px)
fx fy      f64     focal lengths (px)
cx cy      f64     principal point (px), OpenCV convention
=========  ======  ==========================================================================

Raw payloads are exactly ``width*height*channels`` bytes, row-major, no padding. Anything that
does not match raises :class:`WireError`, which the subscriber counts as undecodable and skips.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import cv2
import numpy as np

from dvs_hw.types import Image, Intrinsics

MAGIC = b"DVSF"
VERSION = 1
HEADER = struct.Struct("<4sBBBBQqQIIdddd")
FLAG_INTRINSICS = 1
MAX_SIDE = 16384


class WireError(ValueError):
    """A payload or attachment that is not a valid frame of this format."""


class Encoding(enum.IntEnum):
    BGR8 = 0
    MONO8 = 1
    JPEG = 2
    PNG = 3

    @classmethod
    def parse(cls, name: str) -> Encoding:
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"unknown encoding {name!r}; use one of "
                             f"{', '.join(e.name.lower() for e in cls)}") from None

    @property
    def mime(self) -> str:
        return {Encoding.JPEG: "image/jpeg", Encoding.PNG: "image/png"}.get(
            self, "application/octet-stream")


class StampClock(enum.IntEnum):
    REALTIME = 0
    MONOTONIC = 1
    EXTERNAL = 2


@dataclass(frozen=True)
class FrameHeader:
    encoding: Encoding
    clock: StampClock
    seq: int
    stamp_ns: int
    source_id: int
    width: int
    height: int
    intrinsics: Intrinsics | None

    def pack(self) -> bytes:
        i = self.intrinsics
        fx, fy, cx, cy = (i.fx, i.fy, i.cx, i.cy) if i is not None else (0.0, 0.0, 0.0, 0.0)
        return HEADER.pack(MAGIC, VERSION, int(self.encoding), int(self.clock),
                           FLAG_INTRINSICS if i is not None else 0, self.seq, self.stamp_ns,
                           self.source_id, self.width, self.height, fx, fy, cx, cy)


def decode_header(attachment: bytes | None) -> FrameHeader:
    """Parse and check the attachment; :class:`WireError` says what is wrong."""
    if attachment is None:
        raise WireError("no attachment (not a dvs-hw frame: expected a 72-byte header)")
    if len(attachment) != HEADER.size:
        raise WireError(f"attachment is {len(attachment)} bytes, expected {HEADER.size}")
    (magic, version, enc, clock, flags, seq, stamp, source_id, w, h,
     fx, fy, cx, cy) = HEADER.unpack(attachment)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise WireError(f"wire version {version} not supported (this reader speaks {VERSION})")
    try:
        encoding, stamp_clock = Encoding(enc), StampClock(clock)
    except ValueError as e:
        raise WireError(str(e)) from None
    if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
        raise WireError(f"implausible image size {w}x{h}")
    intr = None
    if flags & FLAG_INTRINSICS:
        try:
            intr = Intrinsics(w, h, fx, fy, cx, cy)
        except ValueError as e:
            raise WireError(f"bad intrinsics: {e}") from None
    return FrameHeader(encoding, stamp_clock, seq, stamp, source_id, w, h, intr)


def decode_image(header: FrameHeader, payload: bytes) -> Image:
    """The image of a frame whose header is already checked."""
    w, h = header.width, header.height
    if header.encoding in (Encoding.BGR8, Encoding.MONO8):
        ch = 3 if header.encoding is Encoding.BGR8 else 1
        if len(payload) != w * h * ch:
            raise WireError(f"raw {header.encoding.name} payload is {len(payload)} bytes, "
                            f"expected {w}x{h}x{ch} = {w * h * ch}")
        arr = np.frombuffer(payload, np.uint8).copy()  # writable, like a captured frame's
        return arr.reshape((h, w, 3) if ch == 3 else (h, w))
    img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise WireError(f"{header.encoding.name} payload ({len(payload)} bytes) does not decode")
    if img.shape[:2] != (h, w) or img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise WireError(f"decoded {header.encoding.name} image is {img.shape} {img.dtype}, "
                        f"header says {w}x{h} uint8")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


def decode_frame(payload: bytes, attachment: bytes | None
                 ) -> tuple[FrameHeader, Image]:
    header = decode_header(attachment)
    return header, decode_image(header, payload)


def encode_image(image: Image, encoding: Encoding, jpeg_quality: int = 80
                 ) -> bytes:
    """Image bytes for the payload; raw encodings convert colour/grey as the encoding says."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"expected an HxW or HxWx3 uint8 image, got {image.shape} {image.dtype}")
    if encoding is Encoding.BGR8:
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        return np.ascontiguousarray(image).tobytes()
    if encoding is Encoding.MONO8:
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        return np.ascontiguousarray(image).tobytes()
    ext, params = ((".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
                   if encoding is Encoding.JPEG else (".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]))
    ok, buf = cv2.imencode(ext, image, params)
    if not ok:
        raise ValueError(f"{encoding.name} encoding failed for an image of shape {image.shape}")
    return buf.tobytes()


def encode_frame(image: Image, *, stamp_ns: int, seq: int,
                 intrinsics: Intrinsics | None, encoding: Encoding, source_id: int,
                 clock: StampClock = StampClock.REALTIME, jpeg_quality: int = 80
                 ) -> tuple[bytes, bytes]:
    """(payload, attachment) for one frame."""
    h, w = image.shape[:2]
    if intrinsics is not None and (intrinsics.width, intrinsics.height) != (w, h):
        raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, image is "
                         f"{w}x{h}")
    header = FrameHeader(encoding, clock, seq, stamp_ns, source_id & 0xFFFF_FFFF_FFFF_FFFF, w, h,
                         intrinsics)
    return encode_image(image, encoding, jpeg_quality), header.pack()

"""Wire format round trips and refusals; session config to Zenoh keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zenoh
from dvs_hw_zenoh_camera.session import SessionConfig
from dvs_hw_zenoh_camera.wire import (
    HEADER,
    Encoding,
    FrameHeader,
    StampClock,
    WireError,
    decode_frame,
    decode_header,
    encode_frame,
)

from dvs_hw.types import Intrinsics

INTR = Intrinsics(64, 48, 50.0, 51.0, 31.5, 23.5)


def image(ch: int = 3) -> np.ndarray:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    img[:, :32] = (10, 200, 30)
    return img if ch == 3 else img[..., 1].copy()


def enc(img: np.ndarray, e: Encoding, **kw) -> tuple[bytes, bytes]:
    args = {"stamp_ns": 123_456_789_012, "seq": 7, "intrinsics": INTR, "encoding": e,
            "source_id": 0xDEADBEEF12345678}
    args.update(kw)
    return encode_frame(img, **args)


@pytest.mark.parametrize("e", [Encoding.BGR8, Encoding.PNG])
def test_lossless_round_trip(e: Encoding) -> None:
    img = image()
    payload, att = enc(img, e)
    assert len(att) == HEADER.size == 72
    h, out = decode_frame(payload, att)
    assert (h.seq, h.stamp_ns, h.source_id, h.encoding) == (7, 123_456_789_012,
                                                              0xDEADBEEF12345678, e)
    assert (h.width, h.height) == (64, 48) and h.intrinsics == INTR
    assert h.clock is StampClock.REALTIME
    np.testing.assert_array_equal(out, img)


def test_mono_and_jpeg() -> None:
    payload, att = enc(image(1), Encoding.MONO8, clock=StampClock.EXTERNAL, intrinsics=None)
    h, out = decode_frame(payload, att)
    assert out.shape == (48, 64) and h.intrinsics is None and h.clock is StampClock.EXTERNAL
    np.testing.assert_array_equal(out, image(1))
    # a colour image sent as MONO8 is converted, not reinterpreted
    _, out = decode_frame(*enc(image(), Encoding.MONO8))
    assert out.shape == (48, 64)
    payload, att = enc(image(), Encoding.JPEG, jpeg_quality=95)
    assert len(payload) < image().nbytes
    _, out = decode_frame(payload, att)
    assert out.shape == (48, 64, 3)
    assert np.abs(out[:, :30].astype(int) - (10, 200, 30)).mean() < 4


def test_refusals_say_what_is_wrong() -> None:
    payload, att = enc(image(), Encoding.BGR8)
    with pytest.raises(WireError, match="no attachment"):
        decode_header(None)
    with pytest.raises(WireError, match="71 bytes, expected 72"):
        decode_header(att[:-1])
    with pytest.raises(WireError, match="bad magic"):
        decode_header(b"XXXX" + att[4:])
    with pytest.raises(WireError, match="version 9"):
        decode_header(att[:4] + bytes([9]) + att[5:])
    with pytest.raises(WireError, match="not a valid Encoding"):
        decode_header(att[:5] + bytes([42]) + att[6:])
    with pytest.raises(WireError, match="expected 64x48x3"):
        decode_frame(payload[:-10], att)
    bad_size = FrameHeader(Encoding.BGR8, StampClock.REALTIME, 1, 0, 1, 0, 48, None)
    with pytest.raises(WireError, match="implausible image size"):
        decode_header(bad_size.pack())
    _, jatt = enc(image(), Encoding.JPEG)
    with pytest.raises(WireError, match="does not decode"):
        decode_frame(b"\xff\xd8garbage" * 20, jatt)
    small_jpeg, _ = enc(image()[:24, :32].copy(), Encoding.JPEG, intrinsics=None)
    with pytest.raises(WireError, match="header says 64x48"):
        decode_frame(small_jpeg, jatt)
    bad_intr = bytearray(att)
    bad_intr[40:48] = np.float64(-1.0).tobytes()  # fx
    with pytest.raises(WireError, match="bad intrinsics"):
        decode_header(bytes(bad_intr))
    with pytest.raises(ValueError, match="intrinsics are for 64x48"):
        enc(image()[:10], Encoding.BGR8)
    with pytest.raises(ValueError, match="unknown encoding"):
        Encoding.parse("h264")


def test_session_entries_and_validation(tmp_path: Path) -> None:
    s = SessionConfig(listen=["tcp/127.0.0.1:7447"])
    e = s.entries()
    assert e["mode"] == "peer" and e["scouting/multicast/enabled"] is False
    assert e["listen/endpoints"] == ["tcp/127.0.0.1:7447"] and e["connect/endpoints"] == []
    assert isinstance(s.to_zenoh(), zenoh.Config)
    with pytest.raises(ValueError, match="must start with"):
        SessionConfig(listen=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="need a `tls:` section"):
        SessionConfig(connect=["tls/localhost:7447"])
    with pytest.raises(ValueError, match=r"needs tls\.cert"):
        SessionConfig(listen=["tls/localhost:7447"], tls={"root_ca": "ca.pem"})
    with pytest.raises(ValueError, match="could never reach"):
        SessionConfig()
    with pytest.raises(ValueError, match="both user and password"):
        SessionConfig(listen=["tcp/127.0.0.1:1"], auth={"user": "a"})
    t = SessionConfig(connect=["tls/localhost:7447"], lease_s=2.5,
                      tls={"root_ca": "ca.pem", "cert": "c.pem", "key": "c.key", "mtls": True},
                      auth={"user": "cam", "password": "pw"})
    e = t.entries(lambda p: tmp_path / p)
    assert e["transport/link/tx/lease"] == 2500
    assert e["transport/link/tls"]["root_ca_certificate"] == str(tmp_path / "ca.pem")
    assert e["transport/link/tls"]["enable_mtls"] is True
    assert e["transport/auth/usrpwd"] == {"user": "cam", "password": "pw"}
    with pytest.raises(FileNotFoundError, match=r"tls.root_ca: .*ca.pem does not exist"):
        t.to_zenoh(lambda p: tmp_path / p)

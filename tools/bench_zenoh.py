"""Zenoh camera benchmark: frames/s and capture-to-loop latency, two processes on loopback.

For each size (320x240, 640x480), encoding (raw BGR8, JPEG q80) and transport (shared memory,
the default between local processes; plain TCP with shared memory off), a child process
publishes frames with ``FramePublisher`` (stamped just before encoding) and this process reads
them through the ``zenoh`` camera plugin, like the loop does:

* throughput: the child publishes flat out for ``--seconds``; frames/s is the number of distinct
  frames the reader got per second (the ring keeps only the newest, so this is what a loop that
  does nothing else would see), beside the rate the child managed to send;
* latency: the child publishes at 30 Hz; latency is the reader's clock when ``read()`` returned
  the decoded frame minus the frame's capture stamp (encode + transport + decode), without
  the first frames (set-up).

For scale, ``sock`` is the same raw frame over a plain loopback TCP socket between two
processes (one ``sendall``, ``recv_into`` a buffer, at 30 Hz): what Zenoh's TCP link adds on top of
it is its fragmentation of a frame into 64 KiB batches and their reassembly.

Prints a table and one JSON line ``{"bench": "zenoh", ...}``. Targets (DESIGN.md section 8):
640x480 raw >= 300 frames/s; latency median < 2 ms raw, < 4 ms JPEG at 30 Hz.
Usage: ``.venv/bin/python tools/bench_zenoh.py [--seconds 2] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

import numpy as np

WARMUP = 5  # frames left out of the latency statistics (connection and buffer-pool set-up)


def _image(w: int, h: int) -> np.ndarray:
    """A textured scene (JPEG sizes like a real image's): the planar target over its wall."""
    import cv2

    from dvs_hw.planar.textures import background_texture, default_target

    img = cv2.resize(background_texture(0), (w, h))
    t = cv2.resize(default_target(), (h // 2, h // 2))
    img[h // 4:h // 4 + t.shape[0], w // 2 - t.shape[1] // 2:w // 2 - t.shape[1] // 2
        + t.shape[1]] = t
    return img


def child(args: argparse.Namespace) -> int:
    from dvs_hw_zenoh_camera.publisher import FramePublisher
    from dvs_hw_zenoh_camera.session import SessionConfig
    from dvs_hw_zenoh_camera.wire import Encoding

    from dvs_hw.types import Intrinsics

    img = _image(args.width, args.height)
    intr = Intrinsics.from_fov(args.width, args.height, 60.0)
    sess = SessionConfig(connect=[args.endpoint], shared_memory=args.shm)
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    with FramePublisher(sess, args.key, Encoding.parse(args.encoding), 80) as pub:
        end = time.monotonic() + 10
        while pub.peers() == 0 and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.5)  # routes declared on both sides
        t0 = time.monotonic()
        deadline = t0
        n = 0
        while time.monotonic() - t0 < args.seconds:
            pub.publish(img, time.time_ns(), intr)
            n += 1
            if period:
                deadline += period
                time.sleep(max(0.0, deadline - time.monotonic()))
        dt = time.monotonic() - t0
    print(json.dumps({"sent": n, "send_fps": n / dt}), flush=True)
    return 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure(w: int, h: int, encoding: str, shm: bool, rate: float, seconds: float
            ) -> dict[str, float]:
    from dvs_hw_zenoh_camera import ZenohCamera, ZenohCameraConfig

    from dvs_hw.context import BuildContext

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    key = f"bench/{w}x{h}/{encoding}"
    cfg = ZenohCameraConfig(key=key, session={"listen": [ep], "shared_memory": shm},
                            first_frame_timeout_s=20.0)
    cam = ZenohCamera(cfg, BuildContext())
    p = subprocess.Popen([sys.executable, __file__, "--child", "--endpoint", ep, "--key", key,
                          "--width", str(w), "--height", str(h), "--encoding", encoding,
                          "--rate", str(rate), "--seconds", str(seconds)]
                         + ([] if shm else ["--no-shm"]), stdout=subprocess.PIPE, text=True)
    lat: list[float] = []
    got = 0
    try:
        cam.activate()
        clock = cam.context.clock
        t_first = t_last = time.monotonic()
        end = time.monotonic() + seconds + 15
        while time.monotonic() < end:
            try:
                f = cam.read(1.0)
            except TimeoutError:
                if p.poll() is not None:
                    break
                continue
            lat.append((clock.now_ns() - f.stamp_ns) * 1e-6)
            got += 1
            t_last = time.monotonic()
            if got == 1:
                t_first = t_last
        out, _ = p.communicate(timeout=30)
        sent = json.loads(out.strip().splitlines()[-1])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        stats = cam.stats()
        cam.close()
    span = max(t_last - t_first, 1e-9)
    a = np.asarray(lat[WARMUP:] or [np.nan])
    return {"fps": (got - 1) / span if got > 1 else 0.0, "send_fps": sent["send_fps"],
            "received": got, "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "dropped": stats["dropped"], "superseded": stats["superseded"]}


def tcp_floor(w: int, h: int, frames: int = 60, rate: float = 30.0) -> dict[str, float]:
    """Latency of one raw frame over a plain loopback TCP socket, sender in a child process."""
    import multiprocessing as mp
    import struct

    n = w * h * 3
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = int(srv.getsockname()[1])
    sender = mp.get_context("spawn").Process(target=_tcp_sender, args=(port, n, frames, rate))
    sender.start()
    lat: list[float] = []
    try:
        srv.settimeout(30.0)
        conn, _ = srv.accept()
        conn.settimeout(5.0)
        buf = bytearray(n + 8)
        view = memoryview(buf)
        for _ in range(frames):
            got = 0
            while got < len(buf):
                k = conn.recv_into(view[got:])
                if k == 0:
                    break
                got += k
            if got < len(buf):
                break
            lat.append((time.time_ns() - struct.unpack("<q", buf[:8])[0]) * 1e-6)
        conn.close()
    finally:
        srv.close()
        sender.join(timeout=10)
        if sender.is_alive():
            sender.kill()
    a = np.asarray(lat[WARMUP:] or [np.nan])
    return {"p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "received": len(lat)}


def _tcp_sender(port: int, n: int, frames: int, rate: float) -> None:
    import struct

    img = np.random.default_rng(0).integers(0, 256, n, np.uint8).tobytes()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as c:
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        deadline = time.monotonic()
        for _ in range(frames):
            c.sendall(struct.pack("<q", time.time_ns()) + img)
            deadline += 1.0 / rate
            time.sleep(max(0.0, deadline - time.monotonic()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per measurement")
    ap.add_argument("--quick", action="store_true", help="640x480 with shared memory only")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--key", help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=640, help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=480, help=argparse.SUPPRESS)
    ap.add_argument("--encoding", default="bgr8", help=argparse.SUPPRESS)
    ap.add_argument("--rate", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--no-shm", dest="shm", action="store_false", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    sizes = [(640, 480)] if args.quick else [(320, 240), (640, 480)]
    transports = [True] if args.quick else [True, False]
    rows = []
    print(f"{'size':>8} {'enc':>5} {'link':>4} | {'frames/s':>8} {'sent/s':>8} | "
          f"{'p50 ms':>7} {'p99 ms':>7} (30 Hz)")
    for w, h in sizes:
        for enc in ("bgr8", "jpeg"):
            for shm in transports:
                thr = measure(w, h, enc, shm, 0.0, args.seconds)
                lat = measure(w, h, enc, shm, 30.0, max(args.seconds, 3.0))
                row = {"size": f"{w}x{h}", "encoding": enc, "link": "shm" if shm else "tcp",
                       "fps": round(thr["fps"], 1), "send_fps": round(thr["send_fps"], 1),
                       "latency_p50_ms": round(lat["p50_ms"], 3),
                       "latency_p99_ms": round(lat["p99_ms"], 3),
                       "latency_frames": lat["received"]}
                rows.append(row)
                print(f"{row['size']:>8} {enc:>5} {row['link']:>4} | {row['fps']:>8.1f} "
                      f"{row['send_fps']:>8.1f} | {row['latency_p50_ms']:>7.3f} "
                      f"{row['latency_p99_ms']:>7.3f}", flush=True)
        floor = tcp_floor(w, h)
        row = {"size": f"{w}x{h}", "encoding": "bgr8", "link": "socket",
               "latency_p50_ms": round(floor["p50_ms"], 3),
               "latency_p99_ms": round(floor["p99_ms"], 3), "latency_frames": floor["received"]}
        rows.append(row)
        print(f"{row['size']:>8}  bgr8 sock | {'-':>8} {'-':>8} | {row['latency_p50_ms']:>7.3f} "
              f"{row['latency_p99_ms']:>7.3f}   (plain TCP socket, no Zenoh)", flush=True)
    print(json.dumps({"bench": "zenoh", "seconds": args.seconds, "results": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The run record: an MCAP file of JSON messages with JSON schemas (Foxglove opens it).

Channels: ``/tick``, ``/track``, ``/command/raw`` (before safety), ``/command/safe`` (sent),
``/joint_state``, ``/truth``, ``/event``, ``/stats`` and optional ``/frame`` (JPEG,
``foxglove.CompressedImage``).

Messages are queued by the loop (an append) and encoded in the loop's idle time before each
deadline (:meth:`Recorder.pump`), in the loop's own thread: a writer thread would hold the GIL
when the loop wants to wake up, which shows as period jitter of up to the interpreter's switch
interval. Only the file writes run on a thread (:class:`_BackgroundFile`): a write can block in
the kernel (page-cache writeback: 30 ms stalls seen here), and it releases the GIL while it
does. :meth:`Recorder.close` drains the queue and writes the MCAP summary; the loop calls it
on every exit path (Ctrl-C, SIGTERM, plugin exception). Chunks are small, so even a killed
process leaves most of the run readable.
"""

from __future__ import annotations

import base64
import json
import queue
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, cast

from mcap.writer import CompressionType, Writer

_NUM = {"type": ["number", "null"]}
_SCHEMAS: dict[str, dict[str, Any]] = {
    "/tick": {"seq": {"type": "integer"}, "t": {"type": "number"},
              "period_s": _NUM, "missed": {"type": "integer"},
              "stage_ms": {"type": "object"}, "latency_ms": _NUM},
    "/track": {"ok": {"type": "boolean"}, "x_c": _NUM, "y_c": _NUM, "alpha_raw": _NUM,
               "alpha_rectified": _NUM, "quality": _NUM, "time_ms": _NUM,
               "reason": {"type": "string"}},
    "/command/raw": {"omega_1": _NUM, "omega_2": _NUM, "gain": _NUM, "alpha": _NUM,
                     "pan": _NUM, "tilt": _NUM, "hold": {"type": "boolean"}},
    "/command/safe": {"pan": _NUM, "tilt": _NUM, "active": {"type": "array"}},
    "/joint_state": {"pan": _NUM, "tilt": _NUM, "pan_rate": _NUM, "tilt_rate": _NUM},
    "/truth": {"centroid": {"type": "array"}, "depth": _NUM, "alpha": _NUM,
               "alpha_raw": _NUM, "visible": {"type": "boolean"}, "corners": {"type": "array"},
               "target_pose_cam": {"type": "array", "description": "4x4, target in the camera "
                                   "frame (OpenCV axes, m)"},
               "H": {"type": "array", "description": "3x3, template to image"}},
    "/event": {"kind": {"type": "string"}, "stamp_ns": {"type": "integer"},
               "message": {"type": "string"}, "data": {"type": "object"}},
    "/stats": {"final": {"type": "boolean"}},
}
_FRAME_SCHEMA = {
    "title": "foxglove.CompressedImage", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


class _BackgroundFile:
    """Write-only file whose ``write`` calls are carried out by a thread: the caller only
    queues bytes; the position is tracked here so ``tell`` never waits."""

    def __init__(self, path: Path) -> None:
        self._f = path.open("wb")
        self._pos = 0
        self._q: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dvs-hw-record-io", daemon=True)
        self._thread.start()

    def write(self, data: bytes | bytearray | memoryview) -> int:
        b = bytes(data)
        self._q.put(b)
        self._pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Queued writes reach the file in order; close() waits for all of them."""

    def _run(self) -> None:
        while (b := self._q.get()) is not None:
            try:
                self._f.write(b)
            except Exception as e:  # disk full, I/O error: reported at close
                self.error = e

    def close(self) -> None:
        self._q.put(None)
        self._thread.join()
        self._f.close()


class Recorder:
    """Writes messages to ``path``; queued by :meth:`write`, encoded by :meth:`pump`.

    ``max_pending``: past this many queued messages, :meth:`write` encodes at once (a loop
    with no idle time must not grow the queue without bound)."""

    def __init__(self, path: str | Path, t0_ns: int = 0, max_pending: int = 20000) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = _BackgroundFile(self.path)
        self._w = Writer(cast(IO[bytes], self._f), chunk_size=64 * 1024,
                         compression=CompressionType.ZSTD)
        self._w.start(profile="", library="dvs-hw")
        self._channels: dict[str, int] = {}
        self._q: deque[tuple[str, int, dict[str, Any]]] = deque()
        self._epoch_offset = time.time_ns() - t0_ns
        self.max_pending = max_pending
        self.count = 0
        self.dropped = 0
        self.error: BaseException | None = None
        self._closed = False
        self._lock = threading.Lock()  # plugins may emit events from their own threads

    @property
    def pending(self) -> int:
        return len(self._q)

    def write(self, topic: str, stamp_ns: int, msg: dict[str, Any]) -> None:
        if self._closed:
            return
        self._q.append((topic, stamp_ns, msg))
        if len(self._q) > self.max_pending:
            self.pump(None, limit=len(self._q) - self.max_pending // 2)

    def pump(self, until: float | None = None, limit: int | None = None) -> int:
        """Encode queued messages until ``time.perf_counter()`` reaches ``until`` (None: no
        time limit), at most ``limit`` of them; returns how many were written."""
        n = 0
        q = self._q
        with self._lock:
            while q and (limit is None or n < limit):
                if until is not None and time.perf_counter() >= until:
                    break
                self._encode(*q.popleft())
                n += 1
        return n

    def write_frame(self, stamp_ns: int, jpeg: bytes) -> None:
        sec, nsec = divmod(stamp_ns + self._epoch_offset, 1_000_000_000)
        self.write("/frame", stamp_ns, {"timestamp": {"sec": sec, "nsec": nsec},
                                        "frame_id": "camera", "format": "jpeg",
                                        "data": base64.b64encode(jpeg).decode()})

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            if topic == "/frame":
                schema = _FRAME_SCHEMA
                name = "foxglove.CompressedImage"
            else:
                props = _SCHEMAS.get(topic, {})
                name = "dvs_hw." + topic.strip("/").replace("/", "_")
                schema = {"title": name, "type": "object", "properties": props}
            sid = self._w.register_schema(name=name, encoding="jsonschema",
                                          data=json.dumps(schema).encode())
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _encode(self, topic: str, stamp_ns: int, msg: dict[str, Any]) -> None:
        try:
            t = stamp_ns + self._epoch_offset
            self._w.add_message(self._channel(topic), log_time=t, publish_time=t,
                                data=json.dumps(msg, default=_json_default).encode())
            self.count += 1
        except Exception as e:  # one bad message must not lose the record; counted, reported
            self.error = e
            self.dropped += 1

    def close(self) -> None:
        """Drain, write the MCAP summary and footer, close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self.pump(None)
            self._w.finish()
        finally:
            self._f.close()
        if self._f.error is not None:
            raise OSError(f"record {self.path}: write failed: {self._f.error}") from self._f.error

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_record(path: str | Path) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """Yield (topic, log_time_ns, message) from a record, in file order."""
    from mcap.reader import make_reader

    with Path(path).open("rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            yield channel.topic, message.log_time, json.loads(message.data)

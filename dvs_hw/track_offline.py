"""``dvs-hw track``: run a tracker over a folder of images or a video and write one CSV row a
frame, so users can evaluate trackers on their own footage.

The first frame is the template view: the four corners given (TL, TR, BR, BL, pixels) mark the
target in it. Without ``--intrinsics`` the camera is assumed to have a 60 deg horizontal field
of view and the principal point at the image centre (the rectified ratio needs intrinsics; the
raw one does not).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from . import registry
from .interfaces import Tracker
from .types import Frame, Intrinsics, TemplateView

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
COLUMNS = ["frame", "ok", "x0", "y0", "x1", "y1", "x2", "y2", "x3", "y3", "alpha_raw",
           "alpha_rectified", "quality", "ms"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("track", help="run a tracker over images or a video, write CSV")
    p.add_argument("--tracker", required=True, help="tracker plugin name (dvs-hw plugins)")
    p.add_argument("--frames", required=True, help="a folder of images (sorted by name) or a "
                   "video file")
    p.add_argument("--init-corners", required=True,
                   help="x0,y0,x1,y1,x2,y2,x3,y3: the target in the first frame (TL,TR,BR,BL)")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy (px)")
    p.add_argument("--z0", type=float, default=1.0, help="template distance (m, nominal)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="tracker config key (YAML value), repeatable")
    p.add_argument("--out", default=None, help="CSV file (default: stdout)")
    p.set_defaults(func=run_track)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"dvs-hw track: {what} must be {n} comma-separated numbers, "
                         f"got {text!r}") from None
    if len(v) != n:
        raise SystemExit(f"dvs-hw track: {what} needs {n} numbers, got {len(v)}")
    return v


def read_frames(source: str) -> Iterator[NDArray[Any]]:
    """Images of a folder in name order, or the frames of a video."""
    path = Path(source)
    if path.is_dir():
        files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXT)
        if not files:
            raise SystemExit(f"dvs-hw track: no images ({', '.join(sorted(IMAGE_EXT))}) in "
                             f"{path}")
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise SystemExit(f"dvs-hw track: cannot read image {f}")
            yield img
        return
    if not path.exists():
        raise SystemExit(f"dvs-hw track: {path} does not exist")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SystemExit(f"dvs-hw track: cannot open video {path}")
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield img
    finally:
        cap.release()


def _tracker(name: str, sets: list[str]) -> Tracker:
    import yaml

    cls = registry.load("tracker", name)
    values: dict[str, Any] = {"plugin": name}
    for s in sets:
        if "=" not in s:
            raise SystemExit(f"dvs-hw track: --set wants KEY=VALUE, got {s!r}")
        k, v = s.split("=", 1)
        values[k.strip()] = yaml.safe_load(v)
    cfg = cls.Config.model_validate(values)
    t = registry.build("tracker", name, cfg, None)
    assert isinstance(t, Tracker)
    return t


def track_frames(tracker: Tracker, frames: Iterator[NDArray[Any]], corners: NDArray[Any],
                 intrinsics: list[float] | None, z0: float) -> Iterator[list[Any]]:
    """One CSV row (see ``COLUMNS``) per frame; the first frame is the template."""
    first = next(frames, None)
    if first is None:
        raise SystemExit("dvs-hw track: no frames")
    h, w = first.shape[:2]
    if intrinsics is None:
        intr = Intrinsics.from_fov(w, h, 60.0)
    else:
        fx, fy, cx, cy = intrinsics
        intr = Intrinsics(w, h, fx, fy, cx, cy)
    try:
        tracker.initialize(TemplateView(first, corners, intr, z0))
    except (ValueError, RuntimeError, cv2.error) as e:
        raise SystemExit(f"dvs-hw track: tracker {tracker.name!r} cannot start on the first "
                         f"frame with corners {corners.ravel().tolist()}: {e}") from e
    tracker.activate()
    try:
        yield _row(0, tracker.update(Frame(first, 0, 0, intr)))
        for i, img in enumerate(frames, start=1):
            yield _row(i, tracker.update(Frame(img, i, i, intr)))
    finally:
        tracker.close()


def _row(i: int, tr: Any) -> list[Any]:
    c = tr.corners.ravel().tolist() if tr.ok and tr.corners is not None else [""] * 8
    fmt = [f"{x:.3f}" if isinstance(x, float) else x for x in c]
    ar = f"{tr.alpha_rectified:.5f}" if tr.ok and tr.alpha_rectified is not None else ""
    raw = f"{tr.alpha_raw:.5f}" if tr.ok and np.isfinite(tr.alpha_raw) else ""
    return [i, int(tr.ok), *fmt, raw, ar, f"{tr.quality:.4f}", f"{tr.time_ms:.3f}"]


def run_track(args: argparse.Namespace) -> int:
    corners = np.array(_floats(args.init_corners, 8, "--init-corners")).reshape(4, 2)
    intr = _floats(args.intrinsics, 4, "--intrinsics") if args.intrinsics else None
    tracker = _tracker(args.tracker, args.set)
    out = open(args.out, "w", newline="") if args.out else sys.stdout  # noqa: SIM115
    n = n_ok = 0
    try:
        w = csv.writer(out)
        w.writerow(COLUMNS)
        for row in track_frames(tracker, read_frames(args.frames), corners, intr, args.z0):
            w.writerow(row)
            n += 1
            n_ok += row[1]
    finally:
        if out is not sys.stdout:
            out.close()
    print(f"dvs-hw track: {n} frames, {n_ok} tracked", file=sys.stderr)
    return 0

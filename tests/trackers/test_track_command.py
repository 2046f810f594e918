"""``dvs-hw track`` over a folder of rendered images: one CSV row a frame."""

from __future__ import annotations

import csv

import cv2
import numpy as np

from dvs_hw.cli import main
from dvs_hw.track_offline import COLUMNS


def _rows_match_truth(rows, frames):
    """Each frame's CSV row: tracked, corners within 0.5 px RMS, rectified alpha within 3%."""
    for r, f in zip(rows, frames, strict=True):
        assert r[1] == "1"
        c = np.array([float(x) for x in r[2:10]]).reshape(4, 2)
        assert np.sqrt(np.mean(np.sum((c - f.truth.corners) ** 2, 1))) < 0.5
        assert abs(float(r[11]) / f.truth.alpha - 1) < 0.03


def test_track_folder_writes_csv(tk, tmp_path):
    poses = tk.mixed_poses(60)[:8]
    rig, tv, frames = tk.sequence(poses, noise=1.0)
    d = tmp_path / "frames"
    d.mkdir()
    # the first frame is the template view itself
    cv2.imwrite(str(d / "000.png"), tv.image)
    for i, f in enumerate(frames, start=1):
        cv2.imwrite(str(d / f"{i:03d}.png"), f.image)
    intr = rig.intr
    out = tmp_path / "track.csv"
    rc = main(["track", "--tracker", "template", "--frames", str(d), "--init-corners",
               ",".join(f"{v:.4f}" for v in tv.corners.ravel()), "--intrinsics",
               f"{intr.fx},{intr.fy},{intr.cx},{intr.cy}", "--z0", "3", "--out", str(out)])
    assert rc == 0
    rows = list(csv.reader(out.open()))
    assert rows[0] == COLUMNS
    assert len(rows) == 1 + 1 + len(frames)
    _rows_match_truth(rows[2:], frames)


def test_track_rejects_bad_corners(tmp_path, capsys):
    d = tmp_path / "f"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.zeros((40, 40, 3), np.uint8))
    try:
        main(["track", "--tracker", "template", "--frames", str(d), "--init-corners", "1,2,3"])
    except SystemExit as e:
        assert "8 numbers" in str(e)
    else:
        raise AssertionError("bad corners accepted")


def test_track_video_with_default_intrinsics(tk, tmp_path):
    """A video file (lossless FFV1) and no --intrinsics: a 60 deg field of view is assumed,
    which is the planar rig's, so the rectified ratio comes out right."""
    poses = tk.mixed_poses(60)[:8]
    _rig, tv, frames = tk.sequence(poses, noise=1.0)
    video = tmp_path / "clip.avi"
    h, w = tv.image.shape[:2]
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"FFV1"), 30.0, (w, h))
    assert wr.isOpened()
    for img in [tv.image] + [f.image for f in frames]:
        wr.write(img)
    wr.release()
    out = tmp_path / "track.csv"
    rc = main(["track", "--tracker", "template", "--frames", str(video), "--init-corners",
               ",".join(f"{v:.4f}" for v in tv.corners.ravel()), "--z0", "3",
               "--out", str(out)])
    assert rc == 0
    rows = list(csv.reader(out.open()))[1:]
    assert len(rows) == 1 + len(frames)
    _rows_match_truth(rows[1:], frames)


def test_track_tracker_that_cannot_start_is_a_clear_error(tk, tmp_path):
    _rig, tv, _ = tk.sequence(tk.mixed_poses(60)[:1])
    d = tmp_path / "f"
    d.mkdir()
    cv2.imwrite(str(d / "000.png"), tv.image)  # the project's target: no ArUco marker on it
    try:
        main(["track", "--tracker", "aruco", "--frames", str(d), "--init-corners",
              ",".join(f"{v:.2f}" for v in tv.corners.ravel())])
    except SystemExit as e:
        assert "tracker 'aruco' cannot start on the first frame" in str(e)
        assert "no marker" in str(e)
    else:
        raise AssertionError("a tracker that cannot start was accepted")

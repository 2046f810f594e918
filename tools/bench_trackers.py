"""Benchmark the built-in warp trackers on the planar rig: ms per frame (median, p95), corner
error and alpha error at widths 160/320/480/640 (4:3), initialised from the previous frame
(warm) and from identity (cold: the template's own position, as the paper's Fig. 8; the
global search is off there, so "lost" counts the frames the alignment alone does not converge
on), plus the rotation-in-place sweep (raw vs rectified alpha, the paper's Fig. 4). Prints a
table, writes a PNG plot, prints one JSON line.

    .venv/bin/python tools/bench_trackers.py [--frames 120] [--out bench_trackers.png]

The sequence: 120 frames, scale 0.6-1.6x, yaw 20 deg, pitch up to 40 deg, lateral motion,
brightness step x1.3 at half time, noise sigma 2 (DESIGN.md section 8's anchor); the template
is 100 px at 320x240 (200 px at 640x480).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trackers.aruco import ArucoConfig, ArucoTracker
from dvs_hw.trackers.segmentation import SegmentationConfig, SegmentationTracker
from dvs_hw.trackers.template import TemplateConfig, TemplateTracker
from dvs_hw.trajectory import target_rotation
from dvs_hw.types import Frame

# each factory takes ``cold``: from identity the global search is off (the template tracker's
# re-detection would otherwise hide what the alignment alone converges from)
TRACKERS: dict[str, Any] = {
    "template/ic": lambda cold: TemplateTracker(TemplateConfig(method="ic", redetect=not cold)),
    "template/esm": lambda cold: TemplateTracker(TemplateConfig(method="esm", redetect=not cold)),
    "template/ecc": lambda cold: TemplateTracker(TemplateConfig(method="ecc", redetect=not cold)),
    "template/se3": lambda cold: TemplateTracker(TemplateConfig(method="se3", redetect=not cold)),
    "segmentation/gn": lambda cold: SegmentationTracker(SegmentationConfig(method="gn",
                                                                           search=not cold)),
    # on the same motion with the printed marker of configs/planar-aruco.yaml as the texture;
    # a fresh detection every frame, so "identity" is the same as "previous"
    "aruco": lambda cold: ArucoTracker(ArucoConfig()),
}
MARKER = str(Path(__file__).resolve().parents[1] / "configs" / "textures"
             / "aruco-4x4_50-id0.png")


def sequence(width: int, n: int, kind: str = "mixed", texture: str = "default"
             ) -> tuple[Any, list[Frame]]:
    rig = PlanarRig(PlanarConfig(width=width, height=width * 3 // 4, target_size=(1.08, 1.08),
                                 z0=3.0, noise_std=2.0, seed=1, texture=texture))
    rig.configure()
    tv = rig.template_view()
    R_wc = rig.kin.camera_rotation(0.0, 0.0)
    frames = []
    for k in range(n):
        s = k / (n - 1)
        if kind == "mixed":
            scale = 1.1 - 0.5 * math.cos(2 * math.pi * s)  # 0.6 .. 1.6 .. 0.6
            z = 3.0 / scale
            yaw = math.radians(20 * math.sin(2 * math.pi * s))
            pitch = math.radians(40 * math.sin(4 * math.pi * s))
            p = np.array([z, 0.05 * z * math.sin(6 * math.pi * s), 0.03 * z])
        else:  # rotation in place: yaw then pitch, up to 60 deg
            a = math.radians(60) * math.sin(2 * math.pi * s)
            yaw, pitch = (a, 0.0) if s < 0.5 else (0.0, a)
            p = np.array([3.0, 0.0, 0.0])
        rig.cfg.brightness = 1.0 if k < n // 2 else 1.3
        img, gt = rig.render(R_wc, p, target_rotation(yaw, pitch))
        frames.append(Frame(img, k, k, rig.intr, gt))
    return tv, frames


def run(make: Any, tv: Any, frames: list[Frame], cold: bool) -> dict[str, Any]:
    t = make(cold)
    t.initialize(tv)
    t.activate()
    ms, err, aerr, lost = [], [], [], 0
    for f in frames:
        if cold:  # start from identity every frame: no previous warp, velocity or level hint
            t.H = np.eye(3)
            for attr in ("H_prev", "_pose_RT", "_last_corr"):
                if hasattr(t, attr):
                    setattr(t, attr, None)
        t0 = time.perf_counter()
        tr = t.update(f)
        ms.append((time.perf_counter() - t0) * 1e3)
        if not tr.ok:
            lost += 1
            continue
        gt = f.truth
        assert gt is not None and tr.corners is not None
        err.append(float(np.sqrt(np.mean(np.sum((tr.corners - gt.corners) ** 2, 1)))))
        if tr.alpha_rectified is not None:
            aerr.append(abs(tr.alpha_rectified / gt.alpha - 1))
    m = np.array(ms[1:])
    return {"ms_median": float(np.median(m)), "ms_p95": float(np.percentile(m, 95)),
            "err_median_px": float(np.median(err)) if err else math.nan,
            "err_p95_px": float(np.percentile(err, 95)) if err else math.nan,
            "alpha_err_max": float(max(aerr)) if aerr else math.nan, "lost": lost}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--widths", type=int, nargs="+", default=[160, 320, 480, 640])
    ap.add_argument("--trackers", nargs="+", default=list(TRACKERS))
    ap.add_argument("--out", default="bench_trackers.png")
    a = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    print(f"{'tracker':16s} {'width':>5s} {'init':>8s} {'ms med':>7s} {'ms p95':>7s} "
          f"{'err med':>8s} {'err p95':>8s} {'alpha max':>9s} {'lost':>4s}")
    for w in a.widths:
        seqs = {"default": sequence(w, a.frames)}
        if "aruco" in a.trackers:
            seqs["marker"] = sequence(w, a.frames, texture=MARKER)
        for name in a.trackers:
            tv, frames = seqs["marker" if name == "aruco" else "default"]
            for init in ("previous", "identity"):
                if name == "aruco" and init == "identity":
                    continue
                r = run(TRACKERS[name], tv, frames, cold=init == "identity")
                r.update(tracker=name, width=w, init=init)
                rows.append(r)
                print(f"{name:16s} {w:5d} {init:>8s} {r['ms_median']:7.2f} {r['ms_p95']:7.2f} "
                      f"{r['err_median_px']:8.3f} {r['err_p95_px']:8.3f} "
                      f"{r['alpha_err_max']:9.4f} {r['lost']:4d}", flush=True)
    # Fig. 4: rotation in place, raw vs rectified alpha (template tracker, 320x240)
    tv, frames = sequence(320, a.frames, kind="rotation")
    t = TemplateTracker(TemplateConfig())
    t.initialize(tv)
    t.activate()
    raw, rect, truth_raw = [], [], []
    for f in frames:
        tr = t.update(f)
        raw.append(tr.alpha_raw if tr.ok else math.nan)
        rect.append(tr.alpha_rectified if tr.ok and tr.alpha_rectified else math.nan)
        assert f.truth is not None
        truth_raw.append(f.truth.alpha_raw)
    rot_err = float(np.nanmax(np.abs(np.array(rect) - 1.0)))
    print(f"rotation in place up to 60 deg (320x240, template/ic): rectified alpha max error "
          f"{rot_err:.2%}, raw alpha min {np.nanmin(raw):.3f}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
        colours = plt.get_cmap("tab10")
        for k, name in enumerate(a.trackers):  # one colour per tracker, dashed from identity
            for init, ls in (("previous", "-"), ("identity", "--")):
                rr = [r for r in rows if r["tracker"] == name and r["init"] == init]
                if not rr or (name == "aruco" and init == "identity"):
                    continue  # (a fresh detection each frame: identity is the same run)
                ax[0].plot([r["width"] for r in rr], [r["ms_median"] for r in rr], ls,
                           color=colours(k), marker="o", label=f"{name} ({init})")
                ax[1].plot([r["width"] for r in rr], [r["err_median_px"] for r in rr], ls,
                           color=colours(k), marker="o")
        ax[0].set(xlabel="image width (px)", ylabel="ms / frame (median)", yscale="log")
        ax[1].set(xlabel="image width (px)", ylabel="median corner error (px)", yscale="log")
        ax[0].legend(fontsize=6)
        ax[2].plot(raw, label="raw alpha")
        ax[2].plot(rect, label="rectified alpha (eq. 27)")
        ax[2].plot(truth_raw, ":", label="true raw alpha")
        ax[2].axhline(1.0, color="k", lw=0.5)
        ax[2].set(xlabel="frame (yaw then pitch, up to 60 deg)", ylabel="alpha",
                  title="rotation in place")
        ax[2].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(a.out, dpi=110)
        print(f"plot: {a.out}")
    except ImportError:
        print("matplotlib missing: no plot", file=sys.stderr)
    print(json.dumps({"bench": "trackers", "frames": a.frames, "rows": rows,
                      "rotation_rectified_max_err": rot_err}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Paper Fig. 4 in the SAPIEN rig: the target turns in place (yaw then pitch, up to 60 deg) at a
constant 3 m; the raw area ratio falls as the plane turns away, the rectified one stays at 1.

Per frame (30 Hz, 20 s, 320x240, camera at rest):
- raw (measured): the threshold tracker's segmented area / its template area;
- rectified, eq. 26: that measured area divided by the area the template covers after the
  target's rotation alone, the rotation taken from the GROUND-TRUTH pose
  (``dvs_hw.geometry.rectified_alpha_from_pose(method="rotation")``);
- rectified, eq. 27 from the ground-truth pose: ``(z0/t_z)^2`` (1 by construction here);
- with ``--tracker template``: also the template tracker's own rectified estimate
  (``Track.alpha_rectified``, from its homography decomposition: no ground truth).

Writes ``fig4.csv`` and ``fig4.png`` to ``--out`` (default runs/fig4) and prints a table; the
last line is JSON. Target (issue 3): the rectified ratio within 5% of 1 throughout.

Usage: .venv/bin/python tools/exp_fig4_rotation.py [--tracker template] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np


def run(args: argparse.Namespace) -> dict[str, object]:
    from dvs_hw_sapien_rig.rig import SapienConfig, SapienRig

    from dvs_hw.geometry import rectified_alpha_from_pose
    from dvs_hw.trackers.threshold import ThresholdTracker
    from dvs_hw.trajectory import RotateInPlace

    traj = RotateInPlace(distance=args.distance, yaw_amplitude_deg=args.amplitude,
                         pitch_amplitude_deg=args.amplitude, period_s=args.period)
    rig = SapienRig(SapienConfig(width=args.width, height=args.height, z0=args.distance,
                                 trajectory=traj))
    rig.configure()
    rig.advance_to(0.0)
    tv = rig.template_view()
    trackers = {"threshold": ThresholdTracker()}
    if args.tracker == "template":
        from dvs_hw.trackers.template import TemplateConfig, TemplateTracker

        trackers["template"] = TemplateTracker(TemplateConfig(alpha_method=args.alpha_method))
    for tr in trackers.values():
        tr.configure()
        tr.initialize(tv)
        tr.activate()
    K = rig.K
    n = round(traj.duration() * args.rate)
    rows: list[dict[str, float]] = []
    for k in range(n + 1):
        t = k / args.rate
        rig.advance_to(t)
        f = rig.capture()
        gt = f.truth
        assert gt is not None
        tr = trackers["threshold"].update(f)
        if not tr.ok:
            raise RuntimeError(f"threshold tracker lost the target at t={t:.2f} s: {tr.reason}")
        R, tz = gt.target_pose_cam[:3, :3], gt.target_pose_cam[:3, 3]
        measured_area = tr.alpha_raw * rig.target_model.A0  # tracker ratio x template area
        row = {
            "t": t,
            "alpha_true": gt.alpha,
            "alpha_raw_truth": gt.alpha_raw,
            "alpha_raw": tr.alpha_raw,
            "alpha_rect_eq26": rectified_alpha_from_pose(R, tz, rig.cfg.z0, K,
                                                         tv.corners, measured_area, "rotation"),
            "alpha_rect_eq27": rectified_alpha_from_pose(R, tz, rig.cfg.z0, K,
                                                         tv.corners, measured_area,
                                                         "translation"),
            "tilt_deg": math.degrees(math.acos(min(1.0, abs(float(R[2, 2]))))),
        }
        if "template" in trackers:
            tt = trackers["template"].update(f)
            row["alpha_rect_tracker"] = (tt.alpha_rectified if tt.ok and tt.alpha_rectified
                                         is not None else math.nan)
        rows.append(row)
    rig.close()
    return {"rows": rows, "traj": traj}


def summarise(rows: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for key in ("alpha_raw", "alpha_raw_truth", "alpha_rect_eq26", "alpha_rect_eq27",
                "alpha_rect_tracker"):
        if key not in rows[0]:
            continue
        v = np.array([r[key] for r in rows], float)
        ok = np.isfinite(v)
        dev = np.abs(v[ok] - 1.0)
        out[key] = {"min": float(v[ok].min()), "max": float(v[ok].max()),
                    "max_abs_dev": float(dev.max()), "mean_abs_dev": float(dev.mean()),
                    "within_5pct": float((dev <= 0.05).mean()), "valid": float(ok.mean())}
    return out


LABELS = {
    "alpha_raw": "raw A/A0 (segmented area)",
    "alpha_raw_truth": "raw A/A0 (projected, truth)",
    "alpha_rect_eq26": "rectified, eq. 26 (measured area, ground-truth rotation)",
    "alpha_rect_eq27": "rectified, eq. 27 (ground-truth pose)",
    "alpha_rect_tracker": "rectified, template tracker's own estimate",
}


def plot(rows: list[dict[str, float]], path: Path, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["t"] for r in rows])
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True,
                           gridspec_kw={"height_ratios": [3, 1]})
    styles = {"alpha_raw": ("tab:blue", "-"), "alpha_raw_truth": ("tab:blue", ":"),
              "alpha_rect_eq26": ("tab:red", "-"), "alpha_rect_eq27": ("tab:gray", "--"),
              "alpha_rect_tracker": ("tab:green", "-")}
    for key, (col, ls) in styles.items():
        if key in rows[0]:
            ax[0].plot(t, [r[key] for r in rows], color=col, ls=ls, lw=1.4, label=LABELS[key])
    ax[0].axhspan(0.95, 1.05, color="tab:red", alpha=0.08, label="within 5% of 1")
    ax[0].set_ylabel("area ratio A/A0")
    ax[0].set_ylim(0.0, 1.3)
    ax[0].legend(loc="lower left", fontsize=8)
    extra = "; green: template tracker's own (no truth)" if args.tracker != "none" else ""
    ax[0].set_title(f"Fig. 4 (SAPIEN rig): target rotating in place at {args.distance:g} m, "
                    f"{args.width}x{args.height}\nred/grey: rectified from the GROUND-TRUTH pose "
                    f"(rectified_alpha_from_pose){extra}", fontsize=9)
    ax[1].plot(t, [r["tilt_deg"] for r in rows], color="k", lw=1.2)
    ax[1].set_ylabel("plane tilt (deg)")
    ax[1].set_xlabel("time (s): yaw sinusoid, then pitch sinusoid")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/fig4"))
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--rate", type=float, default=30.0, help="frames per second")
    ap.add_argument("--distance", type=float, default=3.0, help="m (also the template z0)")
    ap.add_argument("--amplitude", type=float, default=60.0, help="yaw and pitch, deg")
    ap.add_argument("--period", type=float, default=10.0, help="s per sinusoid")
    ap.add_argument("--tracker", choices=("none", "template"), default="none",
                    help="template: add the template tracker's own rectified estimate")
    ap.add_argument("--alpha-method", choices=("translation", "rotation"),
                    default="translation", help="the template tracker's eq. 27 or eq. 26")
    args = ap.parse_args(argv)

    res = run(args)
    rows: list[dict[str, float]] = res["rows"]  # type: ignore[assignment]
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = args.out / "fig4.csv", args.out / "fig4.png"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, png_path, args)
    summ = summarise(rows)
    print(f"Fig. 4: target rotating in place at {args.distance:g} m, yaw then pitch up to "
          f"{args.amplitude:g} deg, {len(rows)} frames at {args.rate:g} Hz, "
          f"{args.width}x{args.height}")
    print(f"{'series':58} {'min':>6} {'max':>6} {'max|a-1|':>9} {'mean|a-1|':>10} {'<=5%':>6}")
    for key, s in summ.items():
        print(f"{LABELS[key]:58} {s['min']:6.3f} {s['max']:6.3f} {s['max_abs_dev']:9.3f} "
              f"{s['mean_abs_dev']:10.4f} {100 * s['within_5pct']:5.1f}%")
    print(f"wrote {csv_path} and {png_path}")
    print(json.dumps({"exp": "fig4_rotation", "frames": len(rows), "summary": summ,
                      "csv": str(csv_path), "png": str(png_path)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

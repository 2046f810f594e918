#!/usr/bin/env python3
"""The paper's Fig. 4: the target turns in place (trajectory ``rotate_in_place``: yaw, then
pitch, each a sinusoid of amplitude up to 60 deg, at a constant distance, the camera at rest);
the raw area ratio falls with the cosine of the angle, the rectified one stays at the truth
(``z0^2/z^2 = 1``). On the planar rig (default) or the SAPIEN rig (``--rig sapien``).

Per frame, from the template tracker alone (no ground truth enters these estimates):
- raw: the tracked quadrilateral's area over the template's (``Track.alpha_raw``);
- rectified, eq. 26: that area over the template's area turned by the estimated rotation in
  place (the tracker with ``alpha_method: rotation``);
- rectified, eq. 27: ``(z0/t_z)^2`` from the estimated translation (``alpha_method:
  translation``).
Beside them, for reference: the threshold tracker's segmented area (colour threshold, largest
blob: not the eq. 28 segmentation tracker) over its template area, and that area rectified
(eq. 26) with the GROUND-TRUTH rotation (``rectified_alpha_from_pose``), which shows what a
measured area alone gives when the pose is known; and the truth: ``alpha``, the
true raw ratio (projected area over template area) and ``cos(angle)``.

Prints a table (max |error| of each series: against the truth alpha, and the raw ones against
the true raw ratio too), writes ``<out>.csv`` and ``<out>.png``, and prints one JSON line last.
Exit status 1 when the tracker loses the target or its rectified ratio (eq. 26 or 27) leaves
the ``--tolerance`` band (default 3% planar, 5% SAPIEN: issue 4's and issue 3's targets).

Usage: .venv/bin/python tools/exp_fig4.py [--rig planar|sapien] [--amplitude 60] [--period 10]
       [--rate 30] [--width 320] [--size 0.5] [--noise 1] [--method ic] [--out runs/fig4]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dvs_hw.geometry import polygon_area, rectified_alpha_from_pose
from dvs_hw.simrig import SimRig
from dvs_hw.trackers.template import TemplateConfig, TemplateTracker
from dvs_hw.trackers.threshold import ThresholdTracker
from dvs_hw.trajectory import RotateInPlace

# series: (label, compared against the true raw ratio too)
SERIES = {
    "alpha_raw": ("raw, template tracker", True),
    "alpha_eq26": ("rectified eq. 26, template tracker", False),
    "alpha_eq27": ("rectified eq. 27, template tracker", False),
    "alpha_raw_seg": ("raw, threshold tracker's area", True),
    "alpha_eq26_gt_rot": ("threshold area, eq. 26, TRUE rotation", False),
}


def make_rig(args: argparse.Namespace, traj: RotateInPlace) -> SimRig:
    common: dict[str, Any] = dict(width=args.width, height=args.width * 3 // 4, fov_deg=60.0,
                                  z0=args.distance, target_size=(args.size, args.size),
                                  trajectory=traj)
    if args.rig == "sapien":
        from dvs_hw_sapien_rig.rig import SapienConfig, SapienRig

        return SapienRig(SapienConfig(**common, supersample=args.supersample))
    from dvs_hw.planar import PlanarConfig, PlanarRig

    return PlanarRig(PlanarConfig(**common, noise_std=args.noise, seed=args.seed))


def run(args: argparse.Namespace) -> dict[str, Any]:
    traj = RotateInPlace(distance=args.distance, yaw_amplitude_deg=args.amplitude,
                         pitch_amplitude_deg=args.amplitude, period_s=args.period)
    rig = make_rig(args, traj)
    rig.configure()
    rig.advance_to(0.0)
    tv = rig.template_view()
    assert tv is not None
    trackers: dict[str, Any] = {m: TemplateTracker(TemplateConfig(method=args.method,
                                                                  alpha_method=m))
                                for m in ("rotation", "translation")}
    trackers["threshold"] = ThresholdTracker()
    for tr in trackers.values():
        tr.configure()
        tr.initialize(tv)
        tr.activate()
    n = round(traj.duration() * args.rate)
    rows: list[dict[str, float]] = []
    lost = 0
    ms: list[float] = []
    nan = math.nan
    try:
        for k in range(n + 1):
            t = k / args.rate
            rig.advance_to(t)
            f = rig.capture()
            gt = f.truth
            assert gt is not None
            r26 = trackers["rotation"].update(f)
            r27 = trackers["translation"].update(f)
            seg = trackers["threshold"].update(f)
            R, p = gt.target_pose_cam[:3, :3], gt.target_pose_cam[:3, 3]
            # the angle between the target's normal and the line of sight to its centre
            angle = math.degrees(math.acos(min(1.0, abs(float(R[:, 2] @ p)) / float(
                np.linalg.norm(p)))))
            ok = r26.ok and r27.ok
            lost += not ok
            ms.append(r27.time_ms)
            seg_area = seg.alpha_raw * rig.target_model.A0 if seg.ok else nan
            rows.append({
                "t": t, "angle_deg": angle, "alpha_true": gt.alpha,
                "alpha_raw_true": gt.alpha_raw, "cos_angle": math.cos(math.radians(angle)),
                "alpha_raw": r27.alpha_raw if ok else nan,
                "alpha_eq26": r26.alpha_rectified if ok and r26.alpha_rectified else nan,
                "alpha_eq27": r27.alpha_rectified if ok and r27.alpha_rectified else nan,
                "alpha_raw_seg": seg.alpha_raw if seg.ok else nan,
                "alpha_eq26_gt_rot": rectified_alpha_from_pose(
                    R, p, rig.cfg.z0, rig.K, tv.corners, seg_area, "rotation"),
                "quality": r27.quality if ok else nan,
            })
    finally:
        rig.close()
    col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    max_err: dict[str, float] = {}
    for key, (_label, vs_raw) in SERIES.items():
        max_err[key] = float(np.nanmax(np.abs(col[key] / col["alpha_true"] - 1)))
        if vs_raw:
            max_err[key + "_vs_true_raw"] = float(np.nanmax(np.abs(col[key]
                                                                   / col["alpha_raw_true"] - 1)))
    tol = args.tolerance if args.tolerance is not None else (0.05 if args.rig == "sapien"
                                                             else 0.03)
    res: dict[str, Any] = {
        "exp": "fig4", "rig": args.rig, "tracker": f"template/{args.method}",
        "frames": len(rows), "lost": lost, "amplitude_deg": args.amplitude,
        "distance_m": args.distance, "width": args.width,
        "target_px": float(math.sqrt(polygon_area(tv.corners))), "max_err": max_err,
        "raw_min": float(np.nanmin(col["alpha_raw"])),
        "raw_vs_cos_max_abs": float(np.nanmax(np.abs(col["alpha_raw"] - col["cos_angle"]))),
        "ms_median": float(np.median(ms[1:])) if len(ms) > 1 else math.nan,
        "tolerance": tol,
    }
    res["pass"] = bool(lost == 0 and max_err["alpha_eq26"] <= tol
                       and max_err["alpha_eq27"] <= tol)
    res["rows"] = rows
    return res


def write(res: dict[str, Any], out: Path) -> None:
    rows = res["rows"]
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot", file=sys.stderr)
        return
    t = [r["t"] for r in rows]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True,
                           gridspec_kw={"height_ratios": [3, 1]})
    styles = {"alpha_raw": ("tab:blue", "-"), "alpha_eq26": ("tab:red", "-"),
              "alpha_eq27": ("tab:orange", "--"), "alpha_raw_seg": ("tab:cyan", ":"),
              "alpha_eq26_gt_rot": ("tab:gray", ":")}
    ax[0].plot(t, [r["alpha_raw_true"] for r in rows], color="tab:blue", ls=":", lw=0.8,
               label="raw (truth)")
    for key, (c, ls) in styles.items():
        ax[0].plot(t, [r[key] for r in rows], color=c, ls=ls, label=SERIES[key][0])
    ax[0].plot(t, [r["alpha_true"] for r in rows], "k", lw=0.8, label="truth z0^2/z^2")
    ax[0].set(ylabel="area ratio alpha", ylim=(0.0, 1.3),
              title=f"Fig. 4 ({res['rig']} rig): target turning in place at "
                    f"{res['distance_m']:g} m (yaw, then pitch, up to {res['amplitude_deg']:g} "
                    f"deg), {res['tracker']}")
    ax[0].legend(fontsize=8, loc="lower right", framealpha=0.9)
    for key, lab in (("alpha_eq26", "eq. 26"), ("alpha_eq27", "eq. 27")):
        ax[1].plot(t, [100 * (r[key] / r["alpha_true"] - 1) for r in rows], label=lab)
    tol = 100 * res["tolerance"]
    ax[1].axhspan(-tol, tol, color="0.9", zorder=0)
    ax[1].set(xlabel="time (s)", ylabel="rectified error (%)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", choices=("planar", "sapien"), default="planar")
    ap.add_argument("--amplitude", type=float, default=60.0, help="deg, yaw and pitch")
    ap.add_argument("--distance", type=float, default=3.0, help="m (also the template's z0)")
    ap.add_argument("--period", type=float, default=10.0, help="s, each sinusoid")
    ap.add_argument("--rate", type=float, default=30.0, help="frames/s")
    ap.add_argument("--width", type=int, default=320, help="image width (px), 4:3")
    ap.add_argument("--size", type=float, default=0.5, help="target side (m)")
    ap.add_argument("--noise", type=float, default=1.0, help="planar: pixel noise (grey levels)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--supersample", type=int, default=3,
                    help="sapien: render this many times larger and area-average down "
                    "(anti-aliasing; 8x the render time at 3)")
    ap.add_argument("--method", default="ic", choices=["ic", "esm", "ecc", "se3"])
    ap.add_argument("--tolerance", type=float, default=None,
                    help="rectified band (relative); default 0.03 planar, 0.05 sapien")
    ap.add_argument("--out", default="runs/fig4", help="output prefix (.csv, .png)")
    a = ap.parse_args(argv)
    res = run(a)
    out = Path(a.out)
    write(res, out)
    e = res["max_err"]
    print(f"Fig. 4 ({a.rig} rig), {res['tracker']}: {res['frames']} frames, target "
          f"{res['target_px']:.0f} px head-on, up to {a.amplitude:g} deg at {a.distance:g} m, "
          f"lost {res['lost']}, {res['ms_median']:.2f} ms/frame (median, one tracker)")
    print(f"{'series':40s} {'max |error| vs truth':>21s} {'vs true raw':>12s}")
    for key, (label, vs_raw) in SERIES.items():
        raw = f"{100 * e[key + '_vs_true_raw']:11.2f}%" if vs_raw else ""
        print(f"{label:40s} {100 * e[key]:20.2f}% {raw:>12s}")
    print(f"raw min {res['raw_min']:.3f}; |raw - cos(angle)| <= {res['raw_vs_cos_max_abs']:.3f}")
    print(f"template tracker's rectified ratio within {100 * res['tolerance']:g}% of the truth: "
          f"{'yes' if res['pass'] else 'NO'}; csv {out.with_suffix('.csv')}, "
          f"plot {out.with_suffix('.png')}")
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}))
    return 0 if res["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

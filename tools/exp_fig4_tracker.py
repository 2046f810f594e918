#!/usr/bin/env python3
"""The paper's Fig. 4 with the tracker's own estimate: the target turns in place on the planar
rig (trajectory ``rotate_in_place``: yaw, then pitch, each a sinusoid of amplitude up to 60 deg,
at a constant 3 m, the camera at rest); the raw area ratio falls with the cosine of the angle,
the rectified one stays at the truth (``z0^2/z^2 = 1``).

Per frame, from the template tracker alone (no ground truth enters an estimate):
- raw: the tracked quadrilateral's area over the template's (``Track.alpha_raw``);
- rectified, eq. 26: that area over the template's area turned by the estimated rotation in
  place (the tracker with ``alpha_method: rotation``);
- rectified, eq. 27: ``(z0/t_z)^2`` from the estimated translation (``alpha_method:
  translation``);
and the truth: ``alpha`` (1 here), the true raw ratio (projected area over template area) and
``cos(angle)``. Prints a table (max |error| of each against the truth: relative for alpha,
the raw ones against the true raw ratio), writes ``<out>.csv`` and ``<out>.png``, and prints
one JSON line last. Exit status 1 when a rectified ratio leaves the ``--tolerance`` (3%) band.

Usage: .venv/bin/python tools/exp_fig4_tracker.py [--amplitude 60] [--period 10] [--rate 30]
       [--size 0.5] [--noise 1] [--method ic] [--out runs/fig4-tracker]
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

from dvs_hw.geometry import polygon_area
from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trackers.template import TemplateConfig, TemplateTracker
from dvs_hw.trajectory import RotateInPlace


def run(args: argparse.Namespace) -> dict[str, Any]:
    traj = RotateInPlace(distance=args.distance, yaw_amplitude_deg=args.amplitude,
                         pitch_amplitude_deg=args.amplitude, period_s=args.period)
    rig = PlanarRig(PlanarConfig(width=args.width, height=args.width * 3 // 4, fov_deg=60.0,
                                 z0=args.distance, target_size=(args.size, args.size),
                                 noise_std=args.noise, seed=args.seed, trajectory=traj))
    rig.configure()
    tv = rig.template_view()
    trackers = {m: TemplateTracker(TemplateConfig(method=args.method, alpha_method=m))
                for m in ("rotation", "translation")}
    for tr in trackers.values():
        tr.configure()
        tr.initialize(tv)
        tr.activate()
    n = round(traj.duration() * args.rate)
    rows: list[dict[str, float]] = []
    lost = 0
    ms: list[float] = []
    for k in range(n + 1):
        t = k / args.rate
        rig.advance_to(t)
        f = rig.capture()
        gt = f.truth
        assert gt is not None
        r26 = trackers["rotation"].update(f)
        r27 = trackers["translation"].update(f)
        R = gt.target_pose_cam[:3, :3]
        # the angle between the target's normal and the line of sight to its centre
        los = gt.target_pose_cam[:3, 3] / np.linalg.norm(gt.target_pose_cam[:3, 3])
        angle = math.degrees(math.acos(min(1.0, abs(float(R[:, 2] @ los)))))
        ok = r26.ok and r27.ok
        lost += not ok
        ms.append(r27.time_ms)
        nan = math.nan
        rows.append({
            "t": t, "angle_deg": angle, "alpha_true": gt.alpha, "alpha_raw_true": gt.alpha_raw,
            "cos_angle": math.cos(math.radians(angle)),
            "alpha_raw": r27.alpha_raw if ok else nan,
            "alpha_eq26": r26.alpha_rectified if ok and r26.alpha_rectified else nan,
            "alpha_eq27": r27.alpha_rectified if ok and r27.alpha_rectified else nan,
            "quality": r27.quality if ok else nan,
        })
    col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    res: dict[str, Any] = {
        "exp": "fig4_tracker", "tracker": f"template/{args.method}", "frames": len(rows),
        "lost": lost, "amplitude_deg": args.amplitude, "distance_m": args.distance,
        "target_px": float(math.sqrt(polygon_area(tv.corners))), "width": args.width,
        "max_err": {
            "raw_vs_true_raw": float(np.nanmax(np.abs(col["alpha_raw"] / col["alpha_raw_true"]
                                                      - 1))),
            "raw_vs_truth": float(np.nanmax(np.abs(col["alpha_raw"] / col["alpha_true"] - 1))),
            "eq26": float(np.nanmax(np.abs(col["alpha_eq26"] / col["alpha_true"] - 1))),
            "eq27": float(np.nanmax(np.abs(col["alpha_eq27"] / col["alpha_true"] - 1))),
        },
        "raw_min": float(np.nanmin(col["alpha_raw"])),
        "raw_vs_cos_max_abs": float(np.nanmax(np.abs(col["alpha_raw"] - col["cos_angle"]))),
        "ms_median": float(np.median(ms[1:])) if len(ms) > 1 else math.nan,
        "tolerance": args.tolerance,
    }
    res["pass"] = bool(lost == 0 and res["max_err"]["eq26"] <= args.tolerance
                       and res["max_err"]["eq27"] <= args.tolerance)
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
    ax[0].plot(t, [r["alpha_raw"] for r in rows], label="raw (tracker)")
    ax[0].plot(t, [r["alpha_raw_true"] for r in rows], ":", label="raw (truth)")
    ax[0].plot(t, [r["alpha_eq26"] for r in rows], label="rectified, eq. 26 (tracker)")
    ax[0].plot(t, [r["alpha_eq27"] for r in rows], "--", label="rectified, eq. 27 (tracker)")
    ax[0].plot(t, [r["alpha_true"] for r in rows], "k", lw=0.8, label="truth z0^2/z^2")
    ax[0].set(ylabel="area ratio alpha",
              title=f"target turning in place at {res['distance_m']:g} m (yaw, then pitch, up "
                    f"to {res['amplitude_deg']:g} deg), {res['tracker']}")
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
    ap.add_argument("--amplitude", type=float, default=60.0, help="deg, yaw and pitch")
    ap.add_argument("--distance", type=float, default=3.0, help="m (also the template's z0)")
    ap.add_argument("--period", type=float, default=10.0, help="s, each sinusoid")
    ap.add_argument("--rate", type=float, default=30.0, help="frames/s")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--size", type=float, default=0.5, help="target side (m)")
    ap.add_argument("--noise", type=float, default=1.0, help="pixel noise (grey levels)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", default="ic", choices=["ic", "esm", "ecc", "se3"])
    ap.add_argument("--tolerance", type=float, default=0.03, help="rectified band (relative)")
    ap.add_argument("--out", default="runs/fig4-tracker", help="output prefix (.csv, .png)")
    a = ap.parse_args(argv)
    res = run(a)
    out = Path(a.out)
    write(res, out)
    e = res["max_err"]
    print(f"Fig. 4, {res['tracker']}: {res['frames']} frames, target {res['target_px']:.0f} px "
          f"head-on, up to {a.amplitude:g} deg at {a.distance:g} m, lost {res['lost']}, "
          f"{res['ms_median']:.2f} ms/frame (median, one tracker)")
    print(f"{'series':34s} {'max |error|':>12s}")
    print(f"{'raw (vs the true raw ratio)':34s} {100 * e['raw_vs_true_raw']:11.2f}%")
    print(f"{'raw (vs the truth alpha = 1)':34s} {100 * e['raw_vs_truth']:11.2f}%   "
          f"(min raw {res['raw_min']:.3f}; |raw - cos| <= {res['raw_vs_cos_max_abs']:.3f})")
    print(f"{'rectified, eq. 26':34s} {100 * e['eq26']:11.2f}%")
    print(f"{'rectified, eq. 27':34s} {100 * e['eq27']:11.2f}%")
    print(f"rectified within {100 * a.tolerance:g}% of the truth: "
          f"{'yes' if res['pass'] else 'NO'}; csv {out.with_suffix('.csv')}, "
          f"plot {out.with_suffix('.png')}")
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}))
    return 0 if res["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""The paper's Fig. 6 on a simulated rig: constant gain vs K = K0*sqrt(alpha).

The target approaches from 5 m to 1 m and recedes, with lateral and vertical motion; both laws
have the same gain K0 at the template distance (3 m, mid-range). For each law: the maximum
image centroid error (ground truth) in the near part (depth < 2 m) and the far part
(depth > 4 m), and their ratio. The paper's claim: the depth-invariant law's ratio is near 1
(< 1.5), the constant gain's grows with the depth range (> 2.5). Prints a table and one JSON
line, writes a CSV and a PNG plot of error vs time.

Usage: tools/exp_depth_invariance.py [--rig planar|sapien] [--tracker threshold] [--k0 3]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
from pathlib import Path
from typing import Any

from dvs_hw.app import run_loop
from dvs_hw.config import parse_config
from dvs_hw.record import read_record

LAWS = ("constant", "depth_invariant")


def run_law(law: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    rig: dict[str, Any] = {"plugin": args.rig, "width": args.width,
                           "height": args.width * 3 // 4, "fov_deg": 60.0, "z0": 3.0,
                           "trajectory": {"type": "approach_recede", "z_far": 5.0,
                                          "z_near": 1.0, "period_s": args.period,
                                          "lateral_amplitude": args.lateral,
                                          "lateral_period_s": args.period / 6,
                                          "vertical_amplitude": args.lateral / 3,
                                          "vertical_period_s": args.period / 4}}
    cfg = parse_config({
        "name": f"fig6-{law}", "rig": rig, "tracker": {"plugin": args.tracker},
        "controller": {"law": law, "k0": args.k0},
        "loop": {"rate_hz": args.rate, "duration_s": args.period, "progress": False},
        "record": {"path": None, "summary": None},
    }, overrides=args.set)
    rec = tmp / f"{law}.mcap"
    summary = run_loop(cfg, record_path=str(rec))
    t, depth, err = [], [], []
    t0 = None
    for topic, stamp, m in read_record(rec):
        if topic == "/truth" and m["visible"]:
            t0 = stamp if t0 is None else t0
            t.append((stamp - t0) * 1e-9)
            depth.append(m["depth"])
            err.append(math.hypot(*m["centroid"]))
    near = [e for e, z in zip(err, depth, strict=True) if z < args.near]
    far = [e for e, z in zip(err, depth, strict=True) if z > args.far]
    return {"law": law, "t": t, "depth": depth, "err": err,
            "near_max": max(near) if near else math.nan, "far_max": max(far) if far else math.nan,
            "lost": summary["tracking"]["lost"], "summary": summary}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", default="planar")
    ap.add_argument("--tracker", default="threshold")
    ap.add_argument("--k0", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--period", type=float, default=20.0)
    ap.add_argument("--lateral", type=float, default=0.3, help="lateral amplitude (m)")
    ap.add_argument("--near", type=float, default=2.0, help="near part: depth below (m)")
    ap.add_argument("--far", type=float, default=4.0, help="far part: depth above (m)")
    ap.add_argument("--set", action="append", default=[], help="config override (repeatable)")
    ap.add_argument("--out", default="runs/fig6", help="output prefix for .csv and .png")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        res = {law: run_law(law, args, Path(d)) for law in LAWS}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "depth", "err_constant_px", "err_depth_invariant_px"])
        a, b = res["constant"], res["depth_invariant"]
        for row in zip(a["t"], a["depth"], a["err"], b["err"], strict=False):
            w.writerow([f"{x:.4f}" for x in row])
    print(f"Fig. 6 ({args.rig} rig, {args.tracker} tracker, K0={args.k0:g} at z0=3 m, "
          f"{args.rate:g} Hz, {args.width}px): max centroid error (px)")
    print(f"  {'law':16} {'near (<' + str(args.near) + ' m)':>14} "
          f"{'far (>' + str(args.far) + ' m)':>14} {'near/far':>9} {'lost':>5}")
    out_json: dict[str, Any] = {"bench": "fig6", "rig": args.rig, "tracker": args.tracker,
                                "k0": args.k0}
    for law, r in res.items():
        ratio = r["near_max"] / r["far_max"]
        r["ratio"] = ratio
        print(f"  {law:16} {r['near_max']:14.2f} {r['far_max']:14.2f} {ratio:9.2f} "
              f"{r['lost']:5d}")
        out_json[law] = {"near_max_px": r["near_max"], "far_max_px": r["far_max"],
                         "ratio": ratio, "lost": r["lost"]}
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for law, color in (("constant", "tab:blue"), ("depth_invariant", "tab:red")):
            r = res[law]
            label = "K = K0" if law == "constant" else "K = K0*sqrt(alpha)"
            ax1.plot(r["t"], r["err"], color=color, label=f"{label} (near/far {r['ratio']:.2f})")
        ax1.set_ylabel("centroid error (px)")
        ax1.legend()
        ax1.set_title("Depth-invariant visual servoing (paper Fig. 6)")
        ax2.plot(res["constant"]["t"], res["constant"]["depth"], color="k")
        ax2.set_ylabel("target depth (m)")
        ax2.set_xlabel("time (s)")
        fig.tight_layout()
        fig.savefig(out.with_suffix(".png"), dpi=110)
        print(f"  wrote {out.with_suffix('.png')} and {out.with_suffix('.csv')}")
    except ImportError:
        print(f"  wrote {out.with_suffix('.csv')} (no matplotlib: no plot)")
    print(json.dumps(out_json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

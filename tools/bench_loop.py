#!/usr/bin/env python3
"""Loop overhead and period error at 200 Hz on the wall clock, planar backend, trivial tracker.

Overhead is everything in a tick but the camera (with the simulated world step), the tracker
and the actuator: controller, kinematics, safety, statistics and the record queue. Prints a
table and one JSON line. Usage: tools/bench_loop.py [--duration 60] [--rate 200] [--no-record]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from dvs_hw.app import run_loop
from dvs_hw.config import parse_config


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = None if args.no_record else str(Path(tmp) / "bench.mcap")
        cfg = parse_config({
            "name": "bench_loop",
            "rig": {"plugin": "planar", "width": args.width, "height": args.width * 3 // 4,
                    "trajectory": {"type": "lateral_sweep", "amplitude": 0.5}},
            "tracker": {"plugin": "ground_truth"},
            "loop": {"rate_hz": args.rate, "clock": "wall", "progress": False},
            "record": {"path": None, "summary": None},
        })
        s = run_loop(cfg, duration_s=args.duration, record_path=rec)
        rec_bytes = Path(rec).stat().st_size if rec else 0
    pe, oh, st = s["period_error_ms"], s["overhead_ms"], s["stage_ms"]
    rows = [
        ("rate target / achieved (Hz)", f"{args.rate:g} / {s['rate_hz']['achieved']:.3f}"),
        ("ticks", s["ticks"]),
        ("overruns (missed periods)", s["overruns"]),
        ("period error p50 / p99 / max (ms)", f"{pe['p50']:.4f} / {pe['p99']:.4f} / "
                                              f"{pe['max']:.4f}"),
        ("loop overhead p50 / p99 (ms)", f"{oh['p50']:.4f} / {oh['p99']:.4f}"),
        ("control stage p50 / p99 (ms)", f"{st['control']['p50']:.4f} / "
                                         f"{st['control']['p99']:.4f}"),
        ("capture (render) p50 (ms)", f"{st['capture']['p50']:.4f}"),
        ("record", f"{rec_bytes / 1e6:.1f} MB" if rec else "off"),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"bench_loop: {args.duration:g} s at {args.rate:g} Hz, planar {args.width} px, "
          "ground_truth tracker, wall clock")
    for k, v in rows:
        print(f"  {k:{w}}  {v}")
    print(json.dumps({"bench": "loop", "rate_hz": args.rate, "duration_s": args.duration,
                      "ticks": s["ticks"], "overruns": s["overruns"],
                      "period_error_ms": pe, "overhead_ms": oh,
                      "record": not args.no_record}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

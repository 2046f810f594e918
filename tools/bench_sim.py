#!/usr/bin/env python3
"""Benchmark the SAPIEN rig: render time per frame at 160x120, 320x240 and 640x480, physics
time per 30 Hz tick, and the wall time of the main job (configs/sim.yaml: 20 s at 30 Hz,
320x240, closed loop) against the 20 s it simulates.

Prints a table and one JSON line ``{"bench": "sim", ...}``. The first frame in a process
compiles SAPIEN's shaders (several seconds on lavapipe); it is reported apart and excluded from
the per-frame numbers. On a CPU renderer the numbers depend on how busy the cores are.

Rows marked s2, s3: 320x240 supersampled (``supersample: 2|3``: rendered at 2x/3x and
area-averaged down).

Usage: .venv/bin/python tools/bench_sim.py [--frames 90] [--skip-run]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench_render(width: int, height: int, frames: int, supersample: int = 1
                 ) -> dict[str, float]:
    from dvs_hw_sapien_rig.rig import SapienConfig, SapienRig

    from dvs_hw.types import JointRates

    rig = SapienRig(SapienConfig(width=width, height=height, supersample=supersample))
    t0 = time.perf_counter()
    rig.configure()
    t_conf = time.perf_counter() - t0
    rig.advance_to(0.0)
    t0 = time.perf_counter()
    rig.capture()
    t_first = time.perf_counter() - t0
    rig.joints.command(JointRates(0.05, 0.02))  # the view changes from frame to frame
    render, physics = [], []
    for k in range(1, frames + 1):
        t0 = time.perf_counter()
        rig.advance_to(k / 30.0)
        t1 = time.perf_counter()
        f = rig.capture()
        t2 = time.perf_counter()
        physics.append(t1 - t0)
        render.append(t2 - t1)
        assert f.image.shape == (height, width, 3)
    rig.close()
    r = np.asarray(render) * 1e3
    return {"width": width, "height": height, "supersample": supersample,
            "configure_s": t_conf, "first_frame_s": t_first,
            "render_ms_p50": float(np.median(r)), "render_ms_p90": float(np.percentile(r, 90)),
            "render_ms_mean": float(r.mean()),
            "physics_ms_per_tick": float(np.median(physics) * 1e3)}


def bench_run(duration: float) -> dict[str, float]:
    from dvs_hw.app import run_loop
    from dvs_hw.config import load_config

    with tempfile.TemporaryDirectory() as d:
        cfg = load_config(ROOT / "configs" / "sim.yaml", [
            f"loop.duration_s={duration}", f"record.path={d}/sim.mcap",
            f"record.summary={d}/sim.json", "record.snapshots=0", "loop.progress=false"])
        t0 = time.perf_counter()
        s = run_loop(cfg)
        wall = time.perf_counter() - t0
    return {"simulated_s": duration, "wall_s": wall, "realtime_factor": duration / wall,
            "ticks": s["ticks"], "exit": s["exit"]["code"],
            "capture_ms_p50": s["stage_ms"]["capture"]["p50"],
            "track_ms_p50": s["stage_ms"]["track"]["p50"],
            "centroid_error_px_max": s["tracking"]["centroid_error_px"]["max"],
            "lost": s["tracking"]["lost"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=90, help="frames per resolution")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the run")
    ap.add_argument("--skip-run", action="store_true", help="render numbers only")
    args = ap.parse_args(argv)

    from dvs_hw_sapien_rig.vulkan import probe

    device = probe()
    rows = [bench_render(w, h, args.frames) for w, h in ((160, 120), (320, 240), (640, 480))]
    # supersampling (anti-aliasing, tools/exp_fig4.py uses 3): its cost at 320x240
    rows += [bench_render(320, 240, args.frames, s) for s in (2, 3)]
    print(f"SAPIEN rig on {device} (LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}, "
          f"{os.cpu_count()} cores)")
    print(f"{'size':>12} {'render p50 ms':>14} {'p90 ms':>8} {'physics ms/tick':>16} "
          f"{'first frame s':>14}")
    for r in rows:
        ss = f" s{r['supersample']}" if r["supersample"] > 1 else "   "
        print(f"{r['width']:>4}x{r['height']:<4}{ss} {r['render_ms_p50']:>14.2f} "
              f"{r['render_ms_p90']:>8.2f} {r['physics_ms_per_tick']:>16.2f} "
              f"{r['first_frame_s']:>14.2f}")
    out: dict[str, object] = {"bench": "sim", "device": device, "render": rows}
    if not args.skip_run:
        run = bench_run(args.duration)
        out["run"] = run
        print(f"main job (configs/sim.yaml, {args.duration:g} s at 30 Hz, 320x240): wall "
              f"{run['wall_s']:.2f} s = {run['realtime_factor']:.2f}x real time; capture p50 "
              f"{run['capture_ms_p50']:.2f} ms, track p50 {run['track_ms_p50']:.2f} ms; max "
              f"centroid error {run['centroid_error_px_max']:.1f} px, lost {run['lost']}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

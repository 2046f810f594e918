#!/usr/bin/env python3
"""Serial PTU link benchmark through the pty emulators (paced at the line's baud rate).

1. Round trips: one speed command plus a position query (FLIR ``PSn PP TP``, Pelco speed frame
   plus 0x51/0x53), back to back, per second and their latency, at each baud rate.
2. Latency the serial path adds: from ``actuator.command(rates)`` to the emulated unit handing
   the new rate to the joints, for the I/O-thread and synchronous modes.
3. Time to fault: a FLIR unit that goes silent mid-run (emulator ``silence``), from the fault
   injection until the actuator has counted the fault and attempted its halt, at the default
   ``timeout_s`` and ``retries``.

Prints a table and one JSON line ``{"bench": "serial", ...}``.
Usage: ``.venv/bin/python tools/bench_serial.py [--seconds 2] [--trials 60]``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from typing import Any

import numpy as np
from dvs_hw_serial_ptu.emulator import EmulatorServer, FlirUnit, PelcoUnit
from dvs_hw_serial_ptu.flir import FlirPtu, FlirPtuConfig
from dvs_hw_serial_ptu.pelco import PelcoD, PelcoDConfig

from dvs_hw.context import BuildContext
from dvs_hw.types import JointLimits, JointRates, JointState


def _quiet() -> BuildContext:
    return BuildContext(emit=lambda k, m, d: None)


def _pct(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean())}


def round_trips_flir(baud: int, seconds: float) -> dict[str, Any]:
    with EmulatorServer(FlirUnit(banner=False), baud=baud) as srv:
        a = FlirPtu(FlirPtuConfig(port=srv.url, baud=baud, io="sync", sync_quiet_s=0.05), _quiet())
        a.configure()
        lat = []
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            n = 100 + (i % 2)  # a new speed every time: the command is really sent
            t0 = time.perf_counter()
            vals = a.transact([f"PS{n}", "PP", "TP"])
            lat.append(time.perf_counter() - t0)
            assert len(vals) == 3
            i += 1
        tx, rx = len("PS100 PP TP "), len("*\r\n") + 2 * len("* 0\r\n")
        a.close()
    return {"protocol": "flir", "baud": baud, "round_trips_per_s": len(lat) / sum(lat),
            "wire_ms": (tx + rx) * 10 / baud * 1e3, **_pct(lat)}


def round_trips_pelco(baud: int, seconds: float) -> dict[str, Any]:
    with EmulatorServer(PelcoUnit(), baud=baud) as srv:
        a = PelcoD(PelcoDConfig(port=srv.url, baud=baud, io="sync"), _quiet())
        a.configure()
        lat = []
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            a.send(a.frame(0, 0x04, 10 + i % 2, 0), "MOVE")
            a.read_position()
            lat.append(time.perf_counter() - t0)
            i += 1
        a.close()
    return {"protocol": "pelco", "baud": baud, "round_trips_per_s": len(lat) / sum(lat),
            "wire_ms": (7 + 14 + 14) * 10 / baud * 1e3, **_pct(lat)}


class RecordingJoints:
    """Joints that note when each new rate arrives from the emulator."""

    def __init__(self) -> None:
        self.limits = JointLimits(-3.0, 3.0, -1.0, 1.0, 3.0, 3.0)
        self.arrived: dict[float, float] = {}
        self.cv = threading.Condition()

    def command(self, rates: JointRates) -> None:
        with self.cv:
            self.arrived.setdefault(round(rates.pan, 4), time.perf_counter())
            self.cv.notify_all()

    def state(self) -> JointState:
        return JointState(0.0, 0.0)


def added_latency(baud: int, io: str, trials: int) -> dict[str, Any]:
    joints = RecordingJoints()
    with EmulatorServer(FlirUnit(banner=False, joints=joints), baud=baud) as srv:
        a = FlirPtu(FlirPtuConfig(port=srv.url, baud=baud, io=io, poll_hz=30,
                                  sync_quiet_s=0.05), _quiet())
        a.activate()
        res = a.rad_per_pos(0)
        lat = []
        for i in range(trials):
            w = round((50 + 7 * i) * res, 6)  # a distinct whole number of positions/s
            key = round(round(w / res) * res, 4)
            t0 = time.perf_counter()
            a.command(JointRates(w, 0.0))
            with joints.cv:
                joints.cv.wait_for(lambda: key in joints.arrived, timeout=2.0)  # noqa: B023
            if key in joints.arrived:
                lat.append(joints.arrived[key] - t0)
            time.sleep(0.02 + (i % 5) * 0.003)  # vary the phase against the poll schedule
        a.close()
    return {"baud": baud, "io": io, "trials": len(lat), **_pct(lat)}


def time_to_fault(trials: int) -> dict[str, Any]:
    out = []
    for _ in range(trials):
        unit = FlirUnit(banner=False)
        with EmulatorServer(unit, baud=115200) as srv:
            a = FlirPtu(FlirPtuConfig(port=srv.url, baud=115200, io="thread", poll_hz=50,
                                      sync_quiet_s=0.05), _quiet())
            a.activate()
            a.command(JointRates(0.3, 0.0))
            time.sleep(0.2)
            unit.inject("silence", count=None)
            t0 = time.monotonic()
            while a.counters["faults"] == 0 and time.monotonic() - t0 < 10.0:
                time.sleep(0.002)
            out.append(time.monotonic() - t0)
            a.close()
    cfg = FlirPtuConfig(port="x")
    return {"timeout_s": cfg.timeout_s, "retries": cfg.retries, "trials": trials, **_pct(out)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per round-trip measurement")
    ap.add_argument("--trials", type=int, default=60, help="per latency measurement")
    args = ap.parse_args()

    rts = [round_trips_flir(b, args.seconds) for b in (9600, 115200)]
    rts += [round_trips_pelco(b, args.seconds) for b in (2400, 9600)]
    lats = [added_latency(b, io, args.trials) for b in (9600, 115200) for io in ("thread", "sync")]
    ttf = time_to_fault(5)

    print("command + position query round trips through the pty emulator (paced at the baud)")
    print(f"{'protocol':<9}{'baud':>8}{'trips/s':>10}{'p50 ms':>9}{'p99 ms':>9}{'wire ms':>9}")
    for r in rts:
        print(f"{r['protocol']:<9}{r['baud']:>8}{r['round_trips_per_s']:>10.1f}"
              f"{r['p50_ms']:>9.2f}{r['p99_ms']:>9.2f}{r['wire_ms']:>9.2f}")
    print("\nlatency the serial path adds: command() -> new rate at the emulated joints (FLIR)")
    print(f"{'baud':>8}{'io':>8}{'p50 ms':>9}{'p99 ms':>9}{'mean ms':>9}")
    for r in lats:
        print(f"{r['baud']:>8}{r['io']:>8}{r['p50_ms']:>9.2f}{r['p99_ms']:>9.2f}"
              f"{r['mean_ms']:>9.2f}")
    print(f"\nsilent FLIR unit -> fault counted, halt attempted (timeout_s "
          f"{ttf['timeout_s']:g}, retries {ttf['retries']}, {ttf['trials']} trials): p50 "
          f"{ttf['p50_ms']:.0f} ms, p99 {ttf['p99_ms']:.0f} ms")
    target = next(r for r in rts if r["protocol"] == "flir" and r["baud"] == 115200)
    print(json.dumps({"bench": "serial", "round_trips": rts, "added_latency": lats,
                      "time_to_fault": ttf,
                      "target_115200_hz": 100, "meets_target":
                      target["round_trips_per_s"] >= 100}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

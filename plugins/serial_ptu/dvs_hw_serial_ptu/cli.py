"""``dvs-hw ptu-emulator`` and ``dvs-hw ptu-probe`` (entry-point group ``dvs_hw.commands``).

``ptu-emulator`` serves an emulated unit and prints one line ``PORT <path or socket:// URL>``
when ready, then serves until SIGTERM/SIGINT. ``ptu-probe`` is what a user runs first on a new
unit: connect, sync, print what was learnt, and with ``--move`` a short safe motion on each axis
with the measured speed; exit 0 only when the unit behaved.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from typing import Any

from dvs_hw.context import BuildContext
from dvs_hw.interfaces import DeviceError
from dvs_hw.types import JointRates

from .common import SerialPtuBase
from .emulator import EmulatorServer, FlirUnit, PelcoUnit, Unit, parse_faults

DEFAULT_BAUD = {"flir": 9600, "pelco": 2400}


def register_emulator(sub: Any) -> None:
    p = sub.add_parser("ptu-emulator", help="serve an emulated FLIR PTU or Pelco-D unit on a "
                       "pseudo-terminal or TCP socket (prints `PORT <url>` when ready)")
    p.add_argument("--protocol", choices=("flir", "pelco"), required=True)
    p.add_argument("--tcp", type=int, metavar="PORT", default=None,
                   help="serve socket://127.0.0.1:PORT instead of a pty (0: any free port)")
    p.add_argument("--baud", type=int, default=None,
                   help="line rate the output is paced at (default 9600 FLIR, 2400 Pelco; "
                   "0: unpaced); a pty client at another rate gets garbage")
    p.add_argument("--faults", default="", help="comma-separated KIND@N[xK][:ARG], KIND one "
                   "of silence, garbage, error, delay, limit, disconnect; N counts commands "
                   "(e.g. 'garbage@20,delay@30:0.5,silence@100x*')")
    p.add_argument("--terse", action="store_true", help="FLIR: terse feedback at power-up")
    p.add_argument("--no-echo", action="store_true", help="FLIR: echo off at power-up")
    p.add_argument("--no-banner", action="store_true", help="FLIR: no banner/reset text")
    p.add_argument("--reset-s", type=float, default=0.3, help="FLIR: power-up reset time")
    p.add_argument("--resolution", type=float, default=185.1428,
                   help="FLIR: arc-seconds per position")
    p.add_argument("--address", type=int, default=1, help="Pelco: receiver address")
    p.add_argument("--ack", action="store_true", help="Pelco: ACK every command")
    p.add_argument("--rate-max", type=float, default=1.0, help="Pelco: rad/s at speed 0x3F")
    p.set_defaults(func=_emulator_main)


def build_unit(args: argparse.Namespace) -> Unit:
    faults = parse_faults(args.faults) if args.faults else []
    if args.protocol == "flir":
        return FlirUnit(pan_res=args.resolution, echo=not args.no_echo, verbose=not args.terse,
                        banner=not args.no_banner, reset_s=args.reset_s, faults=faults)
    return PelcoUnit(address=args.address, ack=args.ack, rate_max=args.rate_max, faults=faults)


def _emulator_main(args: argparse.Namespace) -> int:
    try:
        unit = build_unit(args)
    except ValueError as e:
        print(f"ptu-emulator: {e}", file=sys.stderr)
        return 2
    baud = DEFAULT_BAUD[args.protocol] if args.baud is None else args.baud
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, lambda *_: stop.set())
    try:
        srv = EmulatorServer(unit, baud=baud, tcp_port=args.tcp).start()
    except OSError as e:
        print(f"ptu-emulator: cannot serve: {e}", file=sys.stderr)
        return 1
    print(f"PORT {srv.url}", flush=True)
    try:
        while not stop.wait(0.1):
            if srv.disconnected.is_set() and args.tcp is None:
                print("ptu-emulator: injected disconnect: the device is gone", file=sys.stderr)
                break
    finally:
        srv.stop()
    return 0


# --------------------------------------------------------------------------------------------

def register_probe(sub: Any) -> None:
    p = sub.add_parser("ptu-probe", help="connect to a serial pan-tilt unit, print what it "
                       "reports and, with --move, check each axis moves at the commanded speed")
    p.add_argument("--protocol", choices=("flir", "pelco"), required=True)
    p.add_argument("--port", required=True, help="device path or pyserial URL")
    p.add_argument("--baud", type=int, default=None)
    p.add_argument("--address", type=int, default=1, help="Pelco: receiver address")
    p.add_argument("--rad-s-per-step", type=float, default=None,
                   help="Pelco: calibrated rad/s per speed step")
    p.add_argument("--timeout", type=float, default=0.5, help="reply timeout beyond wire time")
    p.add_argument("--move", action="store_true", help="a short, slow motion on each axis")
    p.add_argument("--rate", type=float, default=0.2, help="rad/s for --move")
    p.add_argument("--seconds", type=float, default=1.0, help="duration of each --move leg")
    p.add_argument("--tolerance", type=float, default=0.25,
                   help="allowed relative speed error for --move to pass")
    p.set_defaults(func=_probe_main)


def make_actuator(args: argparse.Namespace, ctx: BuildContext) -> SerialPtuBase:
    baud = args.baud or DEFAULT_BAUD[args.protocol]
    poll_hz = min(20.0, 0.8 * baud / 10.0 / (24 if args.protocol == "flir" else 28))
    if args.protocol == "flir":
        from .flir import FlirPtu, FlirPtuConfig

        return FlirPtu(FlirPtuConfig(port=args.port, baud=baud, timeout_s=args.timeout,
                                     io="thread", poll_hz=poll_hz), ctx)
    from .pelco import PelcoD, PelcoDConfig

    kw: dict[str, Any] = {}
    if args.rad_s_per_step:
        kw["rad_s_per_step"] = args.rad_s_per_step
    return PelcoD(PelcoDConfig(port=args.port, baud=baud, timeout_s=args.timeout,
                               address=args.address, io="thread", poll_hz=poll_hz, **kw), ctx)


def _deg(x: float) -> str:
    return f"{math.degrees(x):+.2f} deg"


def _measure(act: SerialPtuBase, axis: int, rate: float, seconds: float) -> float | None:
    """Command ``rate`` on one axis for ``seconds``; the slope of the polled positions (rad/s)
    after the first third (acceleration), None without feedback."""
    cmd = JointRates(rate, 0.0) if axis == 0 else JointRates(0.0, rate)
    samples: list[tuple[float, float]] = []
    t0 = time.monotonic()
    act.command(cmd)
    last = None
    while time.monotonic() - t0 < seconds:
        st = act.state()
        if st.stamp_ns != last:
            last = st.stamp_ns
            samples.append((st.stamp_ns * 1e-9, st.position()[axis]))
        time.sleep(0.01)
    act.command(JointRates.zero())
    time.sleep(0.3)
    use = [s for s in samples if s[0] - samples[0][0] > seconds / 3] if samples else []
    if len(use) < 3:
        return None
    n = len(use)
    mt = sum(s[0] for s in use) / n
    mq = sum(s[1] for s in use) / n
    den = sum((s[0] - mt) ** 2 for s in use)
    return sum((s[0] - mt) * (s[1] - mq) for s in use) / den if den > 0 else None


def _probe_main(args: argparse.Namespace) -> int:
    from .pelco import PelcoD

    events: list[tuple[str, str]] = []

    def emit(kind: str, message: str, data: dict[str, Any]) -> None:
        events.append((kind, message))
        if kind in ("ptu_retry", "ptu_fault", "ptu_limit", "ptu_rate_budget", "ptu_blind"):
            print(f"  [{kind}] {message}")

    act = make_actuator(args, BuildContext(emit=emit))
    print(f"probing {args.protocol} unit on {args.port} at {act.cfg.baud} baud")
    try:
        act.configure()
    except DeviceError as e:
        print(f"FAIL: {e}")
        return 2
    ok = True
    try:
        lim = act.limits
        st = act.state()
        for k, v in getattr(act, "info", {}).items():
            if k != "power_up_text":
                print(f"  {k}: {v}")
        print(f"  pan  limits {_deg(lim.pan_min)} .. {_deg(lim.pan_max)}, "
              f"max rate {lim.pan_rate_max:.3f} rad/s")
        print(f"  tilt limits {_deg(lim.tilt_min)} .. {_deg(lim.tilt_max)}, "
              f"max rate {lim.tilt_rate_max:.3f} rad/s")
        print(f"  position pan {_deg(st.pan)}, tilt {_deg(st.tilt)}")
        b = act.budget
        print(f"  link: {b['update_bytes'] + b['poll_bytes']:.0f} bytes per update+poll = "
              f"{b['cycle_ms']:.1f} ms, at most {b['max_rate_hz']:.0f} Hz")
        if args.move:
            act.activate()
            for axis, name in ((0, "pan"), (1, "tilt")):
                q = act.state().position()[axis]
                lo, hi = (lim.pan_min, lim.pan_max) if axis == 0 else (lim.tilt_min,
                                                                        lim.tilt_max)
                room = max(hi - q, q - lo)
                direction = 1.0 if hi - q >= q - lo else -1.0
                rmax = lim.pan_rate_max if axis == 0 else lim.tilt_rate_max
                rate = min(args.rate, 0.5 * rmax, 0.4 * room / args.seconds)
                for sgn in (direction, -direction):  # out and back
                    meas = _measure(act, axis, sgn * rate, args.seconds)
                    if meas is None:
                        print(f"  {name}: commanded {sgn * rate:+.3f} rad/s, no position "
                              "feedback to measure")
                        continue
                    err = abs(meas - sgn * rate) / rate
                    good = err <= args.tolerance
                    ok &= good
                    print(f"  {name}: commanded {sgn * rate:+.3f} rad/s, measured {meas:+.3f} "
                          f"rad/s ({'ok' if good else 'WRONG'}, {100 * err:.0f}% off)")
                    if meas * sgn < 0:
                        print(f"    -> it turned the other way: set actuator.{name}_sign to "
                              f"{-getattr(act.cfg, name + '_sign')}")
                    if isinstance(act, PelcoD):  # speed bytes are the vendor's: calibrate
                        steps = act.speed_byte(abs(rate))
                        per = abs(meas) / steps
                        print(f"    -> speed byte {steps}: {per:.5f} rad/s per step (configured "
                              f"{act.cfg.rad_s_per_step:.5f}); set actuator.rad_s_per_step: "
                              f"{per:.5f}")
            act.deactivate()
            print("  halted")
        s = act.stats()
        print("  counters: " + ", ".join(f"{k}={s[k]}" for k in (
            "exchanges", "timeouts", "garbled", "unit_errors", "retries", "limit_events",
            "faults")))
        ok &= s["faults"] == 0
    except DeviceError as e:
        print(f"FAIL: {e}")
        ok = False
    finally:
        act.close()
    print("OK" if ok else "FAIL")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m dvs_hw_serial_ptu ptu-emulator|ptu-probe ...`` without the core CLI."""
    p = argparse.ArgumentParser(prog="dvs_hw_serial_ptu")
    sub = p.add_subparsers(dest="command", required=True)
    register_emulator(sub)
    register_probe(sub)
    args = p.parse_args(argv)
    return int(args.func(args))

"""``dvs-hw``: run, check, plugins, schema, gain; plugins add commands (``dvs_hw.commands``).

Exit codes: 0 done, 1 usage/other error, 2 invalid config or unknown plugin, 3 device or plugin
fault during a run, 4 safety abort, 130 SIGINT, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import logging
import sys
from collections.abc import Sequence
from typing import NoReturn

from . import registry
from .config import PLUGIN_SECTIONS, ConfigError, RunConfig, load_config

EXIT_CONFIG = 2


def _cmd_run(args: argparse.Namespace) -> int:
    from .app import format_summary, run_loop

    cfg = load_config(args.config, args.set)
    summary = run_loop(cfg, duration_s=args.duration, record_path=args.record,
                       summary_path=args.summary)
    print(format_summary(summary))
    if args.json:
        print(json.dumps(summary, default=str))
    return int(summary["exit"]["code"])


def _cmd_check(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.set)
    plugins = ", ".join(f"{s}={getattr(cfg, s).plugin}" for s in PLUGIN_SECTIONS
                        if getattr(cfg, s) is not None)
    print(f"{args.config}: OK ({plugins}; {cfg.loop.rate_hz:g} Hz, {cfg.controller.law} "
          f"k0={cfg.controller.k0})")
    return 0


def _cmd_plugins(args: argparse.Namespace) -> int:
    infos = registry.discover()
    if args.json:
        print(json.dumps([i.__dict__ for i in infos], indent=2))
        return 0
    w = max((len(i.name) for i in infos), default=4)
    print(f"{'kind':9} {'name':{w}} {'distribution':24} status")
    for i in infos:
        status = "ok" if i.ok else f"unavailable: {i.error}"
        print(f"{i.kind:9} {i.name:{w}} {i.distribution + ' ' + i.version:24} {status}")
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    out: dict[str, object] = {"run": RunConfig.model_json_schema()}
    for info in registry.discover():
        if info.ok:
            cls = registry.load(info.kind, info.name)
            out[f"{info.kind}.{info.name}"] = cls.Config.model_json_schema()
    print(json.dumps(out, indent=2))
    return 0


def _cmd_gain(args: argparse.Namespace) -> int:
    from .controller import k0_for_error_bound

    try:
        d = k0_for_error_bound(args.error_px, args.speed, args.z0, args.f, args.speed_z,
                               tuple(args.depths))
    except ValueError as e:
        print(f"dvs-hw gain: {e}", file=sys.stderr)
        return EXIT_CONFIG
    print(d.explain())
    if args.rate_hz:
        k_near = d.k0 * args.z0 / min(args.depths)
        print(f"at {args.rate_hz:g} Hz, K*dt at the nearest depth = {k_near / args.rate_hz:.3f} "
              "(keep well below 1)")
    return 0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return v


class _Parser(argparse.ArgumentParser):
    """Usage errors exit 1: argparse's own 2 means an invalid config here."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(1, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dvs-hw", description="Depth-invariant visual servoing "
                "for pan-tilt cameras")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run the servo loop from a config")
    r.add_argument("config")
    r.add_argument("--duration", type=_positive, help="stop after S seconds (overrides the "
                   "config)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. controller.k0=3.0 (repeatable)")
    r.add_argument("--record", help="MCAP record path (overrides record.path)")
    r.add_argument("--summary", help="summary JSON path (overrides record.summary)")
    r.add_argument("--json", action="store_true", help="also print the summary as JSON")
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("check", help="validate a config without touching hardware")
    c.add_argument("config")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    c.set_defaults(func=_cmd_check)

    pl = sub.add_parser("plugins", help="list installed plugins and their import status")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=_cmd_plugins)

    s = sub.add_parser("schema", help="print the JSON schema of the config and every plugin")
    s.set_defaults(func=_cmd_schema)

    g = sub.add_parser("gain", help="K0 from a required error radius and target speed bound")
    g.add_argument("--error-px", type=float, required=True, help="allowed centroid error (px)")
    g.add_argument("--speed", type=float, required=True, help="target speed bound across the "
                   "optical axis (m/s)")
    g.add_argument("--speed-z", type=float, default=0.0, help="speed bound along it (m/s)")
    g.add_argument("--z0", type=float, required=True, help="template distance (m)")
    g.add_argument("--f", type=float, required=True, help="focal length (px)")
    g.add_argument("--depths", type=_positive, nargs="+", default=[1.0, 3.0, 5.0])
    g.add_argument("--rate-hz", type=float, default=0.0)
    g.set_defaults(func=_cmd_gain)

    for ep in sorted(md.entry_points(group="dvs_hw.commands"), key=lambda e: e.name):
        try:
            ep.load()(sub)
        except Exception as e:  # a broken plugin command must not break the CLI
            bad = sub.add_parser(ep.name, help=f"(unavailable: {type(e).__name__}: {e})")
            bad.set_defaults(func=lambda a, e=e, n=ep.name: _unavailable(n, e))
    return p


def _unavailable(name: str, e: Exception) -> int:
    print(f"dvs-hw {name}: this command's plugin failed to load: {type(e).__name__}: {e}",
          file=sys.stderr)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (ConfigError, registry.PluginError) as e:
        print(f"dvs-hw: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())

"""``dvs-hw ptu-emulator`` as a separate process and ``dvs-hw ptu-probe`` against it."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest
from dvs_hw_serial_ptu.cli import main


@contextlib.contextmanager
def emulator(*args: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    p = subprocess.Popen([sys.executable, "-m", "dvs_hw_serial_ptu", "ptu-emulator", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()  # blocks until ready (or the process dies: '')
        assert line.startswith("PORT "), (line, p.stderr.read() if p.poll() is not None else "")
        yield p, line.split(None, 1)[1].strip()
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_emulator_process_serves_a_pty_and_stops_on_sigterm(capsys):
    with emulator("--protocol", "flir", "--baud", "115200") as (p, port):
        assert port.startswith("/dev/")
        rc = main(["ptu-probe", "--protocol", "flir", "--port", port, "--baud", "115200",
                   "--move", "--seconds", "0.6"])
        out = capsys.readouterr().out
        assert rc == 0, out
        assert "185.1428" in out and "-3090" in out and "halted" in out
        assert out.count("(ok,") == 4  # pan and tilt, out and back, at the commanded speed
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=5) == 0


def test_probe_fails_on_a_unit_that_misbehaves(capsys):
    with emulator("--protocol", "flir", "--baud", "115200", "--faults", "silence@0x*") as (_, port):
        rc = main(["ptu-probe", "--protocol", "flir", "--port", port, "--baud", "115200",
                   "--timeout", "0.1"])
        assert rc == 2
        assert "does not answer" in capsys.readouterr().out


def test_pelco_emulator_over_tcp_and_probe(capsys):
    with emulator("--protocol", "pelco", "--tcp", "0", "--baud", "9600") as (_, port):
        assert port.startswith("socket://127.0.0.1:")
        rc = main(["ptu-probe", "--protocol", "pelco", "--port", port, "--baud", "9600",
                   "--rad-s-per-step", str(1 / 63)])
        out = capsys.readouterr().out
        assert rc == 0, out
        assert "feedback: query" in out


def test_bad_fault_spec_is_a_usage_error(capsys):
    assert main(["ptu-emulator", "--protocol", "flir", "--faults", "meltdown@1"]) == 2
    assert "KIND@N" in capsys.readouterr().err


def test_commands_are_registered_with_the_core_cli():
    cli = pytest.importorskip("dvs_hw.cli")
    args = cli.build_parser().parse_args(["ptu-probe", "--protocol", "pelco", "--port", "x"])
    assert args.protocol == "pelco" and callable(args.func)
    args = cli.build_parser().parse_args(["ptu-emulator", "--protocol", "flir", "--tcp", "0"])
    assert args.tcp == 0


def test_pelco_probe_move_measures_the_speed_step_to_calibrate(capsys):
    """A unit whose 0x3F is 0.63 rad/s (0.01 rad/s per step) probed with a wrong calibration
    (1/63 rad/s per step): the probe flags the speeds WRONG and prints the value to set."""
    with emulator("--protocol", "pelco", "--tcp", "0", "--baud", "9600",
                  "--rate-max", "0.63") as (_, port):
        rc = main(["ptu-probe", "--protocol", "pelco", "--port", port, "--baud", "9600",
                   "--rad-s-per-step", str(1 / 63), "--move", "--seconds", "1.0"])
        out = capsys.readouterr().out
    assert rc == 1, out  # the measured speeds are off by the calibration
    import re

    per = [float(x) for x in re.findall(r"set actuator\.rad_s_per_step: ([\d.]+)", out)]
    assert len(per) == 4, out  # pan and tilt, out and back
    assert all(abs(p - 0.01) < 0.0015 for p in per), per
    assert "_sign" not in out  # directions are right

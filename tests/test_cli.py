"""The field-debug subcommands, as an operator types them."""

from __future__ import annotations

import subprocess
import sys

import pytest

from emir_console import protocol as p
from emir_console.cli import main
from emir_console.sim.options import (
    join_negative_values,
    parse_radio_latency,
    parse_start_offset,
    parse_vary_seed,
)
from tests.conftest import STATUS, FakeRobot


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        status = main(list(argv))
    except SystemExit as exc:  # argparse's own errors and --help
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["turn-off"], "#FF000001/"),
        (["stop"], "#00000000/"),
        (["move", "50", "-20"], "#0132ECE1/"),
        (["rotate", "-91", "50"], "#03D332F8/"),
        (["telemetry", "on"], "#100100EF/"),
        (["sensors", "off"], "#050000FB/"),
        (["set-max-speed", "0x32"], "#123200BC/"),
    ],
)
def test_packet_prints_the_bytes(capsys, argv, expected) -> None:
    status, out, err = run(capsys, "packet", *argv)
    assert (status, out.strip(), err) == (0, expected, "")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["move", "150", "0"], "speed = 150 % is out of range; allowed -100..100 %"),
        (["move", "50"], "takes 2 argument(s)"),
        (["beep", "loud"], "'loud' is not a whole number"),
        (["fly"], "invalid choice: 'fly'"),
    ],
)
def test_packet_bad_argument_exits_2_with_the_reason(capsys, argv, needle) -> None:
    status, out, err = run(capsys, "packet", *argv)
    assert status == 2 and out == ""
    assert needle in err


def test_decode_status_prints_every_field_with_units(capsys) -> None:
    status, out, _ = run(capsys, "decode", STATUS.decode())
    assert status == 0
    for needle in (
        "distance aa     17 cm",
        "battery         12.3 V",
        "mode            1 (move)",
        "path            3.09 cm",
        "azimuth         90 deg",
        "speed           +20 %",
    ):
        assert needle in out


def test_decode_command_packet(capsys) -> None:
    status, out, _ = run(capsys, "decode", "#0132ECE1/")
    assert status == 0
    assert "01 (move)" in out and "speed     50 %" in out and "rotation  -20 %" in out


def test_decode_malformed_says_exactly_what(capsys) -> None:
    status, _, err = run(capsys, "decode", "#0132ECE2/")
    assert status == 1 and "checksum is E2, expected E1" in err
    status, _, err = run(capsys, "decode", "#0132ECE2/", "--no-verify-checksum")
    assert status == 0


def test_every_subcommand_has_help(capsys) -> None:
    for sub in ("packet", "decode", "ports", "monitor", "sim"):
        status, out, _ = run(capsys, sub, "--help")
        assert status == 0 and "usage: emir-console" in out


@pytest.mark.parametrize("sub", ["run", "sim"])
def test_run_and_sim_offer_vary_and_start_offset(capsys, sub: str) -> None:
    status, out, _ = run(capsys, sub, "--help")
    assert status == 0
    assert "--vary SEED" in out and "--start-offset GAP_CM,LATERAL_CM,HEADING_DEG" in out
    assert "--radio-latency MS" in out


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--start-offset", "-5,0,0"], ["--start-offset=-5,0,0"]),
        (["--start-offset", "5,0,0"], ["--start-offset", "5,0,0"]),
        (["--start-offset", "-.5,0,0"], ["--start-offset=-.5,0,0"]),
        (["--start-offset", "--vary", "1"], ["--start-offset", "--vary", "1"]),
        (["--seed", "-1", "--start-offset"], ["--seed", "-1", "--start-offset"]),
        (["--start-offset=-1,2,3", "--vary", "4"], ["--start-offset=-1,2,3", "--vary", "4"]),
    ],
)
def test_a_negative_start_offset_needs_no_equals_sign(argv, expected) -> None:
    assert join_negative_values(argv) == expected


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (None, {}),
        (
            " -2.5, 3 ,10",
            {
                "start_gap_error_cm": -2.5,
                "start_lateral_error_cm": 3.0,
                "start_heading_error_deg": 10.0,
            },
        ),
    ],
)
def test_start_offset_values(text, expected) -> None:
    assert parse_start_offset(text) == expected
    assert parse_vary_seed(None) is None and parse_vary_seed(" 12 ") == 12


def test_ports_lists_or_advises(capsys, monkeypatch) -> None:
    from types import SimpleNamespace

    from emir_console import cli

    monkeypatch.setattr(cli, "list_ports", lambda: [])
    status, out, _ = run(capsys, "ports")
    assert status == 0
    assert "bluetoothctl paired-devices" in out and "rfcomm bind" in out  # what to check
    ports = [
        SimpleNamespace(device="/dev/rfcomm0", description="eMIR red", hwid="n/a"),
        SimpleNamespace(device="/dev/ttyUSB0", description="", hwid="USB VID:PID=0403:6001"),
    ]
    monkeypatch.setattr(cli, "list_ports", lambda: ports)
    status, out, _ = run(capsys, "ports")
    assert status == 0
    assert out.splitlines() == [
        "/dev/rfcomm0  eMIR red",
        "/dev/ttyUSB0  -  [USB VID:PID=0403:6001]",
    ]


def test_monitor_prints_packets_and_stats_and_sends_no_motion() -> None:
    robot = FakeRobot()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "emir_console.cli", "monitor", robot.url, "--duration", "1.5"],
            capture_output=True,
            text=True,
            timeout=20,
        )
    finally:
        robot.close()
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any("IR  17  18  19  40  41  80 cm  12.3 V" in line for line in lines)
    assert any("pkt/s" in line and "connected" in line for line in lines)
    # Only telemetry-on went to the robot: no move, translate, rotate or stop.
    frames = p.FrameParser().feed(robot.received)
    assert {f.name for f in frames} == {"telemetry"}


def test_monitor_missing_port_fails_before_connecting(capsys) -> None:
    status, _, err = run(capsys, "monitor", "/dev/rfcomm-typo")
    assert status == 1
    assert "no such port '/dev/rfcomm-typo'" in err


def test_a_closed_pipe_ends_run_quietly(tmp_path) -> None:
    """Regression: ``emir-console run … | head`` ended in a BrokenPipe traceback."""
    import subprocess
    import sys

    course = tmp_path / "course.csv"
    course.write_text("t,x,y\n0,0,20\n1,0,0\n", encoding="utf-8")
    proc = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "run", "--headless", "--script", str(course)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before the summary is printed
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0
    assert b"Traceback" not in err and b"BrokenPipe" not in err


def test_radio_latency_values() -> None:
    assert parse_radio_latency(None) is None
    assert parse_radio_latency(" 30 ") == 0.03 and parse_radio_latency("0") == 0.0
    for bad, why in (("-5", "out of range"), ("1500", "out of range"), ("nan", "out of range")):
        with pytest.raises(ValueError, match=why):
            parse_radio_latency(bad)


def test_radio_latency_applies_only_where_a_radio_is_simulated(tmp_path, capsys) -> None:
    status, _, err = run(capsys, "calibrate", "--radio-latency", "30")
    assert status == 2 and "--radio-latency does not apply to calibrate" in err
    ports = ("--port", "red=/dev/rfcomm40", "--port", "blue=/dev/rfcomm41")
    status, _, err = run(capsys, "calibrate", *ports, "--radio-latency", "30")
    assert status == 2 and "--radio-latency applies only to simulated robots" in err
    script = tmp_path / "s.csv"
    script.write_text("t,x,y\n0,0,0\n1,0,0\n", encoding="utf-8")
    status, _, err = run(
        capsys, "run", "--headless", "--script", str(script), "--port", "red=/dev/null",
        "--radio-latency", "30",
    )  # fmt: skip
    assert status == 2 and "--radio-latency applies only to simulated robots" in err

"""Serving simulated robots in real time: socket:// and pty end to end with pyserial."""

from __future__ import annotations

import argparse
import io
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import types
from collections.abc import Iterator

import pytest
import serial

from emir_console import protocol as P
from emir_console.protocol import FrameParser, Mode, Telemetry
from emir_console.sim import RobotParams, World
from emir_console.sim import command as sim_command
from emir_console.sim.command import build_world, configure_parser, run
from emir_console.sim.server import SimServer, SimServerError, serve_in_background
from emir_console.sim.variation import vary_params


@pytest.fixture
def server() -> Iterator[SimServer]:
    with SimServer(World(robots=("red", "blue"))) as srv:
        yield srv
    assert not srv.running


def status_frames(port: serial.SerialBase, seconds: float) -> list[Telemetry]:
    """Read and parse status for ``seconds`` of wall time."""
    parser = FrameParser()
    frames: list[Telemetry] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = port.read(256)
        frames += [f for f in parser.feed(data) if isinstance(f, Telemetry)]
    return frames


def test_socket_end_to_end(server: SimServer) -> None:
    urls = server.urls
    assert set(urls) == {"red", "blue"}
    assert all(u.startswith("socket://127.0.0.1:") for u in urls.values())
    with serial.serial_for_url(urls["red"], timeout=0.05) as port:
        port.write(P.telemetry(True) + P.move(60, 0))
        frames = status_frames(port, 0.6)
        port.write(P.move(60, 0))
        frames += status_frames(port, 0.5)
    assert 7 <= len(frames) <= 13  # 10 Hz in real time
    assert frames[-1].mode == Mode.MOVE and frames[-1].speed_pct > 20
    assert server.commands_received("red") == 3
    assert server.commands_received("blue") == 0
    with server.lock:
        assert server.world.pose("red").x_m > 0.05


def test_client_can_reconnect_and_a_second_client_is_refused(server: SimServer) -> None:
    url = server.urls["blue"]
    first = serial.serial_for_url(url, timeout=0.05)
    first.write(P.telemetry(True))
    assert status_frames(first, 0.3)
    host, port = url.removeprefix("socket://").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=1) as intruder:
        intruder.settimeout(1.0)
        assert intruder.recv(100) == b""  # closed at once: one client per robot
    first.close()
    deadline = time.monotonic() + 5.0  # the server notices the close on its own time
    attempts = 0
    while True:
        attempts += 1
        with serial.serial_for_url(url, timeout=0.05) as second:
            second.write(P.stop())
            if status_frames(second, 0.3):  # the robot streams to the new client
                break
        assert time.monotonic() < deadline, "the robot never served a second client"
    # The first client's stop, then each new client's (one refused while the first lingered
    # may be lost with its connection).
    assert 2 <= server.commands_received("blue") <= 1 + attempts


def test_pty_end_to_end() -> None:
    with SimServer(World(robots=("red",)), pty=True) as srv:
        path = srv.urls["red"]
        assert path.startswith("/dev/")
        with serial.serial_for_url(path, baudrate=57600, timeout=0.05) as port:
            port.write(P.telemetry(True) + P.move(40, 10))
            frames = status_frames(port, 0.5)
        assert len(frames) >= 3 and frames[-1].mode == Mode.MOVE
        with serial.Serial(path, timeout=0.05) as again:  # reopen: still served
            again.write(P.stop())
            assert status_frames(again, 0.3)
        assert srv.commands_received("red") == 3


def test_non_loopback_host_is_refused() -> None:
    with pytest.raises(SimServerError, match="allow-remote"):
        SimServer(World(), host="192.0.2.1").start()


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        with pytest.raises(SimServerError, match=f"port {port} .*already in use"):
            SimServer(World(robots=("red",)), base_port=port).start()


def test_base_port_gives_consecutive_ports() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    base = probe.getsockname()[1]
    probe.close()
    try:
        srv = SimServer(World(robots=("red", "blue")), base_port=base).start()
    except SimServerError:
        pytest.skip("the neighbouring port is taken on this machine")
    with srv:
        assert srv.urls == {
            "red": f"socket://127.0.0.1:{base}",
            "blue": f"socket://127.0.0.1:{base + 1}",
        }


def test_serve_in_background_for_the_console() -> None:
    srv = serve_in_background(robots=("red", "yellow"))
    try:
        with serial.serial_for_url(srv.urls["yellow"], timeout=0.05) as port:
            port.write(P.telemetry(True))
            assert status_frames(port, 0.3)
    finally:
        srv.stop()
    assert not srv.running


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("--robots", "red,pi*nk"), "robot name 'pi*nk' is not"),
        (("--robots", "red,red"), "robot 'red' is named twice"),
        (("--host", "192.0.2.1"), "--allow-remote"),
        (("--rate", "0"), "--rate 0"),
        (("--vary", "1e3"), "--vary '1e3' is not a seed; give a whole number >= 0"),
        (("--start-offset", "1,2"), "--start-offset '1,2': expected GAP_CM,LATERAL_CM,HEADING_DEG"),
        (("--start-offset=-30,0,0",), "use a gap offset above -17"),
    ],
)
def test_sim_command_rejects_bad_values(argv: tuple[str, ...], message: str) -> None:
    out, err = io.StringIO(), io.StringIO()
    assert run(parse("--port", "0", *argv), out=out, err=err) == 2
    assert message in err.getvalue()
    assert err.getvalue().count("\n") == 1 and out.getvalue() == ""


def test_sim_command_builds_varied_offset_robots() -> None:
    world = build_world(
        parse("--robots", "red,blue,yellow", "--vary", "9", "--start-offset=2,-3,4")
    )
    assert world.config.vary_seed == 9
    varied = vary_params(9, ("red", "blue", "yellow"))
    assert [world.params(n) for n in world.names] == [varied[n] for n in world.names]
    assert world.config.start_gap_error_cm == 2.0
    assert world.config.start_lateral_error_cm == -3.0
    assert world.config.start_heading_error_deg == 4.0
    nominal = build_world(parse())
    assert nominal.config.vary_seed is None and nominal.params("red") == RobotParams()
    assert nominal.config.start_gap_error_cm == 0.0


def test_sim_command_says_how_the_plants_vary_on_stderr(monkeypatch) -> None:
    class Server:
        running = True
        urls = {"red": "socket://127.0.0.1:1", "blue": "socket://127.0.0.1:2"}

        def __init__(self, *args, **kwargs) -> None:
            pass

        def start(self) -> Server:
            return self

        def stop(self) -> None:
            pass

    monkeypatch.setattr(sim_command, "SimServer", Server)
    stopped = threading.Event()
    stopped.set()  # as if Ctrl-C came at once
    monkeypatch.setattr(
        sim_command,
        "threading",
        types.SimpleNamespace(
            Event=lambda: stopped,
            current_thread=threading.current_thread,
            main_thread=threading.main_thread,
        ),
    )
    out, err = io.StringIO(), io.StringIO()
    assert run(parse("--port", "0", "--vary", "4"), out=out, err=err) == 0
    lines = err.getvalue().splitlines()
    assert [line.split(" plant ")[0] for line in lines] == [
        "emir-console sim: red",
        "emir-console sim: blue",
    ]
    assert "lag " in lines[0] and "mismatch " in lines[1]
    assert out.getvalue().splitlines()[:2] == [
        "red socket://127.0.0.1:1",
        "blue socket://127.0.0.1:2",
    ]


def test_sim_command_serves_until_sigint() -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "emir_console.sim.command",
            "--port",
            "0",
            "--robots",
            "red,blue,yellow",
            "--short-status",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline().split() for _ in range(3)]
        assert [name for name, _ in lines] == ["red", "blue", "yellow"]
        urls = dict(lines)
        with serial.serial_for_url(urls["blue"], timeout=0.05) as port:
            port.write(P.telemetry(True) + P.beep(2))
            frames = status_frames(port, 0.3)
        assert frames and not frames[-1].long_form
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "blue: 2 commands received" in out
    assert "red: 0 commands received" in out

"""Fault injection while a formation is driving: the robots end up stopped, the
operator is told, nothing recorded is lost, and the console stays responsive.

The robots are the simulator served on loopback TCP; between each robot and
the console sits a FaultProxy (the radio), and the console is the real
Session: RobotLink, ControlLoop, Recorder. Every test asserts on what the
simulated robots actually do.
"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import pytest

from emir_console import control
from emir_console.formation import FormationMode
from emir_console.link import LinkState
from emir_console.session import Session, SessionOptions
from emir_console.sim.server import SimServer
from emir_console.sim.world import World, WorldConfig
from tests.conftest import wait_for as _wait_for
from tests.faults import FaultProxy


def wait_for(condition, timeout_s: float = 5.0) -> bool:
    return _wait_for(condition, timeout_s, 0.02)


@dataclass
class Field:
    server: SimServer
    proxies: dict[str, FaultProxy]
    session: Session
    log_path: object

    def moving(self, name: str) -> bool:
        with self.server.lock:
            speeds = self.server.world.firmware(name).measured_speeds_pct()
        return max(abs(s) for s in speeds) > 1.0

    def stops_received(self, name: str) -> int:
        with self.server.lock:
            return self.server.world.firmware(name).commands_received["stop"]

    @property
    def snap(self) -> control.LoopSnapshot:
        return self.session.loop.snapshot

    def drive_in_formation(self, speed_steps: int = 3) -> None:
        loop = self.session.loop
        assert wait_for(lambda: loop.snapshot is not None and loop.snapshot.holding is None)
        loop.post(control.SetFormation(FormationMode.BEHIND))
        assert wait_for(lambda: loop.snapshot.formation is FormationMode.BEHIND)
        assert wait_for(lambda: loop.snapshot.armed)
        self.session.keyboard.step(dy=speed_steps)
        assert wait_for(lambda: self.moving("red") and self.moving("blue")), "never drove"

    def log_records(self) -> list[dict]:
        with open(self.log_path, encoding="utf-8") as handle:
            return [json.loads(line) for line in handle.read().splitlines() if line.strip()]

    def all_stopped_within(self, timeout_s: float) -> bool:
        return wait_for(lambda: not self.moving("red") and not self.moving("blue"), timeout_s)

    def responsive(self) -> bool:
        seq = self.snap.seq
        return wait_for(lambda: self.snap.seq >= seq + 2, 2.0)

    def after_steps(self, steps: int) -> None:
        """Let the loop make ``steps`` more decisions (by its count, not the clock)."""
        seq = self.snap.seq
        assert wait_for(lambda: self.snap.seq >= seq + steps, 10.0), "the loop stalled"


@pytest.fixture
def field(tmp_path):
    world = World(WorldConfig(robots=("red", "blue"), seed=3))
    server = SimServer(world).start()
    proxies = {name: FaultProxy(url) for name, url in server.urls.items()}
    session = Session(
        SessionOptions(
            ports={name: proxy.url for name, proxy in proxies.items()},
            gamepad=False,
            log_dir=tmp_path,
            # The thesis controller: fixed behaviour, so these tests measure the
            # failsafes, not the tuning of the default controller.
            controller="thesis",
        )
    ).start()
    log_path = session.start_recording(tmp_path / "run.jsonl")
    try:
        yield Field(server, proxies, session, log_path)
    finally:
        session.shutdown()
        for proxy in proxies.values():
            proxy.close()
        server.stop()


def assert_log_complete_up_to(field: Field, fault_s: float) -> None:
    """Everything recorded until the fault is on disk already (the file is still open)."""
    records = field.log_records()
    steps = [r for r in records if r["type"] == "step"]
    telemetry = [r for r in records if r["type"] == "telemetry"]
    assert steps and steps[-1]["t"] >= fault_s
    assert any(r["t"] >= fault_s - 0.5 for r in telemetry)
    assert any(r["type"] == "event" and "formation broken" in r["message"] for r in records)


def test_follower_out_of_range_stops_everyone_until_the_operator_acts(field: Field) -> None:
    field.drive_in_formation()
    fault_s = time.monotonic()
    field.proxies["blue"].silent = True  # blue drives out of Bluetooth range
    assert field.all_stopped_within(2.0)  # red by the console, blue by its own watchdog
    assert wait_for(lambda: field.snap.broken and "blue" in field.snap.broken)
    assert field.responsive()
    assert_log_complete_up_to(field, fault_s)
    field.proxies["blue"].heal()  # back in range
    assert wait_for(
        lambda: (
            field.snap.robots[1].telemetry_age_s is not None
            and field.snap.robots[1].telemetry_age_s < 0.3
        ),
        6.0,
    )
    field.after_steps(5)
    assert field.snap.broken is not None  # no automatic resume
    assert not field.moving("red") and not field.moving("blue")
    field.session.loop.post(control.SetFormation(FormationMode.BEHIND))  # the operator re-arms
    assert wait_for(lambda: field.snap.broken is None)
    field.after_steps(3)
    assert not field.moving("red")  # the latched set-point was zeroed: a fresh key is needed
    field.session.keyboard.step(dy=2)
    assert wait_for(lambda: field.moving("red"), 3.0)


def test_leader_out_of_range_is_stopped_by_its_watchdog_and_the_follower_by_us(field):
    field.drive_in_formation()
    field.proxies["red"].silent = True
    assert field.all_stopped_within(2.0)
    assert wait_for(lambda: field.snap.broken and "red" in field.snap.broken)
    assert field.responsive()


def test_port_vanishes_and_comes_back(field: Field) -> None:
    field.drive_in_formation()
    fault_s = time.monotonic()
    field.proxies["blue"].hang_up(down_s=2.0)
    assert wait_for(lambda: field.snap.robots[1].link.state is not LinkState.CONNECTED, 2.0)
    assert field.all_stopped_within(2.0)
    assert "blue" in (field.snap.broken or "")
    assert field.responsive()
    assert_log_complete_up_to(field, fault_s)
    # It comes back by itself (reconnection with back-off), the formation does not.
    assert wait_for(lambda: field.snap.robots[1].link.state is LinkState.CONNECTED, 8.0)
    assert field.snap.robots[1].link.reconnects >= 1
    field.after_steps(4)
    assert field.snap.broken is not None and not field.moving("red")


def test_noisy_line_keeps_running_and_counts_what_it_drops(field: Field) -> None:
    field.drive_in_formation()
    field.proxies["blue"].noise = 0.004  # about one packet in seven damaged
    assert wait_for(
        lambda: field.snap.robots[1].link.bad_total > 0 and field.proxies["blue"].corrupted > 0,
        15.0,
    )
    stats = field.snap.robots[1].link
    assert stats.bad_total > 0 and field.proxies["blue"].corrupted > 0
    assert stats.frames_ok > 0 and field.snap.error is None
    assert field.responsive()
    # A line this noisy still carries enough: the formation is still driving.
    assert field.snap.broken is None and field.moving("red")
    field.proxies["blue"].noise = 0.2  # almost nothing gets through
    assert wait_for(lambda: field.snap.broken is not None, 5.0)
    assert field.all_stopped_within(2.0)


def test_exception_in_the_controller_stops_every_robot(field: Field, monkeypatch) -> None:
    field.drive_in_formation()

    def broken(_inputs):
        raise ZeroDivisionError("a bug in a controller")

    before = {name: field.stops_received(name) for name in ("red", "blue")}
    monkeypatch.setattr(field.session.loop._controllers[0], "step", broken)
    assert field.all_stopped_within(2.0)
    # Stop packets, which the robots' own 1 s watchdog would not have sent:
    assert wait_for(lambda: all(field.stops_received(n) > before[n] for n in before), 2.0)
    assert wait_for(lambda: field.snap is not None and field.snap.error is not None, 2.0)
    assert "a bug in a controller" in field.snap.error
    assert field.responsive()


def test_console_crash_still_stops_the_robots(field: Field, monkeypatch) -> None:
    """A crash in the UI: cmd_console's finally stops every robot it drove."""
    from emir_console import app as app_module
    from emir_console import cli

    urls = field.server.urls
    field.session.shutdown()  # this test runs its own console on the same robots
    field.proxies["red"].heal()

    class CrashingApp:
        def __init__(self, session) -> None:
            self.session = session

        def post_message(self, message) -> bool:
            return True

        def run(self) -> None:
            s = self.session
            if s.app_runs_loop:  # what the real app does, in its thread worker
                threading.Thread(target=s.loop.run, daemon=True).start()
            assert wait_for(lambda: s.loop.snapshot is not None and s.loop.snapshot.armed)
            s.keyboard.step(dy=3)
            assert wait_for(lambda: field.moving("red"))
            before.update({name: field.stops_received(name) for name in ("red", "blue")})
            raise RuntimeError("the UI fell over")

    before: dict[str, int] = {}

    monkeypatch.setattr(app_module, "make_app", lambda session, theme=None: CrashingApp(session))
    with pytest.raises(RuntimeError, match="the UI fell over"):
        cli.main(["--no-gamepad", "--port", f"red={urls['red']}", "--port", f"blue={urls['blue']}"])
    # cmd_console's own stops (the robots' 1 s watchdog sends no packet):
    assert all(field.stops_received(n) > before[n] for n in before), before
    assert field.all_stopped_within(2.0)


# ---------------------------------------------------------------- signals


def _spawn_console(urls: dict[str, str]):
    """The real console in a real terminal (a pty), as over SSH."""
    master, slave = pty.openpty()
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="100", LINES="30")
    env.pop("TEXTUAL", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "emir_console.cli",
            "--no-gamepad",
            "--theme",
            "textual-dark",
            "--port",
            f"red={urls['red']}",
            "--port",
            f"blue={urls['blue']}",
        ],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        start_new_session=True,
    )
    os.close(slave)
    return proc, master


def _read(master: int, seconds: float) -> bytes:
    import select

    out = b""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.05)
        if ready:
            try:
                out += os.read(master, 65536)
            except OSError:
                break
    return out


def _read_until(master: int, needle: bytes, timeout_s: float = 20.0) -> bytes:
    """Read the terminal until ``needle`` shows (a generous deadline, not a fixed wait)."""
    out = b""
    deadline = time.monotonic() + timeout_s
    while needle not in out and time.monotonic() < deadline:
        out += _read(master, 0.05)
    return out


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT])
def test_signal_stops_every_robot_and_exits(tmp_path, signum) -> None:
    world = World(WorldConfig(robots=("red", "blue"), seed=5))
    server = SimServer(world).start()
    proc = None
    try:
        proc, master = _spawn_console(server.urls)
        screen = _read_until(master, b"formation")
        assert b"formation" in screen, screen[-400:]
        os.write(master, b"b")
        assert b"behind" in _read_until(master, b"behind")
        os.write(master, b"\x1b[A\x1b[A\x1b[A")  # Up ×3: speed 30 %

        def moving(name: str) -> bool:
            with server.lock:
                return max(abs(s) for s in world.firmware(name).measured_speeds_pct()) > 1

        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not moving("red"):
            _read(master, 0.1)
        assert moving("red"), "the console never drove the leader"
        with server.lock:
            stops_before = [world.firmware(n).commands_received["stop"] for n in ("red", "blue")]
        sent = time.monotonic()
        proc.send_signal(signum)
        tail = b""
        while proc.poll() is None and time.monotonic() - sent < 15:
            tail += _read(master, 0.02)
        exit_s = time.monotonic() - sent
        assert proc.returncode is not None, f"the console did not exit in {exit_s:.1f} s"
        with server.lock:
            stops_after = [world.firmware(n).commands_received["stop"] for n in ("red", "blue")]
        # Stop packets, sent on the way out (the robots' own watchdog sends none).
        assert all(a > b for a, b in zip(stops_after, stops_before, strict=True))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and (moving("red") or moving("blue")):
            time.sleep(0.02)
        assert not moving("red") and not moving("blue")
        if signum != signal.SIGHUP:  # the terminal is still there: it must be left sane
            tail += _read(master, 0.3)
            assert b"\x1b[?1049l" in tail  # alternate screen left
            assert b"was sent stop" in tail
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        server.stop()

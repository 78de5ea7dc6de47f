"""The real RobotLink against served simulated robots, over socket:// and a pty.

The console's code path is the one it uses with a robot on /dev/rfcomm0; only
the far end is the simulator (``emir_console.sim.server``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from emir_console import protocol as P
from emir_console.link import LinkState, RobotLink
from emir_console.protocol import Mode
from emir_console.sim.server import SimServer, serve_in_background
from emir_console.sim.world import World
from tests.conftest import wait_for

RATE_WINDOW_FULL_S = 2.1
"""packets_per_s counts arrivals over a 2 s window; measure once it is full."""


def firmware_mode(server: SimServer, name: str) -> Mode:
    with server.lock:
        return server.world.firmware(name).mode


def stops_received(server: SimServer, name: str) -> int:
    with server.lock:
        return server.world.firmware(name).commands_received["stop"]


@pytest.fixture(params=["socket", "pty"])
def served(request: pytest.FixtureRequest) -> Iterator[SimServer]:
    server = serve_in_background(robots=("red",), pty=request.param == "pty")
    try:
        yield server
    finally:
        server.stop()
    assert not server.running


@pytest.fixture
def links() -> Iterator[list[RobotLink]]:
    """Links a test opens; closed (and their threads joined) whatever happens."""
    opened: list[RobotLink] = []
    yield opened
    for link in opened:
        link.close()
        assert link._thread is None or not link._thread.is_alive()


def test_telemetry_at_10_hz_commands_arrive_and_close_stops(
    served: SimServer, links: list[RobotLink]
) -> None:
    url = served.urls["red"]
    link = RobotLink(url, name="red").start()
    links.append(link)
    assert wait_for(lambda: link.latest() is not None, 2.0), link.stats().last_error
    first_arrival = link.latest()[1]
    before = served.commands_received("red")

    # Drive, with the heartbeat a console keeps, while the rate window fills.
    sent = 0
    while time.monotonic() < first_arrival + RATE_WINDOW_FULL_S:
        assert link.send(P.move(50, 0))
        sent += 1
        time.sleep(0.2)

    stats = link.stats()
    assert stats.state is LinkState.CONNECTED and stats.connected
    # The rate arithmetic is tested on a virtual clock (test_link.py); here, that real
    # 10 Hz status over a socket is counted, and never over-counted, on a busy machine.
    assert 3 <= stats.packets_per_s <= 13, stats
    assert stats.frames_ok >= 8
    assert stats.bad_total == 0 and stats.last_frame_error is None
    assert stats.telemetry_age_s is not None and stats.telemetry_age_s < 1.0
    assert stats.bytes_tx == (sent + 1) * 10  # telemetry on, then the moves
    # Every command reached the robot, and the robot reports that it drives.
    assert wait_for(lambda: served.commands_received("red") == before + sent, 5.0)
    telemetry, _ = link.latest()
    assert telemetry.mode == Mode.MOVE and telemetry.speed_pct > 10
    assert firmware_mode(served, "red") == Mode.MOVE

    link.close()
    assert link.state is LinkState.CLOSED
    assert link._thread is not None and not link._thread.is_alive()
    # close() sent stop: the robot stops now, not a second later by its own watchdog.
    assert wait_for(lambda: firmware_mode(served, "red") == Mode.STOPPED, 0.5)
    assert stops_received(served, "red") >= 1


def test_close_without_motion_sends_nothing_more(served: SimServer, links) -> None:
    link = RobotLink(served.urls["red"], name="red").start()
    links.append(link)
    assert wait_for(lambda: link.latest() is not None, 2.0)
    link.close()
    assert link.stats().bytes_tx == 10  # only "telemetry on": a monitor never moves a robot
    assert stops_received(served, "red") == 0


def test_socket_link_reconnects_after_a_server_restart(links: list[RobotLink]) -> None:
    world = World(robots=("red",))
    server = SimServer(world).start()
    port = int(server.urls["red"].rsplit(":", 1)[1])
    restarted: SimServer | None = None
    try:
        link = RobotLink(server.urls["red"], name="red").start()
        links.append(link)
        assert wait_for(lambda: link.latest() is not None, 2.0)

        server.stop()  # the robot goes away (switched off, out of range) ...
        assert wait_for(lambda: link.state is LinkState.RECONNECTING, 2.0)
        assert link.stats().reconnects >= 1
        assert link.stats().last_error
        assert not link.send(P.move(30, 0))  # nothing is sent into a dead link
        assert link.stats().tx_dropped >= 1

        restarted = SimServer(world, base_port=port).start()  # ... and comes back
        back_at = time.monotonic()
        assert wait_for(lambda: link.state is LinkState.CONNECTED, 3.0), link.stats()
        # Telemetry resumes: on reconnection the link asks for it again.
        assert wait_for(lambda: link.latest()[1] > back_at, 2.0)
        frames = link.stats().frames_ok
        assert wait_for(lambda: link.stats().frames_ok >= frames + 3, 1.0)
        assert link.send(P.move(30, 0))
        assert wait_for(lambda: firmware_mode(restarted, "red") == Mode.MOVE, 1.0)
        link.close()
        assert wait_for(lambda: firmware_mode(restarted, "red") == Mode.STOPPED, 0.5)
    finally:
        server.stop()
        if restarted is not None:
            restarted.stop()
    assert not server.running and (restarted is None or not restarted.running)


def test_pty_client_can_go_and_come_back(links: list[RobotLink]) -> None:
    server = serve_in_background(robots=("red",), pty=True)
    try:
        path = server.urls["red"]
        first = RobotLink(path, name="red").start()
        links.append(first)
        assert wait_for(lambda: first.latest() is not None, 2.0)
        assert first.send(P.move(40, 0))
        assert wait_for(lambda: firmware_mode(server, "red") == Mode.MOVE, 1.0)
        first.close()  # the console exits ...
        assert wait_for(lambda: firmware_mode(server, "red") == Mode.STOPPED, 0.5)

        second = RobotLink(path, name="red").start()  # ... and starts again
        links.append(second)
        opened_at = time.monotonic()
        assert wait_for(lambda: second.latest() is not None and second.latest()[1] > opened_at, 2.0)
        assert second.state is LinkState.CONNECTED
        assert second.send(P.move(40, 0))
        assert wait_for(lambda: firmware_mode(server, "red") == Mode.MOVE, 1.0)
        second.close()
        assert wait_for(lambda: firmware_mode(server, "red") == Mode.STOPPED, 0.5)
        assert stops_received(server, "red") >= 2
    finally:
        server.stop()
    assert not server.running

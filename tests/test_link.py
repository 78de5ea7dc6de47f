"""RobotLink over real pseudo-terminals, real TCP sockets and loop://."""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Iterator

import pytest
import serial

from emir_console import protocol as p
from emir_console.link import (
    LinkError,
    LinkState,
    PortBusyError,
    PortNotFoundError,
    PortPermissionError,
    RobotLink,
    classify_open_error,
    describe_ports,
    open_port,
)
from tests.conftest import STATUS, FakeRobot, wait_for


def read_available(fd: int, timeout_s: float = 1.0, until: bytes | None = None) -> bytes:
    data = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.05)
        if ready:
            try:
                data += os.read(fd, 4096)
            except OSError:
                break
            if until is not None and until in data:
                break
    return data


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    yield master, path
    for fd in (master, slave):
        with contextlib.suppress(OSError):  # the test may have closed it
            os.close(fd)


# ------------------------------------------------------------------ pty


def test_pty_link_reads_telemetry_and_sends(pty_pair) -> None:
    master, path = pty_pair
    with RobotLink(path, name="red") as link:
        # telemetry-on is sent on connect
        assert p.telemetry(True) in read_available(master, until=p.telemetry(True))
        os.write(master, b"noise" + STATUS[:12])
        os.write(master, STATUS[12:] + STATUS)
        assert wait_for(lambda: link.stats().frames_ok == 2)
        telemetry, _arrived = link.latest()
        assert telemetry.distances_cm == (17, 18, 19, 40, 41, 80)
        assert telemetry.battery_v == pytest.approx(12.3)
        assert link.telemetry_age_s() < 1.0
        assert link.send(p.move(30, 0))
        assert p.move(30, 0) in read_available(master, until=p.move(30, 0))
        stats = link.stats()
        assert stats.state is LinkState.CONNECTED
        assert stats.bad_frames["stray"] == 1
        assert stats.bytes_tx == 20 and stats.bytes_rx == len(STATUS) * 2 + 5
    # close() stops a robot this link moved
    assert p.stop() in read_available(master, until=p.stop())
    assert link.state is LinkState.CLOSED


def test_pty_far_end_vanishes(pty_pair) -> None:
    master, path = pty_pair
    link = RobotLink(path, silence_timeout_s=0, backoff_initial_s=0.05).start()
    try:
        os.write(master, STATUS)
        assert wait_for(lambda: link.stats().frames_ok == 1)
        os.close(master)
        assert wait_for(lambda: link.state is LinkState.RECONNECTING)
        assert not link.send(p.move(10, 0))
        stats = link.stats()
        assert stats.tx_dropped >= 1
        assert "read failed" in (stats.last_error or "") or "cannot open" in stats.last_error
    finally:
        started = time.monotonic()
        link.close()
        assert time.monotonic() - started < 1.0


def test_second_exclusive_open_is_busy(pty_pair) -> None:
    _master, path = pty_pair
    first = open_port(path)
    try:
        with pytest.raises(PortBusyError, match="another program holds it"):
            open_port(path)
        with pytest.raises(PortBusyError):
            RobotLink(path).start()
    finally:
        first.close()


def test_missing_device_lists_real_ports() -> None:
    with pytest.raises(PortNotFoundError) as info:
        RobotLink("/dev/rfcomm-typo").start()
    message = str(info.value)
    assert "'/dev/rfcomm-typo'" in message
    assert "ports here" in message or "rfcomm bind" in message


def test_missing_device_can_be_retried_instead() -> None:
    link = RobotLink("/dev/rfcomm-typo", backoff_initial_s=0.05).start(require_port=False)
    try:
        assert link.state is LinkState.RECONNECTING
        assert "no such port" in link.stats().last_error
    finally:
        link.close()


def test_permission_error_names_the_group(tmp_path) -> None:
    device = tmp_path / "ttyFAKE"
    device.write_text("")
    exc = serial.SerialException(errno.EACCES, f"could not open port {device}: denied")
    error = classify_open_error(str(device), exc)
    assert isinstance(error, PortPermissionError)
    assert "usermod -aG" in str(error) and "log in again" in str(error)


def test_describe_ports_says_what_to_check_when_none() -> None:
    assert "rfcomm bind" in describe_ports([])


# ------------------------------------------------------------------ socket


def test_socket_link_reconnects_when_far_end_comes_back(robot: FakeRobot) -> None:
    link = RobotLink(robot.url, backoff_initial_s=0.05, silence_timeout_s=0).start()
    try:
        assert wait_for(lambda: p.telemetry(True) in robot.received)
        assert wait_for(lambda: link.latest() is not None)
        robot.hang_up()
        assert wait_for(lambda: link.stats().reconnects >= 1)
        # The far end accepts again: the link is back and asks for telemetry again.
        robot.received = b""
        assert wait_for(lambda: link.state is LinkState.CONNECTED and robot.received != b"")
        assert p.telemetry(True) in robot.received
        assert link.send(p.beep(3))
        assert wait_for(lambda: p.beep(3) in robot.received)
    finally:
        link.close()


def test_silent_device_is_dropped_and_retried(robot: FakeRobot) -> None:
    robot.streaming = False
    link = RobotLink(robot.url, silence_timeout_s=0.3, backoff_initial_s=0.05).start()
    try:
        assert wait_for(lambda: link.stats().reconnects >= 1)
        assert "no status packet" in link.stats().last_error
        assert link.stats().telemetry_age_s is None
    finally:
        link.close()


def test_refused_connection_is_a_link_fault_not_a_crash() -> None:
    spare = socket.create_server(("127.0.0.1", 0))
    port = spare.getsockname()[1]
    spare.close()
    link = RobotLink(f"socket://127.0.0.1:{port}", backoff_initial_s=0.05).start()
    try:
        assert link.state is LinkState.RECONNECTING
        assert "cannot open" in link.stats().last_error
    finally:
        link.close()


# ------------------------------------------------------------------ loop


def test_loop_url_listener_sees_command_frames() -> None:
    seen: list[p.Frame] = []
    with RobotLink("loop://", on_connect=(), silence_timeout_s=0) as link:
        link.add_listener(lambda frame, _t: seen.append(frame))
        link.add_listener(lambda frame, _t: 1 / 0)  # a broken listener must not kill the link
        link.send(p.move(-50, 20))
        link.send(STATUS)
        assert wait_for(lambda: len(seen) == 2)
        assert isinstance(seen[0], p.CommandPacket) and seen[0].args() == (-50, 20)
        assert isinstance(seen[1], p.Telemetry)
        assert link.latest()[0] == seen[1]


def test_checksum_suspect_when_every_packet_fails() -> None:
    wrong = STATUS[:-3] + b"00/"
    with RobotLink("loop://", on_connect=(), silence_timeout_s=0) as link:
        for _ in range(6):
            link.send(wrong)
        assert wait_for(lambda: link.stats().bad_frames["bad_checksum"] == 6)
        assert link.stats().checksum_suspect
    with RobotLink("loop://", on_connect=(), silence_timeout_s=0, verify_checksum=False) as link:
        link.send(wrong)
        assert wait_for(lambda: link.latest() is not None)


def test_packet_rate_counts_a_window_and_restarts_on_reconnect() -> None:
    """The rate on a virtual clock: 10 Hz status reads 10/s once the 2 s window is full,
    reads the true rate before it is full, and counts from a reconnection afresh."""
    from emir_console import protocol
    from emir_console.link import RATE_WINDOW_S, Receiver

    now = [100.0]
    receiver = Receiver(clock=lambda: now[0])
    status = protocol.encode_status((80, 17, 17, 80, 80, 80), 12.3, 0, 0, 0, 0, 1)

    def arrive(seconds: float, hz: float) -> None:
        for _ in range(round(seconds * hz)):
            now[0] += 1 / hz
            receiver.feed(status)

    arrive(1.0, 10)
    assert receiver.packets_per_s(now[0]) == pytest.approx(10, abs=0.5)  # 1 s in: not 5
    arrive(3.0, 10)
    assert receiver.packets_per_s(now[0]) == pytest.approx(10, abs=0.5)
    arrive(RATE_WINDOW_S, 4)  # the line degrades to 4 Hz: the old packets leave the window
    assert receiver.packets_per_s(now[0]) == pytest.approx(4, abs=0.5)
    now[0] += 5.0  # down for 5 s, then reconnected
    receiver.restart_rate(now[0])
    assert receiver.packets_per_s(now[0]) == 0
    arrive(1.0, 10)  # counted from the reconnection, not over the 2 s it was down
    assert receiver.packets_per_s(now[0]) == pytest.approx(10, abs=0.5)


# ------------------------------------------------------------ reconnection, one by one


class RecordingStop(threading.Event):
    """The link's stop event, recording each back-off wait and not sleeping it."""

    def __init__(self) -> None:
        super().__init__()
        self.waits: list[float] = []

    def wait(self, timeout: float | None = None) -> bool:
        self.waits.append(timeout)
        return super().wait(0.001)


class ScriptedPort:
    """A port that serves ``chunks`` of bytes, then fails or stays quiet."""

    def __init__(self, chunks=(), *, fail_write: bool = False, fail_after: bool = False) -> None:
        self.chunks = list(chunks)
        self.fail_write = fail_write
        self.fail_after = fail_after
        self.written: list[bytes] = []
        self.closed = False

    @property
    def in_waiting(self) -> int:
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, _n: int) -> bytes:
        if self.chunks:
            return self.chunks.pop(0)
        if self.fail_after:
            raise serial.SerialException("device reports readiness to read but returned no data")
        time.sleep(0.005)
        return b""

    def write(self, data: bytes) -> int:
        if self.fail_write:
            raise serial.SerialException("write failed: [Errno 5] Input/output error")
        self.written.append(data)
        return len(data)

    def close(self) -> None:
        self.closed = True


def serving(*ports: ScriptedPort):
    """An opener handing out ``ports`` in turn (the last one again once they run out),
    and the list of those it opened."""
    opened: list[ScriptedPort] = []

    def opener(_url: str) -> ScriptedPort:
        opened.append(ports[min(len(opened), len(ports) - 1)])
        return opened[-1]

    return opener, opened


def test_back_off_doubles_to_its_cap_and_resets_after_a_connection() -> None:
    attempts: list[int] = []
    port = ScriptedPort()

    def opener(_url: str):
        attempts.append(1)
        if len(attempts) <= 6:
            raise LinkError("connection refused (robot off?)")
        return port if len(attempts) == 7 else ScriptedPort()

    link = RobotLink("socket://robot", opener=opener, backoff_initial_s=0.25, backoff_max_s=2.0,
                     silence_timeout_s=0)  # fmt: skip
    stop = link._stop = RecordingStop()
    link.start()  # the first attempt fails at once: the thread retries
    try:
        assert wait_for(lambda: link.stats().state is LinkState.CONNECTED, 5.0)
        # 5 failed retries after the first: 0.25, 0.5, 1, 2, 2 (capped), then success.
        assert stop.waits[:6] == [0.25, 0.5, 1.0, 2.0, 2.0, 2.0]
        assert link.stats().last_error == "connection refused (robot off?)"
        assert port.written == [p.telemetry(True)]  # telemetry on after the connection
        port.fail_after = True  # the port drops: the next retry waits the initial 0.25 s
        assert wait_for(lambda: len(attempts) == 8 and link.stats().connected, 5.0)
        assert stop.waits[6] == 0.25
    finally:
        link.close(stop_robot=False)


def test_a_write_failure_drops_the_port_and_reconnects() -> None:
    ports = [ScriptedPort(fail_write=True), ScriptedPort()]
    opener, opened = serving(*ports)

    link = RobotLink("socket://robot", opener=opener, backoff_initial_s=0.01,
                     silence_timeout_s=0, on_connect=())  # fmt: skip
    link.start()
    try:
        assert not link.send(p.move(30, 0))  # the write fails: not sent, counted
        assert wait_for(lambda: len(opened) == 2 and link.stats().connected, 5.0)
        stats = link.stats()
        assert stats.reconnects == 1 and stats.tx_dropped == 1
        assert "write failed" in stats.last_error and ports[0].closed
        assert link.send(p.move(30, 0)) and ports[1].written == [p.move(30, 0)]
    finally:
        link.close(stop_robot=False)


def test_a_partial_frame_is_not_completed_by_the_next_connection() -> None:
    """Half a status packet, then the port drops: the new connection's bytes must not
    be glued onto the old half (the parser restarts with the connection)."""
    first_half = STATUS[: len(STATUS) // 2]
    ports = [
        ScriptedPort([first_half], fail_after=True),
        ScriptedPort([STATUS[len(STATUS) // 2 :], STATUS]),
    ]
    opener, _ = serving(*ports)

    link = RobotLink("socket://robot", opener=opener, backoff_initial_s=0.01,
                     silence_timeout_s=0, on_connect=())  # fmt: skip
    link.start()
    try:
        assert wait_for(lambda: link.stats().frames_ok >= 1, 5.0)
        stats = link.stats()
        # Only the whole packet on the new connection counts; the stitched halves do not.
        assert stats.frames_ok == 1 and stats.reconnects == 1
    finally:
        link.close(stop_robot=False)


def test_the_reader_survives_an_internal_error_and_says_so() -> None:
    calls: list[int] = []

    class BuggyPort(ScriptedPort):
        def read(self, n: int) -> bytes:
            calls.append(1)
            if len(calls) == 1:
                raise ZeroDivisionError("a bug in a port driver")
            return super().read(n)

    ports = [BuggyPort(), ScriptedPort([STATUS])]
    opener, opened = serving(*ports)

    link = RobotLink("socket://robot", opener=opener, backoff_initial_s=0.01,
                     silence_timeout_s=0, on_connect=())  # fmt: skip
    link.start()
    try:
        assert wait_for(lambda: link.stats().frames_ok == 1, 5.0)  # reconnected, reading
        assert link._thread.is_alive()
        stats = link.stats()
        assert stats.last_error == (
            "internal error in the reader: ZeroDivisionError: a bug in a port driver"
        )
        assert stats.reconnects == 1 and opened[0].closed
    finally:
        link.close(stop_robot=False)


def test_the_packet_rate_restarts_with_each_connection() -> None:
    now = [0.0]
    ports = [ScriptedPort([STATUS] * 5, fail_after=True), ScriptedPort()]
    opened: list[ScriptedPort] = []

    def opener(_url: str):
        opened.append(ports[len(opened)])
        now[0] += 10.0 if len(opened) == 1 else 0.5  # back 0.5 s later: inside the window
        return opened[-1]

    link = RobotLink("socket://robot", opener=opener, backoff_initial_s=0.01,
                     silence_timeout_s=0, on_connect=(), clock=lambda: now[0])  # fmt: skip
    link.start()
    try:
        assert wait_for(lambda: len(opened) == 2 and link.stats().connected, 5.0)
        # The five packets of the first connection are not this connection's rate.
        assert link.stats().frames_ok == 5 and link.stats().packets_per_s == 0
    finally:
        link.close(stop_robot=False)

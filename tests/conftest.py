"""Shared test doubles: a fake robot on a real TCP endpoint."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from emir_console import protocol as p


def wait_for(condition: Callable[[], bool], timeout_s: float = 3.0, step_s: float = 0.01) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes (no fixed sleeps in tests)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step_s)
    return condition()


async def until(pilot, condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """In a Textual pilot test: let the app run until ``condition`` holds (or time out)."""
    waited = 0.0
    while waited < timeout_s:
        if condition():
            return True
        await pilot.pause(0.05)
        waited += 0.05
    return condition()


STATUS = p.encode_status([17, 18, 19, 40, 41, 80], 12.3, 20, -5, 15, 25, 1, 0, 90, 3, 4)
"""A status packet the fake robot answers every read with."""


class FakeRobot:
    """A TCP endpoint that plays a robot: records what it receives, sends what it is told."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self.received = b""
        self.clients: list[socket.socket] = []
        self.streaming = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self.server.settimeout(0.05)
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(0.02)
            self.clients.append(conn)
            while not self._stop.is_set() and conn.fileno() != -1:
                try:
                    data = conn.recv(4096)
                    if not data:
                        break
                    self.received += data
                except TimeoutError:
                    pass
                except OSError:
                    break
                if self.streaming:
                    try:
                        conn.sendall(STATUS)
                    except OSError:
                        break

    def hang_up(self) -> None:
        for conn in self.clients:
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self.hang_up()
        self.server.close()
        self._thread.join(timeout=2)


@pytest.fixture
def robot() -> Iterator[FakeRobot]:
    fake = FakeRobot()
    yield fake
    fake.close()

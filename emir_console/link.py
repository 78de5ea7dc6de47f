"""The serial link to one robot: opening a port, reading frames, statistics, reconnection.

``RobotLink`` opens any pyserial URL (``/dev/rfcomm0``, ``COM5``,
``socket://127.0.0.1:7001``, ``loop://``) at 57600 8N1, runs a reader thread
that feeds a :class:`~emir_console.protocol.FrameParser`, keeps the latest
telemetry with its arrival time, and reconnects with back-off when the device
vanishes or goes silent. Sending is thread-safe and never blocks for long.

The frame bookkeeping lives in :class:`Receiver`, shared with links that are
not serial ports (the simulator's virtual-time link); opening ports and their
errors live in :mod:`emir_console.ports` (re-exported here).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import serial
import serial.tools.list_ports

from emir_console import protocol
from emir_console.link_types import LinkState, LinkStats
from emir_console.ports import (
    BAUD_RATE,
    LinkError,
    PortBusyError,
    PortInfo,
    PortNotFoundError,
    PortPermissionError,
    classify_open_error,
    describe_ports,
    is_device_path,
    list_ports,
    open_port,
)
from emir_console.protocol import (
    DEFAULT_SCALES,
    Frame,
    FrameParser,
    Reason,
    Scales,
    Telemetry,
)

RATE_WINDOW_S = 2.0
"""Packets per second are counted over this window."""
MOTION_PREFIXES = frozenset({b"#01", b"#02", b"#03"})
"""move, translate, rotate: the commands that make a robot drive."""

Clock = Callable[[], float]
Listener = Callable[[Frame, float], None]

__all__ = [
    "BAUD_RATE",
    "LinkError",
    "LinkState",
    "LinkStats",
    "PortBusyError",
    "PortInfo",
    "PortNotFoundError",
    "PortPermissionError",
    "Receiver",
    "RobotLink",
    "VirtualLink",
    "classify_open_error",
    "describe_ports",
    "is_device_path",
    "list_ports",
    "open_port",
]


@dataclass
class Receiver:
    """Frame bookkeeping shared by every kind of link: parse, keep the latest, count.

    Not thread-safe by itself beyond what its owner guarantees: one thread
    feeds it; readers take the latest telemetry through an atomic reference.
    """

    clock: Clock
    scales: Scales = DEFAULT_SCALES
    verify_checksum: bool = True
    parser: FrameParser = field(init=False)
    latest: tuple[Telemetry, float] | None = None
    """The newest telemetry and its arrival time on ``clock``."""
    bytes_rx: int = 0
    listeners: list[Listener] = field(default_factory=list)
    listener_error: str | None = None
    _arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=512))
    _rate_since: float = 0.0

    def __post_init__(self) -> None:
        self.parser = FrameParser(scales=self.scales, verify_checksum=self.verify_checksum)
        self._rate_since = self.clock()

    def feed(self, data: bytes) -> list[Frame]:
        now = self.clock()
        self.bytes_rx += len(data)
        frames = self.parser.feed(data)
        for frame in frames:
            if isinstance(frame, Telemetry):
                self.latest = (frame, now)
                self._arrivals.append(now)
            for listener in self.listeners:
                try:
                    listener(frame, now)
                except Exception as exc:  # a listener's bug must not kill the link
                    self.listener_error = f"{type(exc).__name__}: {exc}"
        return frames

    def restart_rate(self, now: float) -> None:
        """A new connection: the rate is counted from now (not over a window it was down)."""
        self._arrivals.clear()
        self._rate_since = now

    def packets_per_s(self, now: float) -> float:
        arrivals = self._arrivals
        while arrivals and now - arrivals[0] > RATE_WINDOW_S:
            arrivals.popleft()
        span = min(RATE_WINDOW_S, max(0.5, now - self._rate_since))
        return len(arrivals) / span

    def telemetry_age_s(self, now: float) -> float | None:
        latest = self.latest
        return None if latest is None else max(0.0, now - latest[1])

    def checksum_suspect(self) -> bool:
        errors = self.parser.errors
        bad = errors[Reason.BAD_CHECKSUM]
        return self.parser.frames_ok == 0 and bad >= 5 and bad > errors[Reason.BAD_LENGTH]

    def stats(
        self,
        name: str,
        url: str,
        state: LinkState,
        *,
        bytes_tx: int,
        last_error: str | None,
        reconnects: int,
        tx_dropped: int,
    ) -> LinkStats:
        """A :class:`LinkStats` snapshot from these counters and the owner's."""
        now = self.clock()
        return LinkStats(
            name=name,
            url=url,
            state=state,
            packets_per_s=self.packets_per_s(now),
            frames_ok=self.parser.frames_ok,
            bytes_rx=self.bytes_rx,
            bytes_tx=bytes_tx,
            bad_frames=self.bad_frames(),
            last_error=last_error,
            last_frame_error=self.last_frame_error(),
            reconnects=reconnects,
            telemetry_age_s=self.telemetry_age_s(now),
            tx_dropped=tx_dropped,
            checksum_suspect=self.checksum_suspect(),
        )

    def bad_frames(self) -> Mapping[str, int]:
        return MappingProxyType({str(k): v for k, v in self.parser.errors.items()})

    def last_frame_error(self) -> str | None:
        err = self.parser.last_error
        return None if err is None else f"{err.reason}: {err.message}"


class _LinkBase:
    """What every link shares: a Receiver, counters, the latest telemetry, stats."""

    name: str
    url: str

    def __init__(self, clock: Clock, scales: Scales, verify_checksum: bool) -> None:
        self._clock = clock
        self._rx = Receiver(clock, scales, verify_checksum)
        self._state = LinkState.CONNECTING
        self._last_error: str | None = None
        self._reconnects = 0
        self._bytes_tx = 0
        self._tx_dropped = 0
        self._send_listeners: list[Callable[[bytes, float], None]] = []

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(frame, arrival_time)`` for every frame (from the reading thread)."""
        self._rx.listeners.append(listener)

    def add_send_listener(self, listener: Callable[[bytes, float], None]) -> None:
        """Call ``listener(packet, time)`` for every packet written (from the sender's thread).

        It must return at once (the bus publisher only queues); an exception in it
        is swallowed: a listener's bug must never stop a command.
        """
        self._send_listeners.append(listener)

    def _sent(self, packet: bytes) -> None:
        if not self._send_listeners:
            return
        now = self._clock()
        for listener in self._send_listeners:
            with contextlib.suppress(Exception):
                listener(packet, now)

    def latest(self) -> tuple[Telemetry, float] | None:
        """The newest telemetry and its arrival time (on this link's clock)."""
        return self._rx.latest

    def telemetry_age_s(self) -> float | None:
        return self._rx.telemetry_age_s(self._clock())

    @property
    def state(self) -> LinkState:
        return self._state

    def stats(self) -> LinkStats:
        return self._rx.stats(
            self.name,
            self.url,
            self._state,
            bytes_tx=self._bytes_tx,
            last_error=self._last_error,
            reconnects=self._reconnects,
            tx_dropped=self._tx_dropped,
        )


class RobotLink(_LinkBase):
    """One robot's serial link, with a reader thread and automatic reconnection.

    Use as a context manager, or call :meth:`start` and :meth:`close`.
    ``on_connect`` packets (telemetry on, by default) are sent after every
    (re)connection, since a robot that rebooted has forgotten them.
    """

    def __init__(
        self,
        url: str,
        *,
        name: str | None = None,
        on_connect: Sequence[bytes] = (protocol.telemetry(True),),
        silence_timeout_s: float = 2.0,
        backoff_initial_s: float = 0.25,
        backoff_max_s: float = 4.0,
        scales: Scales = DEFAULT_SCALES,
        verify_checksum: bool = True,
        clock: Clock = time.monotonic,
        opener: Callable[[str], serial.SerialBase] = open_port,
    ) -> None:
        self.url = url
        self.name = name or url
        self.on_connect = tuple(on_connect)
        self.silence_timeout_s = silence_timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        super().__init__(clock, scales, verify_checksum)
        self._opener = opener
        self._port: serial.SerialBase | None = None
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fault: str | None = None
        self._connected_at = 0.0
        self._sent_motion = False

    # ---------------------------------------------------------------- life

    def start(self, *, require_port: bool = True) -> RobotLink:
        """Open the port and start the reader thread.

        A device that does not exist, or that this user may not open, raises
        at once when ``require_port`` (a typo should not open a UI). Any other
        failure (robot still off, port busy for a moment, connection refused)
        is a link fault: the thread keeps retrying with back-off.
        """
        try:
            self._connect()
        except (PortNotFoundError, PortPermissionError, PortBusyError) as exc:
            # The operator must act on these (a typo, a group, another program).
            if require_port:
                self._state = LinkState.CLOSED
                raise
            self._last_error = str(exc)
            self._state = LinkState.RECONNECTING
        except LinkError as exc:
            self._last_error = str(exc)
            self._state = LinkState.RECONNECTING
        self._thread = threading.Thread(target=self._run, name=f"link-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self, *, stop_robot: bool = True) -> None:
        """Stop the robot if this link ever moved it, stop the thread, close the port."""
        if stop_robot and self._sent_motion:
            self.send(protocol.stop())
        self._stop.set()
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            with contextlib.suppress(Exception):
                port.cancel_read()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._disconnect()
        self._state = LinkState.CLOSED

    def __enter__(self) -> RobotLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- API

    def send(self, packet: bytes) -> bool:
        """Write one packet; False (and counted) if the link is down or the write failed."""
        with self._write_lock:
            port = self._port
            if port is None or self._fault is not None:
                self._tx_dropped += 1
                return False
            try:
                port.write(packet)
            except (serial.SerialException, OSError) as exc:
                self._fault = f"write failed: {exc}"
                self._tx_dropped += 1
                return False
            self._bytes_tx += len(packet)
            if packet[:3] in MOTION_PREFIXES:
                self._sent_motion = True
        self._sent(packet)
        return True

    # ---------------------------------------------------------------- thread

    def _connect(self) -> None:
        port = self._opener(self.url)
        with self._write_lock:
            self._port = port
            self._fault = None
        self._rx.parser.reset()
        self._connected_at = self._clock()
        self._rx.restart_rate(self._connected_at)
        self._state = LinkState.CONNECTED
        for packet in self.on_connect:
            self.send(packet)

    def _disconnect(self) -> None:
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _drop(self, reason: str) -> None:
        self._last_error = reason
        self._disconnect()
        if not self._stop.is_set():
            self._state = LinkState.RECONNECTING
            self._reconnects += 1

    def _run(self) -> None:
        """The reader thread: never dies while the link is open (a bug becomes a fault)."""
        while not self._stop.is_set():
            try:
                self._read_loop()
            except Exception as exc:  # an unexpected bug: report it, reconnect, go on
                self._drop(f"internal error in the reader: {type(exc).__name__}: {exc}")
                self._stop.wait(self.backoff_initial_s)

    def _read_loop(self) -> None:
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            port = self._port
            if port is None:
                if self._stop.wait(backoff):
                    break
                try:
                    self._connect()
                except LinkError as exc:
                    self._last_error = str(exc)
                    backoff = min(backoff * 2, self.backoff_max_s)
                    continue
                backoff = self.backoff_initial_s
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial's socket handler after close.
                if not self._stop.is_set():
                    self._drop(f"read failed: {exc}")
                continue
            if data:
                self._rx.feed(data)
            if self._fault is not None:
                self._drop(self._fault)
                continue
            self._check_silence()

    def _check_silence(self) -> None:
        if self.silence_timeout_s <= 0:
            return
        now = self._clock()
        latest = self._rx.latest
        last = max(self._connected_at, latest[1] if latest else 0.0)
        if now - last > self.silence_timeout_s:
            self._drop(f"no status packet for {now - last:.1f} s (robot off or out of range?)")


class VirtualLink(_LinkBase):
    """A link to a robot reached through plain callables, on any clock.

    The simulator's virtual-time runs use it: ``write`` hands bytes to the
    simulated robot, ``read`` returns what it sent, and :meth:`pump` (called
    by whoever advances the clock) feeds them through the same frame parser
    as a serial link. No thread.
    """

    def __init__(
        self,
        name: str,
        write: Callable[[bytes], None],
        read: Callable[[], bytes],
        clock: Clock,
        *,
        scales: Scales = DEFAULT_SCALES,
        verify_checksum: bool = True,
        on_connect: Sequence[bytes] = (protocol.telemetry(True),),
    ) -> None:
        super().__init__(clock, scales, verify_checksum)
        self.name = name
        self.url = f"virtual://{name}"
        self._write = write
        self._read = read
        self._state = LinkState.CONNECTED
        for packet in on_connect:
            self.send(packet)

    def set_connected(self, connected: bool, reason: str = "disconnected by test") -> None:
        """Simulate the link going down (sends are dropped) or coming back."""
        self._state = LinkState.CONNECTED if connected else LinkState.RECONNECTING
        if not connected:
            self._last_error = reason

    def send(self, packet: bytes) -> bool:
        if self._state is not LinkState.CONNECTED:
            self._tx_dropped += 1
            return False
        self._write(packet)
        self._bytes_tx += len(packet)
        self._sent(packet)
        return True

    def pump(self) -> list[Frame]:
        """Feed what the robot sent since the last pump; returns the frames."""
        data = self._read()
        if not data or self._state is not LinkState.CONNECTED:
            return []
        return self._rx.feed(data)

    def close(self, *, stop_robot: bool = True) -> None:
        if stop_robot:
            self.send(protocol.stop())
        self._state = LinkState.CLOSED

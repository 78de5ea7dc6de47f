"""The fleet's live bus on Eclipse Zenoh: the driver publishes, watchers watch.

The contract (keys and payloads) is in :mod:`emir_console.bus_payloads` and
docs/bus.md. This module holds the Zenoh sessions:

* :class:`BusPublisher` — the driving console's side. The loop and the links
  hand it immutable snapshots and frames; it encodes and puts them from a
  bounded queue on a thread of its own, dropping the oldest when full, so a
  slow or dead bus never stalls the control loop. It declares the console's
  liveliness token and takes the fleet e-stop, the only thing it accepts.
* :class:`BusWatcher` — ``watch``'s side: subscribes to the fleet, keeps the
  newest snapshot and the events, follows the consoles' tokens, and can put
  the e-stop. It opens no links.

Nothing listens beyond loopback unless asked for: the driver listens at
``tcp/127.0.0.1:7447`` by default and multicast scouting is always off.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.bus_payloads import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    FLEET_EXTRA_HINT,
    BusError,
    BusKeys,
    ConsoleInfo,
    command_payload,
    console_key_segment,
    decode_event,
    decode_snapshot,
    endpoint_problem,
    estop_payload,
    estop_sender,
    event_payload,
    parse_console_key,
    snapshot_payload,
    telemetry_payload,
)
from emir_console.protocol import CommandPacket, PacketError, Telemetry, decode_packet
from emir_console.snapshot import Event, LoopSnapshot

QUEUE_SIZE = 512
"""Messages waiting to be put; beyond it the oldest is dropped (and counted)."""
CONNECT_WAIT_S = 3.0
"""How long a watcher waits for its first peer before saying why there is none."""
JOINED_CHECK_S = 5.0
"""How often a driving console told to connect somewhere checks it still reaches it."""
EVENTS_KEPT = 200


def _zenoh():
    try:
        import zenoh
    except ImportError:
        raise BusError(FLEET_EXTRA_HINT) from None
    return zenoh


@dataclass(frozen=True)
class BusOptions:
    """Where the bus listens or connects, and as whom; the command line and config fill it."""

    listen: tuple[str, ...] = ()
    """Endpoints this console listens on (the driver: DEFAULT_ENDPOINT unless given)."""
    connect: tuple[str, ...] = ()
    """Routers or peers to join."""
    fleet: str = DEFAULT_FLEET
    zenoh_config: Path | None = None
    """A Zenoh JSON5 file for what the options above do not cover: user/password,
    access control, TLS (docs/bus.md). Loaded first; the options above go on top."""
    user: str | None = None
    password: str | None = None
    """Credentials for ``transport/auth/usrpwd`` (the password may also come from
    the EMIR_BUS_PASSWORD environment variable, so it stays out of shell history)."""
    queue_size: int = QUEUE_SIZE

    def __post_init__(self) -> None:
        BusKeys(self.fleet)  # raises a BusError naming a bad fleet name
        for endpoint in (*self.listen, *self.connect):
            problem = endpoint_problem(endpoint)
            if problem:
                raise BusError(problem)
        if self.queue_size < 1:
            raise BusError(f"bus queue size {self.queue_size} must be at least 1")

    @property
    def keys(self) -> BusKeys:
        return BusKeys(self.fleet)


def zenoh_config_record(options: BusOptions) -> dict[str, Any]:
    """The Zenoh settings this console puts on top of any config file (pure, for tests).

    Peer mode; multicast and gossip scouting off, so nothing is announced or
    discovered beyond the endpoints named.
    """
    record: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(options.listen),
        "connect/endpoints": list(options.connect),
    }
    password = options.password or os.environ.get("EMIR_BUS_PASSWORD")
    if options.user is not None:
        record["transport/auth/usrpwd/user"] = options.user
        record["transport/auth/usrpwd/password"] = password or ""
    return record


def check_options(options: BusOptions) -> None:
    """Raise BusError if ``options`` cannot open a session (Zenoh missing, a config file
    that is not there or not Zenoh's, a setting refused), without opening one: for a
    command that starts watchers later, such as ``serve``."""
    _config(options)


def _config(options: BusOptions):
    zenoh = _zenoh()
    import json

    if options.zenoh_config is not None:
        path = Path(options.zenoh_config)
        if not path.is_file():
            raise BusError(f"bus config {str(path)!r} does not exist: give a Zenoh JSON5 file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:
            raise BusError(f"bus config {str(path)!r} is not a valid Zenoh config: {exc}") from None
    else:
        config = zenoh.Config()
    for key, value in zenoh_config_record(options).items():
        try:
            config.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise BusError(f"bus setting {key} = {value!r} refused by Zenoh: {exc}") from None
    return config


def _open_session(options: BusOptions):
    zenoh = _zenoh()
    config = _config(options)
    try:
        return zenoh.open(config)
    except Exception as exc:
        where = ", ".join((*options.listen, *options.connect)) or "no endpoint"
        if "Address already in use" in str(exc):
            raise BusError(
                f"cannot listen for the bus at {where}: the address is in use, by another"
                " emir-console or by a Zenoh router (zenohd, rmw_zenohd and"
                " zenoh-bridge-ros2dds listen on port 7447 by default). Listen elsewhere"
                " with --bus tcp/127.0.0.1:7448, or join that router with"
                " --bus-connect tcp/127.0.0.1:7447"
            ) from None
        raise BusError(f"cannot open the bus on {where}: {exc}") from None


def _tcp_accepts(endpoint: str, timeout_s: float = 0.5) -> bool:
    """True if something accepts TCP at a tcp/HOST:PORT endpoint."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return False
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port.split("#")[0])), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def _has_peers(session) -> bool:
    """The session reaches at least one peer or router."""
    try:
        return any(True for _ in session.info.peers_zid()) or any(
            True for _ in session.info.routers_zid()
        )
    except Exception:
        return False


def _why_not_joined(endpoints: tuple[str, ...], hint: str = "") -> str:
    """Why a session told to connect to ``endpoints`` reaches nobody (a sentence)."""
    answering = [e for e in endpoints if _tcp_accepts(e)]
    if answering:
        return (
            f"the bus at {', '.join(answering)} accepts connections but refused this"
            " console: a wrong user or password, or a TLS setting that does not match"
            " (check --bus-user, EMIR_BUS_PASSWORD and --bus-config)"
        )
    return f"nothing answers on the bus at {', '.join(endpoints)}:" + (
        hint or " is the router or peer running, and on this endpoint?"
    )


def console_id() -> str:
    """This process's id on the bus: host and pid, which two consoles cannot share."""
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"{host[:40] or 'host'}-{os.getpid()}"


# ---------------------------------------------------------------- publisher


@dataclass
class PublisherStats:
    put: int = 0
    dropped: int = 0
    """Oldest messages dropped because the queue was full (the bus was slow)."""
    failed: int = 0
    last_error: str | None = None
    not_joined: str | None = None
    """Why the console has not joined the router or peers it was told to connect to
    (``--bus-connect``): a sentence for the operator. None: joined, or none named."""


class BusPublisher:
    """The driving console on the bus. Thread-safe; every ``offer_*`` returns at once."""

    def __init__(
        self,
        options: BusOptions,
        *,
        on_estop: Callable[[str], None] | None = None,
        console: str | None = None,
        robots: tuple[str, ...] = (),
    ) -> None:
        if not options.listen and not options.connect:
            options = dataclasses.replace(options, listen=(DEFAULT_ENDPOINT,))
        self.options = options
        self.keys = options.keys
        self.console_id = console or console_id()
        self.robots = robots
        self.on_estop = on_estop
        self.stats = PublisherStats()
        self._queue: deque[tuple[str, tuple[Any, ...]]] = deque()
        self._cv = threading.Condition()
        self._closing = False
        self._events_seen = 0
        self._session = None
        self._token = None
        self._estop_sub = None
        self._consoles_sub = None
        self._watchers: set[str] = set()
        self._other_drivers: set[str] = set()
        self._publishers: dict[str, Any] = {}
        self._thread: threading.Thread | None = None
        self._joined_check: threading.Thread | None = None
        self._closed = threading.Event()
        self.joined_checks = 0
        """How many times :meth:`check_joined` has judged (for a short run and tests)."""

    def start(self) -> BusPublisher:
        self._session = _open_session(self.options)
        info = ConsoleInfo(self.console_id, drives=True, robots=self.robots)
        self._token = self._session.liveliness().declare_token(
            self.keys.console(console_key_segment(info))
        )
        self._estop_sub = self._session.declare_subscriber(self.keys.estop, self._estop)
        self._consoles_sub = self._session.liveliness().declare_subscriber(
            self.keys.console(), self._on_console, history=True
        )
        self._thread = threading.Thread(target=self._run, name="bus-publisher", daemon=True)
        self._thread.start()
        if self.options.connect:
            self._joined_check = threading.Thread(
                target=self._check_joined, name="bus-joined", daemon=True
            )
            self._joined_check.start()
        return self

    def _check_joined(self) -> None:
        """Say (in ``stats.not_joined``) when the router or peers named to connect to
        are not reached: a wrong password there is otherwise a console that publishes
        to nobody, silently. Checked after CONNECT_WAIT_S, then every JOINED_CHECK_S."""
        wait_s = CONNECT_WAIT_S
        while not self._closed.wait(wait_s):
            self.check_joined()
            wait_s = JOINED_CHECK_S

    def check_joined(self) -> str | None:
        """Check now (it may take 0.5 s per endpoint); returns ``stats.not_joined``.

        Any peer counts as joined: a watcher connected to this console's own listening
        endpoint hides a router that refuses it (Zenoh tells sessions apart, not which
        endpoint each came in by)."""
        session = self._session
        if session is None or not self.options.connect:
            return self.stats.not_joined
        if _has_peers(session):
            verdict = None
        else:
            verdict = "not joined: " + _why_not_joined(self.options.connect)
        if not self._closed.is_set():
            self.stats.not_joined = verdict
            self.joined_checks += 1
        return self.stats.not_joined

    # -- what the loop and the links call (any thread, never blocks on the bus)

    def _offer(self, kind: str, *args: Any) -> None:
        with self._cv:
            if self._closing:
                return
            if len(self._queue) >= self.options.queue_size:
                self._queue.popleft()
                self.stats.dropped += 1
            self._queue.append((kind, args))
            self._cv.notify()

    def offer_telemetry(self, robot: str, t_s: float, telemetry: Telemetry) -> None:
        self._offer("telemetry", robot, t_s, telemetry)

    def offer_command(self, robot: str, t_s: float, packet: bytes) -> None:
        self._offer("command", robot, t_s, packet)

    def offer_snapshot(self, snapshot: LoopSnapshot) -> None:
        self._offer("snapshot", snapshot)

    def frame_listener(self, robot: str) -> Callable[[object, float], None]:
        def listen(frame: object, t_s: float) -> None:
            if isinstance(frame, Telemetry):
                self.offer_telemetry(robot, t_s, frame)

        return listen

    def send_listener(self, robot: str) -> Callable[[bytes, float], None]:
        def listen(packet: bytes, t_s: float) -> None:
            self.offer_command(robot, t_s, packet)

        return listen

    # -- the thread

    def _encode(self, kind: str, args: tuple[Any, ...]) -> list[tuple[str, bytes]]:
        if kind == "telemetry":
            robot, t_s, telemetry = args
            return [(self.keys.telemetry(robot), telemetry_payload(robot, t_s, telemetry))]
        if kind == "command":
            robot, t_s, packet = args
            try:
                decoded = decode_packet(packet, verify_checksum=False)
            except PacketError:
                return []
            if not isinstance(decoded, CommandPacket):
                return []
            return [(self.keys.command(robot), command_payload(robot, t_s, decoded))]
        snapshot: LoopSnapshot = args[0]
        out = []
        for event in snapshot.events:
            if event.seq > self._events_seen:
                self._events_seen = event.seq
                out.append((self.keys.events, event_payload(event, self.console_id)))
        out.append((self.keys.formation, snapshot_payload(snapshot)))
        return out

    def _put(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._session.declare_publisher(key)
            self._publishers[key] = publisher
        publisher.put(payload)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                if not self._queue:
                    return  # closing, and everything offered was put
                kind, args = self._queue.popleft()
            try:
                for key, payload in self._encode(kind, args):
                    self._put(key, payload)
                    self.stats.put += 1
            except Exception as exc:  # a dead bus is a warning; the robots go on
                self.stats.failed += 1
                self.stats.last_error = f"{type(exc).__name__}: {exc}"

    def _estop(self, sample) -> None:
        callback = self.on_estop
        if callback is not None:
            with contextlib.suppress(Exception):
                callback(estop_sender(bytes(sample.payload)))

    def _on_console(self, sample) -> None:
        info = parse_console_key(str(sample.key_expr))
        if info is None or info.console_id == self.console_id:
            return
        # One console drives a fleet: another driver's token on this fleet is a console
        # whose snapshots interleave with this one's (the operator is told).
        seen = self._other_drivers if info.drives else self._watchers
        if sample.kind == _zenoh().SampleKind.DELETE:
            seen.discard(info.console_id)
        else:
            seen.add(info.console_id)

    @property
    def watchers(self) -> int:
        """Watch consoles on the bus now (their liveliness tokens)."""
        return len(self._watchers)

    @property
    def other_drivers(self) -> tuple[str, ...]:
        """Other consoles driving this fleet on this bus now (there should be none)."""
        return tuple(sorted(self._other_drivers))

    @property
    def endpoints(self) -> str:
        return ", ".join((*self.options.listen, *self.options.connect))

    def close(self, timeout_s: float = 1.0) -> None:
        """Put what is queued (within ``timeout_s``), then leave the bus."""
        self._closed.set()
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        if self._joined_check is not None:
            # It may be probing endpoints (0.5 s each): let it finish before the session goes.
            self._joined_check.join(timeout=0.6 * len(self.options.connect) + 0.5)
        session, self._session = self._session, None
        if session is None:
            return
        for entity in (
            self._consoles_sub,
            self._estop_sub,
            self._token,
            *self._publishers.values(),
        ):
            if entity is not None:
                with contextlib.suppress(Exception):
                    entity.undeclare()
        with contextlib.suppress(Exception):
            session.close()


# ---------------------------------------------------------------- watcher


@dataclass
class WatchState:
    """What a watcher knows of the fleet (read under the watcher's lock)."""

    snapshot: LoopSnapshot | None = None
    snapshot_rx_s: float | None = None
    """Monotonic time the newest snapshot arrived."""
    consoles: dict[str, ConsoleInfo] = field(default_factory=dict)
    events: deque[Event] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    event_seq: int = 0
    """Counts every event received (the watcher's own numbering)."""
    bad_payloads: int = 0
    last_bad: str | None = None

    @property
    def driver(self) -> ConsoleInfo | None:
        return next(iter(self.drivers), None)

    @property
    def drivers(self) -> list[ConsoleInfo]:
        """Every console that drives this fleet (more than one is a fault: their
        snapshots interleave), by id."""
        return sorted((c for c in self.consoles.values() if c.drives), key=lambda c: c.console_id)


class BusWatcher:
    """A read-only view of a fleet from the bus: it opens no links."""

    def __init__(
        self,
        options: BusOptions,
        *,
        console: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not options.listen and not options.connect:
            options = dataclasses.replace(options, connect=(DEFAULT_ENDPOINT,))
        self.options = options
        self.keys = options.keys
        self.console_id = console or console_id()
        self.clock = clock
        self._lock = threading.Lock()
        self._state = WatchState()
        self._session = None
        self._entities: list[Any] = []

    def start(self) -> BusWatcher:
        self._session = _open_session(self.options)
        s = self._session
        self._entities = [
            s.declare_subscriber(self.keys.formation, self._on_formation),
            s.declare_subscriber(self.keys.events, self._on_event),
            s.liveliness().declare_subscriber(self.keys.console(), self._on_console, history=True),
            s.liveliness().declare_token(
                self.keys.console(console_key_segment(ConsoleInfo(self.console_id, False)))
            ),
        ]
        return self

    def wait_connected(self, timeout_s: float = CONNECT_WAIT_S) -> str | None:
        """Wait for a peer; None once connected, else why not (a sentence for the user)."""
        deadline = self.clock() + timeout_s
        while self.clock() < deadline:
            if self.connected:
                return None
            time.sleep(0.05)
        return self.why_not_connected()

    @property
    def connected(self) -> bool:
        session = self._session
        return session is not None and _has_peers(session)

    def why_not_connected(self) -> str:
        return _why_not_joined(
            self.options.connect,
            " is the driving console running with --bus, and on this endpoint?"
            " (emir-console --bus ENDPOINT; watch --bus ENDPOINT)",
        )

    def state(self) -> WatchState:
        """A copy of what is known now."""
        with self._lock:
            s = self._state
            return WatchState(
                snapshot=s.snapshot,
                snapshot_rx_s=s.snapshot_rx_s,
                consoles=dict(s.consoles),
                events=deque(s.events, maxlen=EVENTS_KEPT),
                event_seq=s.event_seq,
                bad_payloads=s.bad_payloads,
                last_bad=s.last_bad,
            )

    def estop(self, reason: str = "Space pressed in watch") -> None:
        """Stop every robot of the fleet (the driving console acts on it)."""
        if self._session is None:
            raise BusError("the watcher is not on the bus")
        self._session.put(self.keys.estop, estop_payload(self.console_id, reason))

    def _bad(self, what: str, exc: Exception) -> None:
        with self._lock:
            self._state.bad_payloads += 1
            self._state.last_bad = f"{what}: {exc}"

    def _on_formation(self, sample) -> None:
        try:
            snapshot = decode_snapshot(bytes(sample.payload))
        except BusError as exc:
            self._bad("formation", exc)
            return
        with self._lock:
            self._state.snapshot = snapshot
            self._state.snapshot_rx_s = self.clock()

    def _on_event(self, sample) -> None:
        try:
            event = decode_event(bytes(sample.payload))
        except BusError as exc:
            self._bad("event", exc)
            return
        with self._lock:
            self._state.event_seq += 1
            self._state.events.append(
                Event(event.t_s, event.level, event.message, seq=self._state.event_seq)
            )

    def _on_console(self, sample) -> None:
        info = parse_console_key(str(sample.key_expr))
        if info is None or info.console_id == self.console_id:
            return
        zenoh = _zenoh()
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._state.consoles.pop(info.console_id, None)
            else:
                self._state.consoles[info.console_id] = info

    def close(self) -> None:
        session, self._session = self._session, None
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities = []
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()

"""Serve a simulated world in real time on TCP (``socket://``) or pty endpoints.

The only part of the simulator that touches sockets, ptys, threads and the
clock. One thread steps the world against :func:`time.monotonic` in small
steps and moves bytes between each robot and its client, so a console connects
to ``socket://127.0.0.1:7001`` (or ``/dev/pts/N``) exactly as to a Bluetooth
port.

* One client per robot at a time, as with a Bluetooth SPP link: a second
  connection while one is open is closed at once. When a client goes away,
  the next one is served. Status bytes sent while no client is connected are
  lost, as over the radio.
* A pty has no "connection": the server keeps the slave side open so clients
  can come and go; status bytes the client has not read wait in the pty's
  buffer (~4 KB) and further ones are dropped.
* Binds loopback only, unless ``allow_remote=True``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import selectors
import socket
import threading
import time
import tty
from collections.abc import Callable

from emir_console.sim.world import World

MAX_PENDING_BYTES = 65536
"""Bytes queued for a slow TCP client before older status is dropped."""


class SimServerError(RuntimeError):
    """The server cannot start as asked; the message names the value and the fix."""


def check_host(host: str, allow_remote: bool) -> list[tuple]:
    """Resolve ``host``; refuse a non-loopback address unless ``allow_remote``."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise SimServerError(f"cannot resolve host {host!r} ({exc.strerror})") from None
    if not allow_remote:
        for info in infos:
            address = str(info[4][0]).split("%")[0]
            if not ipaddress.ip_address(address).is_loopback:
                raise SimServerError(
                    f"refusing to serve simulated robots on {host!r}: it is not a loopback"
                    " address, so anyone on the network could drive them; use 127.0.0.1,"
                    " or allow it explicitly with --allow-remote"
                )
    return infos


class _Endpoint:
    """One robot's side of the link."""

    name: str
    url: str

    def fileno(self) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def send(self, data: bytes) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class _TcpEndpoint(_Endpoint):
    def __init__(self, name: str, family: int, host: str, port: int) -> None:
        self.name = name
        self.listener = socket.socket(family, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((host, port))
        except OSError as exc:
            self.listener.close()
            if port and exc.errno in (98, 48, 10048):  # EADDRINUSE on Linux, macOS, Windows
                raise SimServerError(
                    f"port {port} on {host} is already in use (robot {name}); pick another"
                    " base port with --port, or stop the program using it"
                ) from None
            raise SimServerError(
                f"cannot listen on {host}:{port} for robot {name}: {exc}"
            ) from None
        self.listener.listen(1)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        shown = f"[{host}]" if ":" in host else host
        self.url = f"socket://{shown}:{self.port}"
        self.client: socket.socket | None = None
        self.pending = bytearray()
        self.connections = 0
        """Clients served so far."""

    def send(self, data: bytes) -> bool:
        """Queue and send; False if the client is gone."""
        if self.client is None:
            return True
        self.pending += data
        if len(self.pending) > MAX_PENDING_BYTES:
            del self.pending[: len(self.pending) - MAX_PENDING_BYTES]
        try:
            sent = self.client.send(self.pending)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        del self.pending[:sent]
        return True

    def drop_client(self) -> None:
        if self.client is not None:
            with contextlib.suppress(OSError):
                self.client.close()
        self.client = None
        self.pending.clear()

    def close(self) -> None:
        self.drop_client()
        self.listener.close()


class _PtyEndpoint(_Endpoint):
    def __init__(self, name: str) -> None:
        self.name = name
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.url = os.ttyname(self.slave)

    def send(self, data: bytes) -> bool:
        with contextlib.suppress(BlockingIOError, InterruptedError, OSError):
            os.write(self.master, data)
        return True

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1  # never close a reused descriptor twice


class SimServer:
    """Serve ``world``'s robots in real time, one endpoint per robot.

    ``base_port=0`` gives each robot an ephemeral port; otherwise robot *i*
    listens on ``base_port + i``. Use as a context manager or call
    :meth:`start` and :meth:`stop`. Other threads that look at the world
    while it runs should hold :attr:`lock`.
    """

    def __init__(
        self,
        world: World,
        host: str = "127.0.0.1",
        base_port: int = 0,
        pty: bool = False,
        *,
        allow_remote: bool = False,
        step_s: float = 0.01,
        max_lag_s: float = 0.25,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 <= base_port <= 65535 or (base_port and base_port + len(world.names) - 1 > 65535):
            raise SimServerError(f"base port {base_port} leaves no room for the robots (1..65535)")
        self.world = world
        self.host = host
        self.base_port = base_port
        self.pty = pty
        self.allow_remote = allow_remote
        self.step_s = step_s
        self.max_lag_s = max_lag_s
        """If the thread falls behind by more than this, virtual time skips ahead."""
        self._clock = clock
        self.lock = threading.Lock()
        """Held while the world steps or takes bytes."""
        self._endpoints: dict[str, _Endpoint] = {}
        self._urls: dict[str, str] = {}
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._selector: selectors.BaseSelector | None = None
        self.error: BaseException | None = None
        """An exception that ended the serving thread, if any."""

    # ------------------------------------------------------------------ public

    @property
    def urls(self) -> dict[str, str]:
        """Each robot's pyserial URL (``socket://…``) or pty device path."""
        return {name: ep.url for name, ep in self._endpoints.items()} or dict(self._urls)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def commands_received(self, name: str) -> int:
        with self.lock:
            return self.world.commands_received(name)

    def start(self) -> SimServer:
        """Open every endpoint, then start the serving thread."""
        if self._thread is not None:
            raise SimServerError("this server is already started")
        try:
            self._open()
        except BaseException:
            self._close_all()
            raise
        self._thread = threading.Thread(target=self._serve, name="emir-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every endpoint (idempotent)."""
        self._stopping.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._close_all()

    def __enter__(self) -> SimServer:
        return self if self._thread is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ setup

    def _open(self) -> None:
        self._selector = selectors.DefaultSelector()
        if self.pty:
            for name in self.world.names:
                ep = _PtyEndpoint(name)
                self._endpoints[name] = ep
                self._selector.register(ep.master, selectors.EVENT_READ, ("pty", ep))
            return
        infos = check_host(self.host, self.allow_remote)
        family = infos[0][0]
        for i, name in enumerate(self.world.names):
            port = self.base_port + i if self.base_port else 0
            ep = _TcpEndpoint(name, family, self.host, port)
            self._endpoints[name] = ep
            self._selector.register(ep.listener, selectors.EVENT_READ, ("listen", ep))

    def _close_all(self) -> None:
        sel, self._selector = self._selector, None
        if sel is not None:
            with contextlib.suppress(Exception):
                sel.close()
        for ep in self._endpoints.values():
            ep.close()
        self._urls = {name: ep.url for name, ep in self._endpoints.items()} or self._urls
        self._endpoints.clear()

    # ------------------------------------------------------------------ loop

    def _serve(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # keep it visible to the owner
            self.error = exc
            raise

    def _loop(self) -> None:
        sel = self._selector
        assert sel is not None
        t0 = self._clock()
        w0 = self.world.now_s
        next_step = t0
        while not self._stopping.is_set():
            timeout = max(0.0, next_step - self._clock())
            incoming: list[tuple[str, bytes]] = []
            for key, _ in sel.select(timeout):
                kind, ep = key.data
                if kind == "listen":
                    self._accept(sel, ep)
                elif kind == "client":
                    data = self._recv(sel, ep)
                    if data:
                        incoming.append((ep.name, data))
                else:
                    with contextlib.suppress(BlockingIOError, InterruptedError, OSError):
                        data = os.read(ep.master, 4096)
                        if data:
                            incoming.append((ep.name, data))
            now = self._clock()
            if not incoming and now < next_step:
                continue
            target = w0 + (now - t0)
            with self.lock:
                lag = target - self.world.now_s
                if lag > self.max_lag_s:  # we were suspended or starved: do not race
                    w0 += lag - self.step_s
                    target = w0 + (now - t0)
                if target > self.world.now_s:
                    self.world.step(target - self.world.now_s)
                for name, data in incoming:
                    self.world.write(name, data)
                outgoing = {name: self.world.read(name) for name in self._endpoints}
            for name, data in outgoing.items():
                ep = self._endpoints[name]
                if data and not ep.send(data) and isinstance(ep, _TcpEndpoint):
                    self._drop(sel, ep)
            if now >= next_step:
                next_step = max(next_step + self.step_s, now)

    def _accept(self, sel: selectors.BaseSelector, ep: _TcpEndpoint) -> None:
        try:
            conn, _ = ep.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if ep.client is not None:  # one client per robot, like a Bluetooth port
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        ep.client = conn
        ep.connections += 1
        sel.register(conn, selectors.EVENT_READ, ("client", ep))

    def _recv(self, sel: selectors.BaseSelector, ep: _TcpEndpoint) -> bytes:
        assert ep.client is not None
        try:
            data = ep.client.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self._drop(sel, ep)
        return data

    @staticmethod
    def _drop(sel: selectors.BaseSelector, ep: _TcpEndpoint) -> None:
        """The client went away: forget it, so the next one can connect."""
        if ep.client is not None:
            with contextlib.suppress(KeyError, ValueError):
                sel.unregister(ep.client)
        ep.drop_client()


def serve_in_background(
    world: World | None = None, *, pty: bool = False, **world_options: object
) -> SimServer:
    """Start simulated robots on ephemeral loopback endpoints (the console's default run).

    Connect to ``server.urls[name]`` with the ordinary link code; call
    ``server.stop()`` when done.
    """
    if world is None:
        world = World(**world_options)
    elif world_options:
        raise TypeError("pass either a World or world options, not both")
    return SimServer(world, "127.0.0.1", 0, pty).start()

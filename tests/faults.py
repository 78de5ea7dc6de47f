"""A fault-injecting TCP proxy between the console and a served robot.

It stands where the radio is: the console connects to the proxy exactly as
to a Bluetooth port, and the proxy can make the robot go silent (out of
range), hang up and refuse to come back for a while (the port vanishes),
or corrupt the line (garbage, dropped bytes, flipped hex digits, wrong
checksums, truncated packets). Everything runs on loopback.
"""

from __future__ import annotations

import contextlib
import random
import selectors
import socket
import threading
import time


class FaultProxy:
    """``socket://127.0.0.1:PORT`` in front of ``upstream`` (a SimServer robot URL)."""

    def __init__(self, upstream_url: str, *, seed: int = 1) -> None:
        host, port = upstream_url.removeprefix("socket://").rsplit(":", 1)
        self.upstream = (host, int(port))
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.setblocking(False)
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"
        self.rng = random.Random(seed)
        self.silent = False
        """Robot → console bytes are dropped (and console → robot too: out of range)."""
        self.noise = 0.0
        """Probability per robot → console byte of a fault (corrupt, drop, insert)."""
        self.refuse_until = 0.0
        """Until this monotonic time new connections are closed at once."""
        self.connections = 0
        self.corrupted = 0
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- faults

    def hang_up(self, down_s: float) -> None:
        """Drop the connection and refuse new ones for ``down_s`` (the device vanished)."""
        self.refuse_until = time.monotonic() + down_s
        with self._lock:
            pairs, self._pairs = self._pairs, []
        for client, upstream in pairs:
            for s in (client, upstream):
                with contextlib.suppress(OSError):
                    s.close()

    def heal(self) -> None:
        self.silent = False
        self.noise = 0.0
        self.refuse_until = 0.0

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.hang_up(0)
        self.server.close()

    # ---------------------------------------------------------------- pump

    def _corrupt(self, data: bytes) -> bytes:
        if self.noise <= 0:
            return data
        out = bytearray()
        for byte in data:
            if self.rng.random() >= self.noise:
                out.append(byte)
                continue
            self.corrupted += 1
            fault = self.rng.randrange(4)
            if fault == 0:  # dropped byte (truncates a packet)
                continue
            if fault == 1:  # a hex digit flipped (wrong checksum or non-hex)
                out.append(self.rng.choice(b"0123456789ABCDEFXZ"))
            elif fault == 2:  # garbage inserted
                out += bytes(self.rng.getrandbits(8) for _ in range(self.rng.randint(1, 6)))
                out.append(byte)
            else:  # a stray start byte cuts the packet short
                out += self.rng.choice((b"*", b"#"))
                out.append(byte)
        return bytes(out)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.server, selectors.EVENT_READ, None)
        while not self._stop.is_set():
            with self._lock:
                pairs = list(self._pairs)
            for client, upstream in pairs:
                for s in (client, upstream):
                    with contextlib.suppress(KeyError, ValueError, OSError):  # closed meanwhile
                        sel.register(s, selectors.EVENT_READ, (client, upstream))
            for key, _ in sel.select(timeout=0.01):
                if key.data is None:
                    self._accept()
                    continue
                client, upstream = key.data
                sock = key.fileobj
                try:
                    data = sock.recv(4096)
                except OSError:
                    data = b""
                if not data:
                    self._drop_pair(client, upstream)
                    continue
                if self.silent:
                    continue
                try:
                    if sock is upstream:
                        client.sendall(self._corrupt(data))
                    else:
                        upstream.sendall(data)
                except OSError:
                    self._drop_pair(client, upstream)
            for key in list(sel.get_map().values()):
                if key.data is not None:
                    sel.unregister(key.fileobj)
        sel.close()

    def _accept(self) -> None:
        try:
            client, _ = self.server.accept()
        except OSError:
            return
        if time.monotonic() < self.refuse_until:
            client.close()
            return
        try:
            upstream = socket.create_connection(self.upstream, timeout=1.0)
        except OSError:
            client.close()
            return
        self.connections += 1
        with self._lock:
            self._pairs.append((client, upstream))

    def _drop_pair(self, client: socket.socket, upstream: socket.socket) -> None:
        with self._lock:
            if (client, upstream) in self._pairs:
                self._pairs.remove((client, upstream))
        for s in (client, upstream):
            with contextlib.suppress(OSError):
                s.close()

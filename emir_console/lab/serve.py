"""The fleet in a web browser: ``watch``, served by textual-serve.

``emir-console serve`` runs a small web server (textual-serve, on aiohttp).
Each browser tab that opens the page starts its own ``emir-console watch``
process, read-only and fed by the bus alone: it opens no links, so two tabs
can never fight over a robot's port, and the robots are driven by the one
console that owns them. As in ``watch``, Space in a tab is the fleet e-stop.

Around textual-serve, this module adds what a lab server needs:

* it listens on loopback unless ``--host`` says otherwise;
* its page is this package's own (``templates/app_index.html``): textual-serve's
  stock page links a web font, this one loads only from the server, and it
  builds its URLs from the address the browser used (so it works from another
  machine and behind an https proxy);
* a tab's WebSocket is accepted only from the page's own origin, and, on
  loopback, only with a loopback Host: another website open in the operator's
  browser cannot start a watcher (nor press its e-stop), nor can a DNS name
  rebound to 127.0.0.1;
* at most ``max_tabs`` watchers run at once;
* Ctrl-C or SIGTERM closes the open tabs' connections at once, so their
  watchers quit and the server ends within seconds, not after aiohttp's
  shutdown timeout.
"""

from __future__ import annotations

import asyncio
import ipaddress
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from emir_console.lab import require

TEMPLATES = Path(__file__).resolve().parent / "templates"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
DEFAULT_MAX_TABS = 8
LOOPBACK_NAMES = ("localhost",)


class ServeError(RuntimeError):
    """The server cannot start; the message names the value and the fix."""


@dataclass(frozen=True)
class ServeOptions:
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    watch_args: tuple[str, ...] = ()
    """The options each tab's ``watch`` gets (--bus, --fleet, --config, …)."""
    title: str = "emir-console watch"
    max_tabs: int = DEFAULT_MAX_TABS

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536:
            raise ServeError(f"--port {self.port} is not a TCP port: give 1..65535 (8000)")
        if self.max_tabs < 1:
            raise ServeError(f"--max-tabs {self.max_tabs}: give 1 or more ({DEFAULT_MAX_TABS})")

    @property
    def command(self) -> str:
        """The shell command textual-serve runs for each browser tab."""
        return shlex.join([sys.executable, "-m", "emir_console.cli", "watch", *self.watch_args])

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    host = host.strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _host_name(host_header: str) -> str:
    """The host of a ``Host`` header value, without its port."""
    return urlsplit(f"//{host_header}").hostname or ""


def refusal(options: ServeOptions, path: str, host: str, origin: str | None) -> str | None:
    """Why a request must be refused (None: serve it). Pure, for tests.

    ``host`` is the request's Host header, ``origin`` its Origin header (browsers
    send one with every WebSocket; a script that sends none is not a browser page
    and may connect, as it could to the bus itself).
    """
    if options.loopback and not is_loopback(_host_name(host)):
        return f"Host {host!r} is not this machine's loopback (serve listens on loopback)"
    if path == "/ws" and origin is not None and urlsplit(origin).netloc.lower() != host.lower():
        return f"a page from {origin!r} may not open a watcher here"
    return None


def make_server(options: ServeOptions):
    """A textual-serve Server for ``options``, guarded as the module says (not serving)."""
    server_module = require("textual_serve.server", "serve")
    web = require("aiohttp.web", "serve")

    class GuardedServer(server_module.Server):
        async def _make_app(self) -> Any:
            app = await super()._make_app()
            open_tabs: dict[int, Any] = {}  # id → request (requests are not hashable)

            @web.middleware
            async def guard(request, handler):
                why = refusal(options, request.path, request.host, request.headers.get("Origin"))
                if why is not None:
                    raise web.HTTPForbidden(text=f"emir-console serve: {why}\n")
                if request.path != "/ws":
                    return await handler(request)
                if len(open_tabs) >= options.max_tabs:
                    raise web.HTTPServiceUnavailable(
                        text=f"emir-console serve: {options.max_tabs} tabs are open already"
                        " (--max-tabs)\n"
                    )
                open_tabs[id(request)] = request
                try:
                    return await handler(request)
                finally:
                    open_tabs.pop(id(request), None)

            async def close_tabs(_app) -> None:
                # Each tab's handler then ends, and with it its watcher process.
                for request in list(open_tabs.values()):
                    if request.transport is not None:
                        request.transport.close()

            app.middlewares.append(guard)
            app.on_shutdown.append(close_tabs)
            return app

    return GuardedServer(
        options.command,
        host=options.host,
        port=options.port,
        title=options.title,
        public_url=options.url,
        templates_path=TEMPLATES,
    )


def serve(options: ServeOptions) -> None:
    """Serve until Ctrl-C or SIGTERM; a port already taken is a ServeError."""
    server = make_server(options)
    # textual-serve asks asyncio for the current loop, which newer Pythons no longer
    # make on demand.
    asyncio.set_event_loop(asyncio.new_event_loop())
    try:
        server.serve()
    except OSError as exc:
        raise ServeError(
            f"cannot listen on {options.host}:{options.port}: {exc.strerror or exc}"
            " (is another server there? choose another with --port)"
        ) from None

"""The fleet in a web browser: ``watch``, served by textual-serve.

``emir-console serve`` runs a small web server (textual-serve, on aiohttp).
Each browser tab that opens the page starts its own ``emir-console watch``
process, read-only and fed by the bus alone: it opens no links, so two tabs
can never fight over a robot's port, and the robots are driven by the one
console that owns them. As in ``watch``, Space in a tab is the fleet e-stop.

It listens on loopback unless ``--host`` says otherwise, and its page loads
nothing from the internet: textual-serve's stock page links a web font, so the
page here is this package's own (``templates/app_index.html``), which uses the
font textual-serve ships.
"""

from __future__ import annotations

import asyncio
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from emir_console.lab import require

TEMPLATES = Path(__file__).resolve().parent / "templates"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


class ServeError(RuntimeError):
    """The server cannot start; the message names the value and the fix."""


@dataclass(frozen=True)
class ServeOptions:
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    watch_args: tuple[str, ...] = ()
    """The options each tab's ``watch`` gets (--bus, --fleet, --config, …)."""
    title: str = "emir-console watch"

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536:
            raise ServeError(f"--port {self.port} is not a TCP port: give 1..65535 (8000)")

    @property
    def command(self) -> str:
        """The shell command textual-serve runs for each browser tab."""
        return shlex.join([sys.executable, "-m", "emir_console.cli", "watch", *self.watch_args])

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"


def make_server(options: ServeOptions):
    """A textual-serve Server for ``options`` (not yet serving)."""
    server_module = require("textual_serve.server", "serve")
    return server_module.Server(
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

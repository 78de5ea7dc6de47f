"""``emir-console watch``: the fleet from the bus, read-only.

The same panels, formation panel and plots as the driving console, drawn
from the snapshots the driver publishes (:mod:`emir_console.bus`). Watch
opens no links and sends nothing to any robot; the one thing it can put on
the bus is the fleet e-stop (Space), which the driving console obeys at
once. A status line says which console drives, and when the bus or the
driver went away.
"""

from __future__ import annotations

import time

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.widgets import Footer

from emir_console.bus import BusWatcher
from emir_console.bus_payloads import BusError
from emir_console.snapshot import LoopSnapshot
from emir_console.theming import DEFAULT_THEME, load_themes
from emir_console.widgets._text import clip
from emir_console.widgets.drive_status import DriveStatus, StatusLine
from emir_console.widgets.event_toasts import EventToasts
from emir_console.widgets.fleet_view import (
    retitle_plots,
    robot_panels,
    show_snapshot,
    side_column,
)
from emir_console.widgets.layout import fit_panels
from emir_console.widgets.plot import TimePlot

REFRESH_HZ = 5.0
DRIVER_SILENT_S = 2.0
"""No step from the driver for this long: the watch says so and greys nothing it
cannot know (the robots' own 1 s watchdog stops them without commands)."""


class BusStatus(StatusLine):
    """One line: the fleet, the bus, who drives, and whether the data is live."""

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.parts: list[tuple[str, str]] = [("connecting to the bus…", "dim")]

    def show(self, parts: list[tuple[str, str]]) -> None:
        self.parts = parts
        self.redraw()

    def build(self) -> Text:
        text = Text()
        for chunk, kind in self.parts:
            text.append(chunk, style=self._style(kind))
        return clip(text)

    def _style(self, kind: str) -> str:
        """``error`` and ``warning`` in the theme's colours, in bold; else as given."""
        fallback = {"error": "red", "warning": "yellow"}
        if kind in fallback:
            return f"bold {self.colour(kind, fallback[kind])}"
        return kind


class FleetWatch(App[None]):
    """A read-only view of a fleet on the bus."""

    TITLE = "emir-console watch"
    CSS = """
    Screen { layout: vertical; }
    #main { height: 1fr; }
    #robots { width: 1fr; min-width: 38; }
    #side { width: 1fr; min-width: 40; }
    TimePlot { height: 1fr; min-height: 5; max-height: 12; }
    ToastRack { dock: top; align: right top; margin-bottom: 0; margin-top: 1; }
    """
    BINDINGS = [
        Binding("space", "estop", "FLEET E-STOP", id="estop", priority=True,
                tooltip="stop every robot of the fleet (the driving console obeys)"),
        Binding("q", "quit", "Quit", id="quit", tooltip="leave watch (the robots go on)"),
        Binding("ctrl+c", "quit", "Quit", id="quit_ctrl_c", show=False, priority=True),
    ]  # fmt: skip

    def __init__(
        self, watcher: BusWatcher, *, theme: str | None = None, clock=time.monotonic
    ) -> None:
        super().__init__()
        self.watcher = watcher
        self.clock = clock
        self._requested_theme = theme
        self._names: tuple[str, ...] = ()
        self._last_seq: int | None = None
        self._last_t_s: float | None = None
        self._events_seen = 0
        self._event_toasts = EventToasts()
        self._plots_drawn_s = float("-inf")
        self._driver_seen: str | None = None
        self._connected_seen: bool | None = None
        self.estops_sent = 0
        self._why_not = "connecting"
        self._probed_s = float("-inf")

    def compose(self) -> ComposeResult:
        with Horizontal(id="main"):
            yield Vertical(id="robots")
            with Vertical(id="side"):
                yield from side_column(())
        yield BusStatus(id="bus-status")
        yield DriveStatus(id="drive")
        yield Footer()

    def on_mount(self) -> None:
        loaded, failures = load_themes()
        for theme in loaded:
            self.register_theme(theme)
        wanted = self._requested_theme or DEFAULT_THEME
        self.theme = wanted if wanted in self.available_themes else DEFAULT_THEME
        for failure in failures:
            self.notify(failure, severity="error")
        self.sub_title = f"WATCHING fleet {self.watcher.keys.fleet} (read-only)"
        self.set_interval(1 / REFRESH_HZ, self.redraw)

    def on_resize(self, event) -> None:
        fit_panels(self, max(1, len(self._names)), event.size.height - 1)

    # ---------------------------------------------------------------- redraw

    def redraw(self) -> None:
        try:
            self._redraw()
        except NoMatches:
            if self.is_running and not self._closing:
                raise

    def _redraw(self) -> None:
        state = self.watcher.state()
        now = self.clock()
        connected = self.watcher.connected
        driver = state.driver
        self._tell_changes(connected, None if driver is None else driver.console_id)
        snap = state.snapshot
        if snap is not None and snap.seq != self._last_seq:
            self._show(snap)
        for event in state.events:
            if event.seq > self._events_seen:
                self._events_seen = event.seq
                toast = self._event_toasts.toast(event)
                if toast is not None:
                    self.notify(toast.message, severity=toast.severity, timeout=toast.timeout_s)
        parts: list[tuple[str, str]] = [
            (f"fleet {self.watcher.keys.fleet} ", "bold"),
            (f"via {', '.join(self.watcher.options.connect)}  ", "dim"),
        ]
        if not connected:
            self._probe(now)
            parts.append((f"NO BUS: {self._why_not}; retrying", "error"))
        elif driver is None:
            parts.append(("no driving console on the bus", "warning"))
        elif len(state.drivers) > 1:
            ids = ", ".join(c.console_id for c in state.drivers)
            parts.append((f"{len(state.drivers)} CONSOLES DRIVE this fleet ({ids}):"
                          " their figures interleave; stop all but one", "error"))  # fmt: skip
        else:
            parts.append((f"driven by {driver.console_id}", "bold"))
        age = None if state.snapshot_rx_s is None else now - state.snapshot_rx_s
        if age is not None and age > DRIVER_SILENT_S:
            parts.append((f"  last step {age:.0f} s ago: the figures are old", "error"))
        watchers = sum(1 for c in state.consoles.values() if not c.drives)
        if watchers:
            parts.append((f"  {watchers} other watcher{'s' * (watchers > 1)}", "dim"))
        if state.bad_payloads:
            parts.append((f"  {state.bad_payloads} unreadable messages", "warning"))
        self.query_one(BusStatus).show(parts)

    def _probe(self, now: float) -> None:
        """Find out why there is no bus (a TCP probe: off the UI thread, every 5 s)."""
        if now - self._probed_s < 5.0:
            return
        self._probed_s = now

        def probe() -> None:
            self._why_not = self.watcher.why_not_connected()

        self.run_worker(probe, thread=True, group="probe", exclusive=True)

    def _tell_changes(self, connected: bool, driver: str | None) -> None:
        if self._connected_seen is not None and connected != self._connected_seen:
            if connected:
                self.notify("back on the bus")
            else:
                self.notify("lost the bus: retrying", severity="error", timeout=10)
        self._connected_seen = connected
        if driver != self._driver_seen:
            if driver is None and self._driver_seen is not None:
                self.notify(
                    f"the driving console {self._driver_seen} left the bus",
                    severity="error",
                    timeout=10,
                )
            elif driver is not None:
                self.notify(f"driven by {driver}")
            self._driver_seen = driver

    def _show(self, snap: LoopSnapshot) -> None:
        if self._last_t_s is not None and snap.t_s < self._last_t_s:
            # A new run (the driver restarted): the plots start afresh.
            for plot in self.query(TimePlot):
                plot.samples.clear()
        self._last_seq = snap.seq
        self._last_t_s = snap.t_s
        names = tuple(view.name for view in snap.robots)
        if names != self._names:
            self._mount_panels(names)
        self._plots_drawn_s = show_snapshot(self, snap, self._plots_drawn_s)
        self.query_one(DriveStatus).show(
            snap, source="driver", gamepad=None, recording=None, simulated=False
        )

    def _mount_panels(self, names: tuple[str, ...]) -> None:
        robots = self.query_one("#robots", Vertical)
        robots.remove_children()
        self._names = names
        robots.mount_all(robot_panels(names))
        retitle_plots(self, names)
        fit_panels(self, len(names), self.size.height - 1)

    # ---------------------------------------------------------------- actions

    def action_estop(self) -> None:
        try:
            self.watcher.estop()
        except BusError as exc:
            self.notify(f"e-stop NOT sent: {exc}", severity="error", timeout=10)
            return
        except Exception as exc:  # the bus is down: say so, loudly
            self.notify(
                f"e-stop NOT sent ({type(exc).__name__}: {exc}); stop the robots at the"
                " driving console",
                severity="error",
                timeout=10,
            )
            return
        self.estops_sent += 1
        if self.watcher.connected:
            self.notify("fleet e-stop sent: every robot stops", severity="warning")
        else:
            self.notify(
                "fleet e-stop put, but the bus is lost: it may not arrive. Stop the robots"
                " at the driving console",
                severity="error",
                timeout=10,
            )


def make_watch_app(watcher: BusWatcher, *, theme: str | None = None) -> FleetWatch:
    return FleetWatch(watcher, theme=theme)

"""The operator console: a Textual app that renders snapshots and posts intents.

The UI never writes bytes to a robot. It reads ``session.loop.snapshot`` a
few times a second and redraws; every key becomes an intent for the control
loop (design.md). The loop runs in its own thread, so a busy or frozen UI
cannot stop the robots' heartbeat, and on any way out — q, a hang-up, a
signal, a crash — every robot is sent ``stop``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import os
import signal
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding
from textual.command import CommandInput, CommandPalette
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.message import Message
from textual.screen import ModalScreen, Screen
from textual.widgets import Footer
from textual.worker import Worker, WorkerState

from emir_console import control
from emir_console.config import save_gains
from emir_console.formation import CONTROLLERS, FormationMode
from emir_console.gains import default_config, to_toml
from emir_console.screens import ArenaScreen, ConfirmScreen, GainsScreen, HelpScreen
from emir_console.session import Session
from emir_console.theming import DEFAULT_THEME, load_themes, remember_theme
from emir_console.widgets.drive_status import DriveStatus
from emir_console.widgets.event_toasts import EventToasts
from emir_console.widgets.fleet_view import robot_panels, show_snapshot, side_column
from emir_console.widgets.layout import fit_panels

TURN_LIMITS_PCT = (5, 10, 15, 20, 30)
"""The turn limits the palette offers (10 % is the thesis's; 30 % for sharp turns)."""
REFRESH_HZ = 5.0
"""Redraw rate: enough to follow a 5 Hz loop, modest over SSH."""


@dataclass
class GamepadButton(Message):
    """A mapped gamepad button was pressed (posted from the gamepad thread)."""

    action: str


class EmirConsole(App[None]):
    """The eMIR operator console."""

    TITLE = "emir-console"
    CSS = """
    Screen { layout: vertical; }
    #main { height: 1fr; }
    #robots { width: 1fr; min-width: 38; }
    #side { width: 1fr; min-width: 40; }
    TimePlot { height: 1fr; min-height: 5; max-height: 12; }
    /* Toasts at the top right, so they never hide the drive line; over a dialog, at
       the bottom right, below it (the dialogs leave those rows free), so that they
       never cover its title. */
    ToastRack { dock: top; align: right top; margin-bottom: 0; margin-top: 1; }
    ModalScreen ToastRack { dock: bottom; align: right bottom; margin-top: 0; margin-bottom: 0; }
    """
    BINDINGS = [
        # Each tooltip is the key's line in the help screen (screens/help.py builds the
        # table from these), so the keys on screen are the keys that work. The footer
        # shows those with show=True in this order.
        Binding("up,w", "drive(0, 1)", "Faster", id="faster", show=False, priority=True,
                tooltip="speed Y + 10 %"),
        Binding("down,s", "drive(0, -1)", "Slower", id="slower", show=False, priority=True,
                tooltip="speed Y − 10 %"),
        Binding("left,a", "drive(1, 0)", "Left", id="left", show=False, priority=True,
                tooltip="turn X + 20 (left is +)"),
        Binding("right,d", "drive(-1, 0)", "Right", id="right", show=False, priority=True,
                tooltip="turn X − 20"),
        Binding("c", "straight", "Straight", id="straight", show=False,
                tooltip="turn back to straight (X = 0)"),
        Binding("q", "quit_console", "Quit", id="quit",
                tooltip="quit: every robot is stopped first"),
        Binding("ctrl+c", "quit_console", "Quit", id="quit_ctrl_c", show=False, priority=True,
                tooltip="quit: every robot is stopped first"),
        Binding("space", "stop_all", "STOP", id="stop", priority=True,
                tooltip="**stop everything**: set-point to zero, every robot stopped, "
                "formation off"),
        Binding("b", "formation('behind')", "Behind", id="behind",
                tooltip="formation behind (also re-arms a broken formation)"),
        Binding("n", "formation('beside')", "Beside", id="beside",
                tooltip="formation beside (also re-arms a broken formation)"),
        Binding("o", "formation('off')", "Off", id="off",
                tooltip="formation off: drive the leader alone"),
        Binding("h", "beep", "Beep", id="beep", tooltip="every robot beeps"),
        Binding("question_mark,f1", "help", "Help", id="help", tooltip="this help"),
        Binding("x", "turn_off", "Turn off", id="turn_off",
                tooltip="turn every robot off (asks first)"),
        Binding("r", "record", "Rec", id="record",
                tooltip="start / stop recording a log (`emir-console replay FILE`)"),
        Binding("t", "toggle_controller", "Controller", id="controller", show=False,
                tooltip="switch controller (default ↔ thesis)"),
        Binding("g", "gains", "Gains", id="gains", show=False,
                tooltip="tune the controller's gains live (and save them to the config)"),
        Binding("v", "arena", "Arena", id="arena", show=False,
                tooltip="arena view (simulator only)"),
    ]  # fmt: skip

    def __init__(self, session: Session, *, theme: str | None = None) -> None:
        super().__init__()
        self.session = session
        self._requested_theme = theme
        self._events_seen = 0
        self._event_toasts = EventToasts()
        self._last_seq = -1
        self._plots_drawn_s = float("-inf")
        self._tmux_attached = False
        self._gamepad_seen: str | None = None
        """True once a tmux client was seen attached (a detach then stops the robots)."""
        self._theme_failures: list[str] = []
        self._loop_worker: Worker[None] | None = None
        """The Textual thread worker running the control loop (None: the session runs it)."""
        self._leaving = False
        self._bus_failures_seen = 0
        self._bus_not_joined_seen: str | None = None
        self._bus_rivals_seen: tuple[str, ...] = ()

    # ---------------------------------------------------------------- layout

    def compose(self) -> ComposeResult:
        names = self.session.robot_names
        with Horizontal(id="main"):
            with Vertical(id="robots"):
                yield from robot_panels(names)
            with Vertical(id="side"):
                yield from side_column(names)
        yield DriveStatus(id="drive")
        yield Footer()

    def on_mount(self) -> None:
        loaded, self._theme_failures = load_themes()
        for theme in loaded:
            self.register_theme(theme)
        wanted = self._requested_theme or DEFAULT_THEME
        if wanted in self.available_themes:
            self.theme = wanted
        else:
            self.notify(
                f"theme {wanted!r} not found; choose one with Ctrl+P → Theme", severity="error"
            )
            self.theme = DEFAULT_THEME if DEFAULT_THEME in self.available_themes else self.theme
        for failure in self._theme_failures:
            self.notify(failure, severity="error")
        self.theme_changed_signal.subscribe(self, lambda theme: remember_theme(theme.name))
        self._install_signal_handlers()
        loop = self.session.loop
        if loop is not None and self.session.app_runs_loop and not loop.started:
            # The loop's own pacing blocks: a thread worker, whose state is ours to see.
            self._loop_worker = self.run_worker(
                loop.run, name="control-loop", group="control", thread=True, exit_on_error=False
            )
        self.set_interval(1 / REFRESH_HZ, self.redraw)
        if os.environ.get("TMUX"):
            self.set_interval(1.0, self._check_tmux_attached)
        self._fit_to_size(self.size.width, self.size.height)
        parts = ["SIMULATED robots"] if self.session.simulated else []
        bus = self.session.bus
        if bus is not None:
            parts.append(f"bus: fleet {bus.keys.fleet} at {bus.endpoints}")
        if parts:
            self.sub_title = " · ".join(parts)

    def _install_signal_handlers(self) -> None:
        """A dropped SSH session (SIGHUP), SIGTERM or SIGINT stops the robots, exits cleanly."""
        loop = asyncio.get_running_loop()
        for sig in (getattr(signal, "SIGHUP", None), signal.SIGTERM, signal.SIGINT):
            if sig is not None:
                # Not on Windows, nor outside the main thread (tests): nothing to do.
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, self._hang_up)

    def _hang_up(self) -> None:
        self._stop_robots_now()
        self.run_worker(self._leave(), group="quit", exclusive=True)

    def on_unmount(self) -> None:
        """However the app ends (a crash included), its loop worker must end too: it
        sends stop on its way out, and asyncio waits for the worker's thread."""
        if self._loop_worker is not None and self.session.loop is not None:
            self.session.loop.request_stop()

    def on_worker_state_changed(self, event: Worker.StateChanged) -> None:
        """The control loop's worker ended: say so, and make sure every robot stopped."""
        if event.worker is not self._loop_worker or self._leaving:
            return
        if event.state is WorkerState.ERROR:
            loop = self.session.loop
            if loop is not None:
                loop.stop_all_robots()  # run() stopped them on its way out; once more
            error = event.worker.error
            self.notify(
                f"the control loop failed ({type(error).__name__}: {error});"
                " every robot was sent stop. Restart emir-console to drive again.",
                title="control loop stopped",
                severity="error",
                timeout=3600,
            )
        elif event.state in (WorkerState.SUCCESS, WorkerState.CANCELLED):
            self.notify(
                "the control loop ended; every robot was sent stop",
                severity="error",
                timeout=3600,
            )

    def _check_tmux_attached(self) -> None:
        """Inside tmux a dropped SSH session sends no SIGHUP: stop when nobody is attached."""
        try:
            out = subprocess.run(
                [
                    "tmux",
                    "display-message",
                    "-p",
                    "-t",
                    os.environ.get("TMUX_PANE", ""),
                    "#{session_attached}",
                ],
                capture_output=True,
                text=True,
                timeout=1.0,
                check=False,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return
        if not out.isdigit():
            return
        attached = int(out) > 0
        if self._tmux_attached and not attached:  # the last client went away
            self.session.keyboard.zero()
            self._post(control.StopAll("tmux session detached: nobody is watching"))
        self._tmux_attached = attached

    def on_resize(self, event) -> None:
        self._fit_to_size(event.size.width, event.size.height)

    def _fit_to_size(self, width: int, height: int) -> None:
        """Degrade gracefully on small terminals (80 × 24 over SSH)."""
        fit_panels(self, len(self.session.robot_names), height)

    # ---------------------------------------------------------------- redraw

    def redraw(self) -> None:
        """The periodic redraw; quiet while the app is closing.

        Textual removes the screens' widgets before it stops the app's timers
        (field-notes.md), so a tick can land on an empty screen on the way out.
        """
        try:
            self._redraw()
        except NoMatches:
            # Textual clears ``is_running`` before it prunes the screens, and
            # prunes them a widget at a time: a half-emptied default screen
            # is the teardown, not a bug.
            if self.is_running and not self._closing:
                raise  # a real missing widget while the app runs

    def _redraw(self) -> None:
        loop = self.session.loop
        snap = None if loop is None else loop.snapshot
        if snap is None or snap.seq == self._last_seq:
            return
        self._last_seq = snap.seq
        self._plots_drawn_s = show_snapshot(self, snap, self._plots_drawn_s)
        drive = self.session.drive
        gamepad = self.session.gamepad
        pad_name = gamepad.device_name if gamepad is not None else None
        if pad_name != self._gamepad_seen:
            if pad_name:
                self.notify(f"gamepad connected: {pad_name} (left stick drives)")
            elif self._gamepad_seen:
                self.notify("gamepad disconnected: the leader stops", severity="warning")
            self._gamepad_seen = pad_name
        recorder = self.session.recorder
        self.query_one(DriveStatus).show(
            snap,
            source=drive.active if drive is not None else "keyboard",
            gamepad=gamepad.device_name if gamepad is not None else None,
            recording=recorder.path.name if recorder is not None else None,
            simulated=self.session.simulated,
            bus=self._bus_line(),
        )
        for event in snap.events:
            if event.seq > self._events_seen:
                self._events_seen = event.seq
                toast = self._event_toasts.toast(event)
                if toast is not None:
                    self.notify(toast.message, severity=toast.severity, timeout=toast.timeout_s)

    def _bus_line(self) -> str | None:
        """The bus on the drive line; a failing bus is a warning (the robots go on)."""
        bus = self.session.bus
        if bus is None:
            return None
        stats = bus.stats
        if stats.failed > self._bus_failures_seen:
            # The first failure seen, then each hundred more (several may come between
            # two redraws: "== 1" missed the first warning altogether).
            first = self._bus_failures_seen == 0
            hundreds = stats.failed // 100 > self._bus_failures_seen // 100
            self._bus_failures_seen = stats.failed
            if first or hundreds:
                self.notify(
                    f"the bus failed to publish ({stats.last_error}); the robots are unaffected",
                    severity="warning",
                )
        if stats.not_joined != self._bus_not_joined_seen:
            self._bus_not_joined_seen = stats.not_joined
            if stats.not_joined is not None:
                self.notify(f"the bus: {stats.not_joined}", severity="warning", timeout=15)
        rivals = bus.other_drivers
        if rivals != self._bus_rivals_seen:
            self._bus_rivals_seen = rivals
            if rivals:
                self.notify(
                    f"another console drives fleet {bus.keys.fleet} on this bus"
                    f" ({', '.join(rivals)}): watchers see both; give one another --fleet",
                    severity="error",
                    timeout=20,
                )
        if rivals:
            return f"bus: {len(rivals) + 1} CONSOLES DRIVE fleet {bus.keys.fleet}"
        if stats.not_joined is not None:
            return "bus: NOT JOINED (its router or peers refuse or do not answer)"
        line = f"bus: {bus.watchers} watching"
        if stats.dropped:
            line += f" · {stats.dropped} dropped"
        return line

    # ---------------------------------------------------------------- intents

    def _post(self, intent: control.Intent) -> None:
        if self.session.loop is not None:
            self.session.loop.post(intent)

    def _stop_robots_now(self) -> None:
        self.session.keyboard.zero()
        if self.session.loop is not None:
            self.session.loop.post(control.StopAll("quit"))
            self.session.loop.stop_all_robots()

    async def action_quit_console(self) -> None:
        """Stop every robot, end the control loop, then leave."""
        self._stop_robots_now()
        await self._leave()

    async def _leave(self) -> None:
        """End the loop (it sends stop on its way out) and wait for it, then exit."""
        if self._leaving:
            return
        self._leaving = True
        loop = self.session.loop
        if loop is not None:
            # Off the UI thread: the wait is at most a loop period, bounded at 2 s.
            await asyncio.to_thread(loop.stop)
        self.exit()

    DRIVE_ACTIONS = frozenset({"drive", "straight"})
    """The keys' driving actions: bound with priority on the console's own screens (the
    arena's too), so that no panel takes the arrows from the driver."""

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """Over a dialog (help, gains, the palette, a confirmation) the keys do not drive:
        its arrows move its list, its field's cursor or its scroll. With the priority
        binding they drove the leader under the dialog (Ctrl+P, Down reversed it at
        −10 %; Left in a gains field spun it). Space stops from every one of them (its
        fields and the palette's search box leave it to the stop binding)."""
        return not (action in self.DRIVE_ACTIONS and isinstance(self.screen, ModalScreen))

    def action_command_palette(self) -> None:
        """Textual's palette, its search box leaving Space to the stop key (an Input
        takes every printable key: in the palette Space typed a space and stopped
        nothing, the one place it did not stop)."""
        if self.use_command_palette and not CommandPalette.is_open(self):
            self.push_screen(StopKeyPalette(id="--command-palette"))

    def action_stop_all(self) -> None:
        """Stop now: the stop goes out at once, not at the loop's next step."""
        self.session.keyboard.zero()
        self._post(control.StopAll("Space pressed"))
        if self.session.loop is not None:
            # The one place besides quitting where the UI sends directly: a stop
            # must not wait up to a loop period (sends are thread-safe).
            self.session.loop.stop_all_robots()

    def action_formation(self, mode: str) -> None:
        self._post(control.SetFormation(FormationMode(mode)))

    def action_turn_limit(self, pct: float) -> None:
        """The leader's largest turn rate r, live (as --turn-limit at start)."""
        self._post(control.SetTurnLimit(pct))

    def action_beep(self) -> None:
        self._post(control.Beep(3))
        self.notify("beep sent to every robot", timeout=2)

    def action_turn_off(self) -> None:
        def answered(yes: bool | None) -> None:
            if yes:
                self.session.keyboard.zero()
                self._post(control.TurnOff())

        self.push_screen(
            ConfirmScreen("Turn every robot OFF? They must be switched on by hand.", "Turn off"),
            answered,
        )

    def action_record(self) -> None:
        if self.session.recorder is None:
            try:
                path = self.session.start_recording()
            except Exception as exc:  # a full disk must not take the console down
                self.notify(f"cannot record: {exc}", severity="error")
                return
            self.notify(f"recording to {path}")
        else:
            path = self.session.stop_recording()
            self.notify(f"recording saved: {path} (emir-console replay {path})")

    def action_help(self) -> None:
        self.push_screen(HelpScreen(self.BINDINGS))

    def action_toggle_controller(self) -> None:
        snap = None if self.session.loop is None else self.session.loop.snapshot
        current = snap.controller if snap is not None else self.session.options.controller
        others = [c for c in CONTROLLERS if c != current]
        self._post(control.SetController(others[0]))

    def action_gains(self) -> None:
        loop = self.session.loop
        if loop is None:
            return
        name = loop.controller_name
        config = loop.controller_config(name) or default_config(name)

        def done(result: tuple[str, Any] | None) -> None:
            if result is None:
                return
            how, new_config = result
            self._post(control.SetControllerConfig(name, new_config))
            if how == "save":
                path = self.session.options.config_path
                try:
                    save_gains(path, name, to_toml(name, new_config))
                except OSError as exc:
                    self.notify(f"gains applied, not saved: {exc}", severity="error")
                    return
                self.notify(f"gains applied and saved to {path}")
            else:
                self.notify("gains applied")

        self.push_screen(GainsScreen(name, config), done)

    def action_arena(self) -> None:
        if self.session.server is None:
            self.notify("the arena view shows simulated robots only", severity="warning")
            return
        self.push_screen(ArenaScreen(self.session))

    def action_drive(self, dx: int, dy: int) -> None:
        self.session.keyboard.step(dx=dx, dy=dy)

    def action_straight(self) -> None:
        self.session.keyboard.zero_turn()

    def on_gamepad_button(self, message: GamepadButton) -> None:
        actions = {
            "stop": self.action_stop_all,
            "formation_behind": lambda: self.action_formation("behind"),
            "formation_beside": lambda: self.action_formation("beside"),
            "formation_off": lambda: self.action_formation("off"),
            "beep": self.action_beep,
            "turn_off": self.action_turn_off,
        }
        action = actions.get(message.action)
        if action is not None:
            action()

    # ---------------------------------------------------------------- palette

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        yield from super().get_system_commands(screen)
        yield SystemCommand(
            "Stop everything", "Every robot stops; formation off", self.action_stop_all
        )
        yield SystemCommand(
            "Formation behind", "Followers drive behind", lambda: self.action_formation("behind")
        )
        yield SystemCommand(
            "Formation beside",
            "Followers drive on the left",
            lambda: self.action_formation("beside"),
        )
        yield SystemCommand(
            "Formation off", "Followers hold still", lambda: self.action_formation("off")
        )
        yield SystemCommand("Beep", "Every robot beeps", self.action_beep)
        yield SystemCommand("Turn robots off", "Asks first", self.action_turn_off)
        yield SystemCommand("Record start/stop", "A JSON Lines log of the run", self.action_record)
        yield SystemCommand("Switch controller", "default ↔ thesis", self.action_toggle_controller)
        yield SystemCommand("Tune gains", "Edit the controller's gains live", self.action_gains)
        yield SystemCommand("Arena view", "Simulated robots from above", self.action_arena)
        yield SystemCommand("Help: keys", "The driving scheme and every key", self.action_help)
        snap = self.session.loop.snapshot if self.session.loop is not None else None
        now = f"now {snap.turn_limit_pct:g} %; " if snap is not None else ""
        for pct in TURN_LIMITS_PCT:
            yield SystemCommand(
                f"Turn limit {pct} %",
                f"The leader's largest turn r ({now}behind, the governor may hold it lower)",
                functools.partial(self.action_turn_limit, pct),
            )


def make_app(session: Session, *, theme: str | None = None) -> EmirConsole:
    """The app factory the CLI and the tests share."""
    app = EmirConsole(session, theme=theme)
    return app


class StopKeyPalette(CommandPalette):
    """The command palette whose search box never takes Space (search without spaces:
    its matching is fuzzy), so that the console's priority stop binding still fires."""

    def on_mount(self) -> None:
        field = self.query_one(CommandInput)
        takes = field.check_consume_key
        field.check_consume_key = lambda key, character: (
            key != "space"
            and takes(  # type: ignore[method-assign]
                key, character
            )
        )

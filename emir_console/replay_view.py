"""A recorded run played back in the console's own panels and plots.

:class:`~emir_console.recorded.RecordedRun` rebuilds the snapshots from a log;
:class:`ReplayApp` is the console with a player instead of robots:
Space plays and pauses, ←/→ seek 5 s, Home/End jump, +/- change the speed.
"""

from __future__ import annotations

import time
from pathlib import Path

from textual.binding import Binding
from textual.widgets import Static

from emir_console.app import EmirConsole
from emir_console.joystick import KeyboardJoystick
from emir_console.recorded import Player, RecordedRun
from emir_console.session import DriveSources, SessionOptions
from emir_console.snapshot import LoopSnapshot

__all__ = ["Player", "RecordedRun", "ReplayApp", "ReplaySession", "run_viewer"]


class _ReplayLoop:
    """Stands where the control loop is: its snapshot is the player's moment."""

    def __init__(self, player: Player) -> None:
        self.player = player

    @property
    def snapshot(self) -> LoopSnapshot:
        return self.player.run.snapshot_at(self.player.position_s())

    def post(self, intent: object) -> None:  # a recording takes no orders
        pass

    def stop_all_robots(self) -> None:
        pass

    def request_stop(self) -> None:
        pass

    def stop(self, timeout_s: float = 2.0) -> bool:
        return True


class ReplaySession:
    """What the app needs of a session, read from a log."""

    gamepad = None
    phone = None
    recorder = None
    server = None
    bus = None  # a recording publishes nothing
    app_runs_loop = False  # a replay drives no robot: there is no control loop to run

    def __init__(self, run: RecordedRun, clock=time.monotonic) -> None:
        self.run = run
        self.player = Player(run, clock)
        self.loop = _ReplayLoop(self.player)
        self.robot_names = list(run.robots)
        self.simulated = run.source == "simulated"
        self.keyboard = KeyboardJoystick()
        self.drive = DriveSources(self.keyboard, [])
        self.drive.active = "replay"
        self.options = SessionOptions(gamepad=False)

    def shutdown(self) -> None:
        pass


class ReplayApp(EmirConsole, inherit_bindings=False):
    """The console's panels and plots over a recorded run."""

    CSS = (
        EmirConsole.CSS
        + """
    #replay-bar { height: 1; background: $accent; color: $text; text-style: bold; }
    """
    )
    BINDINGS = [
        Binding("space", "play_pause", "Play/pause", priority=True),
        Binding("left", "seek(-5)", "-5 s", priority=True),
        Binding("right", "seek(5)", "+5 s", priority=True),
        Binding("home", "seek_to('start')", "Start"),
        Binding("end", "seek_to('end')", "End"),
        Binding("plus,equals_sign", "speed(1)", "Faster"),
        Binding("minus", "speed(-1)", "Slower"),
        Binding("q,ctrl+c", "quit_replay", "Quit", priority=True),
    ]

    def __init__(self, session: ReplaySession, *, theme: str | None = None) -> None:
        super().__init__(session, theme=theme)  # type: ignore[arg-type]
        self.replay = session

    def compose(self):
        yield Static(id="replay-bar")
        yield from super().compose()

    def on_mount(self) -> None:
        super().on_mount()
        self._plot_index = -1

    def redraw(self) -> None:
        player = self.replay.player
        run = self.replay.run
        index = run.step_index(player.position_s())
        if index < self._plot_index:
            self._refill_plots()
        else:
            # Playing faster than the redraw rate skips steps: plot them all.
            follower = run.robots[1] if len(run.robots) > 1 else None
            for k in range(self._plot_index + 1, index):
                self._plot_step(k, follower)
        self._plot_index = index
        super().redraw()
        state = "playing" if player.playing else "paused"
        self.query_one("#replay-bar", Static).update(
            f" REPLAY {run.path.name}  {state}  {player.t_s - run.start_s:6.1f} /"
            f" {run.end_s - run.start_s:.1f} s  ×{player.speed:g}"
            "   Space play/pause  ←/→ 5 s  Home/End  +/- speed  q quit"
        )

    def _plot_step(self, k: int, follower: str | None) -> None:
        """Plot step ``k`` as the live console plotted it (the same RobotView figures)."""
        run = self.replay.run
        t_s = run.step_times[k]
        view = run.snapshot_at(t_s).robots[1] if follower else None
        self.query_one("#gap-plot").add(t_s, None if view is None else view.measured_gap_cm)
        self.query_one("#heading-plot").add(
            t_s, None if view is None else view.relative_heading_deg
        )

    def _refill_plots(self) -> None:
        """After a seek the plots show the 30 s before the new position."""
        run = self.replay.run
        t_now = self.replay.player.t_s
        gap_plot = self.query_one("#gap-plot")
        heading_plot = self.query_one("#heading-plot")
        gap_plot.samples.clear()
        heading_plot.samples.clear()
        follower = run.robots[1] if len(run.robots) > 1 else None
        index = run.step_index(t_now)
        for k in range(run.step_index(t_now - gap_plot.window_s), index):
            self._plot_step(k, follower)
        self._plot_index = index - 1
        self._last_seq = -1
        self._plots_drawn_s = float("-inf")
        # Events before the new position were told already; do not toast them again.
        self._events_seen = max((e.seq for e in run.events if e.t_s <= t_now), default=0)

    def action_play_pause(self) -> None:
        self.replay.player.toggle()
        self.redraw()

    def action_seek(self, delta_s: float) -> None:
        player = self.replay.player
        player.seek(player.position_s() + delta_s)
        self._refill_plots()
        self.redraw()

    def action_seek_to(self, where: str) -> None:
        run = self.replay.run
        self.replay.player.seek(run.start_s if where == "start" else run.end_s)
        self._refill_plots()
        self.redraw()

    def action_speed(self, steps: int) -> None:
        self.replay.player.faster(steps)
        self.redraw()

    def action_quit_replay(self) -> None:
        self.exit()

    def get_system_commands(self, screen):  # the robots' actions do not apply to a log
        yield from super(EmirConsole, self).get_system_commands(screen)


def run_viewer(path: str | Path, theme: str | None = None) -> None:
    """Open the viewer on a log (blocks until the operator quits)."""
    session = ReplaySession(RecordedRun.load(path))
    ReplayApp(session, theme=theme).run()

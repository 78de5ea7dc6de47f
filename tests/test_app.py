"""The console UI: keys become intents the robots obey; quitting stops every robot.

Live tests run the real app on simulated robots served on loopback TCP and
reached through the real RobotLink; snapshot tests render a frozen run
(seeded simulator, virtual clock) at 80 × 24 and 120 × 36.
"""

from __future__ import annotations

import functools
import json
import socket
from pathlib import Path

import pytest
from textual.worker import WorkerState

from emir_console.app import make_app
from emir_console.control import ControlLoop, LoopConfig
from emir_console.formation import FormationMode
from emir_console.joystick import KeyboardJoystick, ScriptedJoystick, ScriptRow
from emir_console.link import VirtualLink
from emir_console.session import DriveSources, Session, SessionOptions
from emir_console.widgets.formation_panel import FormationPanel
from emir_console.widgets.robot_panel import RobotPanel
from tests.conftest import until


@pytest.fixture(autouse=True)
def _private_config(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))


def live_session(tmp_path: Path, **options) -> Session:
    return Session(
        SessionOptions(
            gamepad=False, log_dir=tmp_path / "runs", config_path=tmp_path / "c.toml", **options
        )
    ).start(run_loop=False)  # as the console does: the app runs the loop in a worker


def firmware(session: Session, name: str):
    return session.server.world.firmware(name)


@pytest.mark.parametrize(
    ("formation", "place"),
    [
        (FormationMode.BEHIND, "behind"),
        (FormationMode.BESIDE, "left"),
        (FormationMode.OFF, "behind"),
    ],
)
def test_simulated_robots_start_placed_for_the_formation_asked_for(
    tmp_path, formation, place
) -> None:
    """``emir-console --formation beside`` on simulated robots: started in a column, as
    they once were whatever the formation, the follower never saw the leader's flank
    and searched for it until the operator gave up."""
    session = live_session(tmp_path, formation=formation)
    try:
        world = session.server.world
        x, y = world.pose("red").to_local(world.pose("blue").x_m, world.pose("blue").y_m)
        if place == "behind":
            assert x < -0.3 and abs(y) < 0.05
        else:  # on the leader's left, its right flank 17 cm from the leader's left flank
            assert abs(x) < 0.05 and y == pytest.approx(0.25 + 0.17, abs=0.02)
    finally:
        session.shutdown()


async def test_keys_drive_the_leader_and_the_formation_follows(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            loop = session.loop
            assert await until(pilot, lambda: loop.snapshot is not None)
            await pilot.press("b")
            assert await until(pilot, lambda: loop.snapshot.formation is FormationMode.BEHIND)
            assert await until(pilot, lambda: loop.snapshot.armed)
            await pilot.press("up", "up", "up", "left")
            # The operator asks v 30 r 10; behind, the governor holds the turn to an arc
            # the follower can follow (r ≤ 1 % at v 30, R ≥ 1.67 m) and says so.
            assert await until(pilot, lambda: loop.snapshot.leader_request == (30, 10))
            assert await until(pilot, lambda: loop.snapshot.leader_command == (30, 1))
            assert await until(pilot, lambda: loop.snapshot.robots[1].terms is not None)
            # What the robots received: moves for the leader and the follower.
            assert await until(
                pilot, lambda: firmware(session, "red").commands_received["move"] > 0
            )
            assert await until(
                pilot, lambda: firmware(session, "blue").commands_received["move"] > 0
            )
            # What the screen shows.
            formation_panel = app.query_one(FormationPanel)
            assert await until(pilot, lambda: "behind" in str(formation_panel.border_title))
            drive = app.query_one("#drive")
            assert await until(pilot, lambda: "X +20 Y +30 → v +30 r +1" in drive.render().plain)
            assert "turn held to +1 %" in drive.render().plain
            panel = app.query_one("#robot-red", RobotPanel)
            assert await until(pilot, lambda: "cmd +30/+1" in panel.render().plain)
            # Space stops everything at once.
            await pilot.press("space")
            assert await until(pilot, lambda: loop.snapshot.leader_command == (0, 0))
            assert loop.snapshot.formation is FormationMode.OFF
            assert session.keyboard.setpoint == (0, 0)
            await pilot.press("up")
            await pilot.press("q")
    finally:
        session.shutdown()
    with session.server.lock:
        for name in ("red", "blue"):
            assert firmware(session, name).mode == 0
            assert firmware(session, name).commands_received["stop"] > 0


def stops_received(session: Session) -> dict[str, int]:
    with session.server.lock:
        return {n: firmware(session, n).commands_received["stop"] for n in session.robot_names}


def wait_for(condition, timeout_s: float = 3.0) -> bool:
    """Poll ``condition`` off the app (after it has exited), up to a generous deadline."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


async def drive_the_leader(pilot, session: Session, *keys: str) -> dict[str, int]:
    """Once the loop is armed, press ``keys`` (default: ↑ three times, 30 %) and wait
    until the leader really moves; returns the stop packets each robot had by then."""
    loop = session.loop
    assert await until(pilot, lambda: loop.snapshot is not None and loop.snapshot.armed)
    await pilot.press(*(keys or ("up", "up", "up")))
    leader = session.robot_names[0]
    assert await until(pilot, lambda: firmware(session, leader).mode != 0, 30.0), _why_still(
        session
    )
    return stops_received(session)


def _why_still(session: Session) -> str:
    """What the loop says when the leader has not moved: for a failure's message."""
    snap = session.loop.snapshot
    if snap is None:
        return "no loop snapshot"
    states = {r.name: (r.terms.state.value if r.terms else None) for r in snap.robots[1:]}
    return (
        f"formation {snap.formation}, broken {snap.broken!r}, asked {snap.leader_request},"
        f" sent {snap.leader_command}, governor {snap.governor}, followers {states}"
    )


@pytest.mark.parametrize("calibrated", [False, True])
async def test_a_followers_title_says_whether_its_rangers_are_calibrated(
    tmp_path, calibrated: bool
) -> None:
    """Uncalibrated, a follower's pair reads the gap off by its own offsets, which no
    ranger of the pair sees: the panel says so, and the README says what to run."""
    from emir_console.calibration import RangerCorrection, RobotCalibration

    calibration = (
        {"blue": RobotCalibration({"dd": RangerCorrection(1.0, -0.5)})} if calibrated else {}
    )
    session = live_session(tmp_path, calibration=calibration)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            blue = app.query_one("#robot-blue", RobotPanel)
            red = app.query_one("#robot-red", RobotPanel)
            word = "calibrated" if calibrated else "uncalibrated"
            assert await until(
                pilot, lambda: str(blue.border_title) == f"blue · follower 1 · {word}"
            )
            assert str(red.border_title) == "red · leader"
    finally:
        session.shutdown()


async def test_quit_while_driving_stops_every_robot(tmp_path) -> None:
    """The app's own quit path, checked before any test cleanup runs."""
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            loop = session.loop
            before = await drive_the_leader(pilot, session, "b", "up", "up", "up", "up", "up")
            assert app._loop_worker is not None and loop.running  # the app runs the loop
            assert await until(pilot, lambda: loop.snapshot.leader_command[0] >= 40)  # ramped
            await pilot.press("q")
        # run_test has returned: the app exited. Nothing has cleaned up yet.
        assert not loop.running  # the loop ended with the app, not with the session
        assert app._loop_worker.state is WorkerState.SUCCESS
        # Stop packets (the firmware's own 1 s watchdog sends none) reached every robot.
        assert wait_for(
            lambda: all(n > before[name] for name, n in stops_received(session).items())
        ), (before, stops_received(session))
        with session.server.lock:
            assert all(firmware(session, n).mode == 0 for n in session.robot_names)
    finally:
        session.shutdown()


async def test_an_app_that_exits_any_other_way_ends_its_loop(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            loop = session.loop
            assert await until(pilot, lambda: loop.snapshot is not None and loop.running)
            app.exit()  # not the quit action: no stop was asked for
        assert wait_for(lambda: not loop.running)
    finally:
        session.shutdown()


async def test_ctrl_c_quits_through_the_same_path(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            loop = session.loop
            before = await drive_the_leader(pilot, session)
            await pilot.press("ctrl+c")
        assert not loop.running
        assert wait_for(lambda: stops_received(session)["red"] > before["red"])
    finally:
        session.shutdown()


async def test_quitting_while_the_redraw_is_due_is_quiet(tmp_path, monkeypatch) -> None:
    """Textual prunes the screen a widget at a time on the way out; a redraw that
    lands in between (as a due timer can) must not fail the exit."""
    session = live_session(tmp_path)
    app = make_app(session)
    redraws_in_teardown = []

    def redraw_now(panel) -> None:
        app._last_seq = -1  # a fresh snapshot for the redraw
        redraws_in_teardown.append(panel.id)
        app.redraw()

    monkeypatch.setattr(RobotPanel, "on_unmount", redraw_now, raising=False)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            assert await until(pilot, lambda: app._last_seq >= 0)
            await pilot.press("q")
        assert redraws_in_teardown  # the redraw did run mid-teardown…
        assert app.return_code in (0, None)  # …and the app exited cleanly
    finally:
        session.shutdown()


async def test_a_failing_loop_is_shown_and_the_robots_stop(tmp_path) -> None:
    """An exception that escapes the loop ends its worker: the screen says so and
    every robot is sent stop."""
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            loop = session.loop
            before = await drive_the_leader(pilot, session)
            clock = loop.clock

            def broken_clock() -> float:
                raise OSError("clock source gone")

            loop.clock = broken_clock
            assert await until(pilot, lambda: app._loop_worker.state is WorkerState.ERROR)
            loop.clock = clock
            assert await until(
                pilot, lambda: all(n > before[k] for k, n in stops_received(session).items())
            )
            assert await until(
                pilot,
                lambda: any("clock source gone" in str(n.message) for n in app._notifications),
            )
    finally:
        session.shutdown()


async def test_a_tmux_detach_stops_every_robot(tmp_path, monkeypatch) -> None:
    """Inside tmux a dropped SSH session sends no SIGHUP: the console polls whether
    anyone is attached, and the last client leaving stops everything."""
    from types import SimpleNamespace

    from emir_console import app as app_module

    attached = ["1"]
    monkeypatch.setattr(
        app_module.subprocess,
        "run",
        lambda *a, **k: SimpleNamespace(stdout=attached[0] + "\n", returncode=0),
    )
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            loop = session.loop
            await drive_the_leader(pilot, session)
            app._check_tmux_attached()  # somebody is attached: nothing happens
            seq = loop.snapshot.seq
            assert await until(pilot, lambda: loop.snapshot.seq >= seq + 2)
            assert loop.snapshot.leader_command == (30, 0)
            before = stops_received(session)
            attached[0] = "0"  # the SSH session dropped
            app._check_tmux_attached()
            assert session.keyboard.setpoint == (0, 0)
            assert await until(
                pilot, lambda: all(n > before[k] for k, n in stops_received(session).items())
            )
            # The stops go out within the loop's step; its snapshot, with the event,
            # is published at the step's end: wait for that, not on the order.
            assert await until(
                pilot,
                lambda: any("tmux session detached" in e.message for e in loop.snapshot.events),
            )
    finally:
        session.shutdown()


async def test_turn_off_asks_first(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("x")
            assert await until(pilot, lambda: app.screen.__class__.__name__ == "ConfirmScreen")
            await pilot.press("n")  # cancelled: nothing sent
            await pilot.pause(0.5)
            with session.server.lock:
                assert firmware(session, "red").commands_received["turn-off"] == 0
            await pilot.press("x")
            await pilot.pause(0.1)
            await pilot.press("y")
            # Sent to each robot in turn: wait for both, not for the first alone.
            assert await until(
                pilot,
                lambda: all(
                    firmware(session, name).commands_received["turn-off"] == 1
                    for name in ("red", "blue")
                ),
            )
    finally:
        session.shutdown()


async def test_record_key_writes_a_log_that_replays(tmp_path) -> None:
    from emir_console.replay import summarise_log

    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("r")
            assert await until(pilot, lambda: session.recorder is not None)
            path = session.recorder.path
            await pilot.press("b")
            seq = session.loop.snapshot.seq if session.loop.snapshot else 0
            assert await until(pilot, lambda: session.loop.snapshot.seq >= seq + 8, 10.0)
            assert await until(pilot, lambda: "REC" in app.query_one("#drive").render().plain)
            await pilot.press("r")
            assert await until(pilot, lambda: session.recorder is None)
    finally:
        session.shutdown()
    summary = summarise_log(path)
    assert summary["complete"] and summary["steps"] >= 5
    assert summary["followers"]["blue"]["status_packets"] > 5
    # Simulated robots: the console records their true poses, one per robot per step.
    records = [json.loads(line) for line in path.read_text().splitlines()]
    steps = [r for r in records if r["type"] == "step"]
    poses = [r for r in records if r["type"] == "pose"]
    assert {p["robot"] for p in poses} == {"red", "blue"}
    # (the recording may stop between a step and its poses: the last step may have none)
    assert 2 * (len(steps) - 1) <= len(poses) <= 2 * len(steps)
    assert {p["t"] for p in poses} <= {s["t"] for s in steps}


async def test_help_and_beep_and_palette_actions(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("question_mark")
            await pilot.pause(0.1)
            assert app.screen.__class__.__name__ == "HelpScreen"
            await pilot.press("escape")
            await pilot.press("h")
            assert await until(
                pilot, lambda: firmware(session, "blue").commands_received["beep"] == 1
            )
            # Said on screen too, as every other action is.
            assert any(n.message == "beep sent to every robot" for n in app._notifications)
            commands = {c.title: c for c in app.get_system_commands(app.screen)}
            for title in ("Stop everything", "Formation behind", "Turn robots off", "Theme"):
                assert title in commands
            # The turn limit, live from the palette (nothing else posts SetTurnLimit).
            assert session.loop.snapshot.turn_limit_pct == 10
            commands["Turn limit 30 %"].callback()
            assert await until(pilot, lambda: session.loop.snapshot.turn_limit_pct == 30)
    finally:
        session.shutdown()


def test_the_help_table_is_the_apps_bindings() -> None:
    """Every key the app binds is in the help table, with its own help text; the
    README's key table names each of them too."""
    from emir_console.app import EmirConsole
    from emir_console.screens.help import help_markdown, key_label, key_rows

    rows = dict(key_rows(EmirConsole.BINDINGS))
    assert rows["↑ / w"] == "speed Y + 10 %"
    assert rows["q / Ctrl+C"] == "quit: every robot is stopped first"  # one action, one row
    text = help_markdown(EmirConsole.BINDINGS)
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    for binding in EmirConsole.BINDINGS:
        assert binding.tooltip, f"{binding.key}: no help text (its tooltip)"
        for key in binding.key.split(","):
            label = key_label(key)
            assert label in text
            assert f"`{label}`" in readme, f"README's key table lacks {label}"
    assert "older than 0.5 s" in text and "below 11.0 V" in text  # from snapshot.py
    assert "| Ctrl+P | the command palette" in text  # Textual's binding, said too


# ---------------------------------------------------------------- snapshots


class FrozenSession:
    """A session whose loop ran on the virtual clock and then stopped: a still frame."""

    simulated = True
    app_runs_loop = False  # a still frame: nothing steps the loop any more
    server = None
    gamepad = None
    phone = None
    recorder = None
    bus = None

    def __init__(self, robots=("red", "blue"), seconds: float = 12.0) -> None:
        from emir_console.sim.world import World, WorldConfig

        self.options = SessionOptions(gamepad=False)
        self.robot_names = list(robots)
        self.keyboard = KeyboardJoystick()
        self.drive = DriveSources(self.keyboard, [])
        world = World(WorldConfig(robots=tuple(robots), seed=7))
        clock = lambda: world.now_s  # noqa: E731
        links = [
            VirtualLink(
                n, functools.partial(world.write, n), functools.partial(world.read, n), clock
            )
            for n in robots
        ]
        script = [ScriptRow(0, 0, 40), ScriptRow(6, 20, 40), ScriptRow(seconds + 1, 0, 0)]
        self.loop = ControlLoop(
            links,
            ScriptedJoystick(script),
            # The thesis controller: its behaviour is fixed, so the picture only
            # changes when the UI does.
            LoopConfig(formation=FormationMode.BEHIND, controller="thesis", start_armed=True),
            clock=clock,
        )
        self.history = []
        next_s = 0.0
        while world.now_s < seconds:
            if world.now_s >= next_s:
                self.history.append(self.loop.step(world.now_s))
                next_s += 0.2
            world.step(0.01)
            for link in links:
                link.pump()

    def start_recording(self, path=None):
        raise OSError("not in a frozen session")

    def stop_recording(self):
        return None


def _frozen_app(robots=("red", "blue")):
    session = FrozenSession(robots)
    app = make_app(session)

    async def run_before(pilot) -> None:
        app._events_seen = 10**9  # no toasts: their timing is not part of the look
        for snap in session.history:
            follower = snap.robots[1]
            app.query_one("#gap-plot").add(snap.t_s, follower.measured_gap_cm)
            app.query_one("#heading-plot").add(snap.t_s, follower.relative_heading_deg)
        await pilot.pause(0.3)

    return app, run_before


def test_snapshot_main_screen_80x24(snap_compare) -> None:
    app, run_before = _frozen_app()
    assert snap_compare(app, terminal_size=(80, 24), run_before=run_before)


def test_snapshot_main_screen_120x36(snap_compare) -> None:
    app, run_before = _frozen_app()
    assert snap_compare(app, terminal_size=(120, 36), run_before=run_before)


def test_snapshot_three_robots_80x24(snap_compare) -> None:
    app, run_before = _frozen_app(("red", "blue", "yellow"))
    assert snap_compare(app, terminal_size=(80, 24), run_before=run_before)


async def test_gains_dialog_applies_live_and_saves_to_the_config(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(120, 40)) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            await pilot.press("t")  # the thesis controller: its gains are easy to name
            assert await until(pilot, lambda: session.loop.controller_name == "thesis")
            await pilot.press("g")
            assert await until(pilot, lambda: app.screen.query("#gain-distance--kp"))
            assert app.screen.__class__.__name__ == "GainsScreen"
            field = app.screen.query_one("#gain-distance--kp")
            field.value = "3.5"
            app.screen.query_one("#save").press()
            assert await until(
                pilot, lambda: session.loop._controllers[0].config.distance.kp == 3.5
            )
    finally:
        session.shutdown()
    text = (tmp_path / "c.toml").read_text()
    assert "[gains.thesis]" in text and '"distance.kp" = 3.5' in text
    from emir_console.config import load_config
    from emir_console.gains import apply_all, default_config

    table = load_config(tmp_path / "c.toml").gains["thesis"]
    assert apply_all(default_config("thesis"), table).distance.kp == 3.5  # next start uses it


async def test_gains_dialog_shows_the_tuning_gains_first_and_toasts_clear_its_title(
    tmp_path,
) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(80, 24), notifications=True) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            await pilot.press("g")  # the default controller: 87 numbers
            assert await until(pilot, lambda: app.screen.query("#gain-speed--kp"))
            screen = app.screen
            inputs = list(screen.query("Input"))
            assert inputs[0].id == "gain-speed--kp"  # what an operator tunes, first
            advanced = screen.query_one("#advanced")
            assert advanced.collapsed  # geometry and noise models out of the way
            tuning_ids = {i.id for i in screen.query_one("#tuning").query("Input")}
            assert "gain-noise--range_sigma_cm" not in tuning_ids
            assert "gain-robot_length_cm" not in tuning_ids
            # Their fields are made when the section is first opened (~200 of them
            # made the dialog take seconds to open, the loop's own thread starved).
            assert not advanced.query("#gain-noise--range_sigma_cm")
            advanced.collapsed = False
            assert await until(pilot, lambda: advanced.query("#gain-noise--range_sigma_cm"))
            # A toast while the dialog is open (e.g. "all robots stopped…") never covers
            # the dialog's title line. (Only this one: on a loaded machine the simulated
            # links can raise warnings of their own, and five stacked toasts at 80 × 24
            # reach any title.)
            app.clear_notifications()
            app.notify("all robots stopped (Space pressed); formation off", timeout=30)
            await pilot.pause(0.3)
            title = screen.query_one("Label").region
            toasts = list(screen.query("Toast"))
            assert toasts and all(not t.region.overlaps(title) for t in toasts)
    finally:
        session.shutdown()


async def test_over_a_dialog_the_arrows_do_not_drive_and_space_still_stops(tmp_path) -> None:
    """The drive keys are priority bindings (no panel takes them from the driver), so over
    the palette, the help or the gains dialog its arrows drove the leader: Ctrl+P, Down
    reversed it; Left in a gains field spun it. There they are the dialog's own; Space
    stops from every one of them, a gains field focused too, and the palette's search
    box (each took the space as text)."""
    session = live_session(tmp_path)
    app = make_app(session)
    keyboard = session.keyboard
    steps: list[tuple[int, int]] = []
    step = keyboard.step
    keyboard.step = lambda dx=0, dy=0: steps.append((dx, dy)) or step(dx, dy)  # type: ignore[method-assign]
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            loop = session.loop
            assert await until(pilot, lambda: loop.snapshot is not None)
            await pilot.press("up")
            assert steps == [(0, 1)]  # on the console: the arrows drive
            for opening in ("ctrl+p", "question_mark", "g"):
                await pilot.press(opening)
                assert await until(pilot, lambda: app.screen is not app.screen_stack[0])
                await pilot.pause(0.1)
                await pilot.press("down", "left", "right", "up")
                assert steps == [(0, 1)], opening
                await pilot.press("escape")
                assert await until(pilot, lambda: app.screen is app.screen_stack[0])
            await pilot.press("b")
            assert await until(pilot, lambda: loop.snapshot.formation is FormationMode.BEHIND)
            await pilot.press("g")
            assert await until(pilot, lambda: app.screen.query("#gain-speed--kp"))
            field = app.screen.query_one("#gain-speed--kp")
            field.focus()
            await pilot.pause(0.1)
            before = field.value
            await pilot.press("space")  # Space stops everything, formation off
            assert await until(pilot, lambda: loop.snapshot.formation is FormationMode.OFF)
            assert field.value == before  # not typed into the field
            await pilot.press("w")  # a letter in a number field: refused, and no drive
            assert field.value == before and steps == [(0, 1)]
            await pilot.press("escape")
            await pilot.press("b")
            assert await until(pilot, lambda: loop.snapshot.formation is FormationMode.BEHIND)
            await pilot.press("ctrl+p")  # the palette's search box left Space to itself
            assert await until(pilot, lambda: app.screen is not app.screen_stack[0])
            await pilot.pause(0.1)
            await pilot.press("space")
            assert await until(pilot, lambda: loop.snapshot.formation is FormationMode.OFF)
    finally:
        session.shutdown()


async def test_gains_dialog_rejects_a_bad_number(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(120, 40)) as pilot:
            await pilot.press("t")
            assert await until(pilot, lambda: session.loop.controller_name == "thesis")
            await pilot.press("g")
            assert await until(pilot, lambda: app.screen.query("#gain-distance--kp"))
            app.screen.query_one("#gain-distance--kp").value = "fast"
            app.screen.query_one("#apply").press()
            await pilot.pause(0.2)
            assert "distance.kp = 'fast' is not a number" in str(
                app.screen.query_one("#error").render()
            )
    finally:
        session.shutdown()


async def test_arena_view_draws_the_simulated_robots(tmp_path) -> None:
    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("v")
            assert await until(pilot, lambda: app.screen.__class__.__name__ == "ArenaScreen")

            def dots() -> int:
                drawing = app.screen.query_one("#arena").render().plain
                return sum(1 for ch in drawing if 0x2800 < ord(ch) <= 0x28FF)

            assert await until(pilot, lambda: dots() > 20)  # both robots drawn
            await pilot.press("v")
            assert await until(pilot, lambda: app.screen.__class__.__name__ != "ArenaScreen")
    finally:
        session.shutdown()


async def test_redraw_reports_a_missing_panel_while_the_app_runs(tmp_path) -> None:
    """Only the teardown may lose widgets quietly: a panel missing while the
    console runs is a bug, and the redraw says so."""
    from textual.css.query import NoMatches

    session = live_session(tmp_path)
    app = make_app(session)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            await app.query_one("#robot-red", RobotPanel).remove()
            app._last_seq = -1  # the next snapshot is new to the redraw
            with pytest.raises(NoMatches):
                app.redraw()
    finally:
        session.shutdown()


async def test_project_themes_load_and_the_choice_is_remembered(tmp_path) -> None:
    from emir_console.theming import load_themes, remembered_theme

    themes, failed = load_themes(tmp_path / "no-user-themes")
    names = {t.name for t in themes}
    assert {"emir-polygon", "emir-high-contrast", "emir-night"} <= names and not failed
    bad_dir = tmp_path / "user-themes"
    bad_dir.mkdir()
    (bad_dir / "broken.toml").write_text('name = "x"\nprimary = \n')
    _, failed = load_themes(bad_dir)
    assert failed and "broken.toml" in failed[0]
    import tomllib

    shipped = Path(__file__).resolve().parent.parent / "themes"
    contrast = tomllib.loads((shipped / "emir-high-contrast.toml").read_text(encoding="utf-8"))
    night = tomllib.loads((shipped / "emir-night.toml").read_text(encoding="utf-8"))
    session = live_session(tmp_path)
    app = make_app(session, theme="emir-high-contrast")
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            from textual.color import Color

            def shows(variable: str, colour: str) -> bool:
                """The app's CSS variable is this colour (Textual rounds by a unit or so)."""
                a = Color.parse(app.get_css_variables()[variable]).rgb
                b = Color.parse(colour).rgb
                return all(abs(x - y) <= 2 for x, y in zip(a, b, strict=True))

            # The file's colours reach the CSS the widgets are drawn with.
            assert shows("primary", contrast["primary"])
            assert shows("background", contrast["background"])
            assert not shows("primary", night["primary"])
            app.theme = "emir-night"
            assert await until(pilot, lambda: shows("primary", night["primary"]))
            assert await until(pilot, lambda: remembered_theme() == "emir-night")
    finally:
        session.shutdown()


def test_console_with_a_mistyped_port_fails_before_the_ui(capsys) -> None:
    from emir_console.cli import main

    status = main(["--no-gamepad", "--port", "red=/dev/rfcomm-typo"])
    err = capsys.readouterr().err
    assert status == 1
    assert "no such port '/dev/rfcomm-typo'" in err
    assert "ports here" in err or "rfcomm bind" in err


@pytest.mark.parametrize("size", [(80, 24), (120, 40)])
async def test_ten_robots_each_get_a_row_on_screen_and_quit_stops_them_all(tmp_path, size):
    """A lab with ten robots: at 80 × 24 and at 120 × 40 every robot has a visible row
    (one line each, in the screen), the formation panel a line per follower, and
    quitting while the chain drives stops all ten."""
    names = tuple(f"e{k}" for k in range(10))
    session = live_session(tmp_path, sim_robots=names)
    app = make_app(session)
    try:
        async with app.run_test(size=size) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            await pilot.pause(0.3)
            panels = list(app.query(RobotPanel))
            assert [p.robot for p in panels] == list(names)
            _width, height = size
            for panel in panels:
                region = panel.region
                assert panel.row and region.height == 1, (panel.robot, region)
                assert 0 <= region.y < height - 2 and region.x == 0, (panel.robot, region)
                assert panel.robot in panel.render().plain
            formation = app.query_one(FormationPanel)
            assert formation.row  # one line per follower: nine fit beside the plots
            shown = formation.render().plain
            assert all(name in shown for name in names[1:])
            # Ten simulated robots on real links share two cores with the test runner:
            # under load a link can go "reconnecting", and the formation breaks with every
            # robot stopped, as it must (seen once in three CI runs). The operator then
            # re-arms; so does the test, twice at most. Quitting is what is tested here.
            before = None
            for _attempt in range(3):
                try:
                    before = await drive_the_leader(pilot, session, "b", "up", "up")
                    break
                except AssertionError:
                    snap = session.loop.snapshot
                    if snap is None or snap.broken is None:
                        raise
                    await pilot.press("space")  # stop, as an operator would, then re-arm
            assert before is not None, _why_still(session)
            dropped = {link.name: link.stats().tx_dropped for link in session.links}
            await pilot.press("q")

        def stopped() -> bool:
            """Each robot got a stop; or, its link down as the app quit (every send to it
            dropped: under load a link can be reconnecting), its own 1 s watchdog stopped it."""
            received = stops_received(session)
            for link in session.links:
                if received[link.name] > before[link.name]:
                    continue
                if link.stats().tx_dropped == dropped[link.name]:
                    return False  # a send went out, yet no stop arrived: not yet, or lost
                with session.server.lock:
                    if firmware(session, link.name).mode != 0:
                        return False
            return True

        assert wait_for(stopped, timeout_s=3.0), (before, stops_received(session))
        with session.server.lock:
            assert all(firmware(session, n).mode == 0 for n in names)
    finally:
        session.shutdown()


async def test_five_robots_at_120_by_40_get_compact_panels_all_on_screen(tmp_path) -> None:
    """Between the three-robot layout and the rows: full panels would need 40 rows,
    compact ones (three lines and a border) fit, each inside the screen."""
    names = ("a", "b", "c", "d", "e")
    session = live_session(tmp_path, sim_robots=names)
    app = make_app(session)
    try:
        async with app.run_test(size=(120, 40)) as pilot:
            assert await until(pilot, lambda: session.loop.snapshot is not None)
            await pilot.pause(0.3)
            panels = list(app.query(RobotPanel))
            assert all(p.compact and not p.row for p in panels)
            assert all(p.region.bottom <= 40 - 2 for p in panels), [p.region for p in panels]
    finally:
        session.shutdown()


async def test_the_drive_line_says_what_the_bus_is_doing(tmp_path) -> None:
    """The bus on the drive line: its watchers, a failed publish as a warning (the
    robots go on), and a router it could not join."""
    pytest.importorskip("zenoh")
    from emir_console.bus import BusOptions
    from tests.test_bus import free_endpoint

    listen = free_endpoint()
    with socket.socket() as dead:  # bound, never listening
        dead.bind(("127.0.0.1", 0))
        nowhere = f"tcp/127.0.0.1:{dead.getsockname()[1]}"
        session = live_session(tmp_path, bus=BusOptions(listen=(listen,), connect=(nowhere,)))
        app = make_app(session)
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                drive = app.query_one("#drive")
                assert await until(pilot, lambda: "bus: 0 watching" in drive.render().plain)
                # Told to join a router where nothing answers: after its first check.
                assert await until(pilot, lambda: "NOT JOINED" in drive.render().plain, 10.0)
                assert await until(
                    pilot,
                    lambda: any("nothing answers" in str(n.message) for n in app._notifications),
                )
                # A put that fails is a warning, and the loop runs on.
                session.bus.stats.not_joined = None  # as if the router came back
                session.bus._put = lambda key, payload: (_ for _ in ()).throw(OSError("down"))
                seq = session.loop.snapshot.seq
                assert await until(
                    pilot,
                    lambda: any("failed to publish" in str(n.message) for n in app._notifications),
                    10.0,
                )
                assert await until(pilot, lambda: session.loop.snapshot.seq > seq + 3)
        finally:
            session.shutdown()

"""The replay viewer: a recorded run in the console's own panels, with a player."""

from __future__ import annotations

import pytest

from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import ScriptRow
from emir_console.record import LogError
from emir_console.replay_view import RecordedRun, ReplayApp, ReplaySession


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "run.jsonl"
    script = [ScriptRow(0, 0, 40), ScriptRow(5, 20, 40), ScriptRow(10, 0, 0)]
    run_simulated(RunOptions(script=script, log=path, formation=FormationMode.BEHIND))
    return path


def test_snapshot_at_rebuilds_what_the_console_showed(log) -> None:
    run = RecordedRun.load(log)
    assert run.robots == ["red", "blue"]
    snap = run.snapshot_at(run.start_s + 6.0)
    assert snap.formation is FormationMode.BEHIND
    assert snap.leader_request == (40, 10)  # X 20 -> r 10, Y 40
    assert snap.leader_command == (40, 2)  # behind, the governor holds the turn to R ≥ 1.67 m
    assert any("turn held to +2 %" in note for note in snap.governor)
    blue = snap.robots[1]
    assert blue.terms is not None and blue.telemetry is not None
    assert 0 <= blue.telemetry_age_s < 0.3
    assert snap.robots[0].link.packets_per_s == pytest.approx(10, abs=1.5)


def test_player_plays_pauses_seeks_and_speeds_up(log) -> None:
    clock = FakeClock()
    session = ReplaySession(RecordedRun.load(log), clock)
    player = session.player
    start = player.run.start_s
    clock.now_s += 2.0
    assert player.position_s() == pytest.approx(start + 2.0)
    player.toggle()
    clock.now_s += 5.0
    assert player.position_s() == pytest.approx(start + 2.0)  # paused
    player.faster(+1)
    player.toggle()
    clock.now_s += 1.0
    assert player.position_s() == pytest.approx(start + 4.0)  # x2
    player.seek(-50)
    assert player.position_s() == pytest.approx(start)
    player.seek(10**6)
    assert player.t_s == player.run.end_s
    assert session.loop.snapshot.seq == len(player.run.steps)


async def test_viewer_shows_the_log_and_seeks(log) -> None:
    session = ReplaySession(RecordedRun.load(log))
    app = ReplayApp(session)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause(0.3)
        await pilot.press("space")  # pause
        assert not session.player.playing
        paused_at = session.player.position_s()
        await pilot.press("right", "right")
        await pilot.pause(0.3)
        # Two 5 s seeks from where it paused (or the end), however long the pause took.
        assert session.player.t_s == pytest.approx(min(paused_at + 10.0, session.run.end_s))
        bar = app.query_one("#replay-bar").render()
        assert "REPLAY run.jsonl" in str(bar) and "paused" in str(bar)
        panel = app.query_one("#robot-blue").render().plain
        assert "pkt/s" in panel and "cmd" in panel
        assert len(app.query_one("#gap-plot").samples) > 10
        await pilot.press("q")


def test_a_log_without_steps_is_refused(tmp_path) -> None:
    path = tmp_path / "empty.jsonl"
    path.write_text(
        '{"type":"header","t":0,"schema":"emir-console-log/1","robots":["red"],"source":"x"}\n'
    )
    with pytest.raises(LogError, match="no control steps"):
        RecordedRun.load(path)

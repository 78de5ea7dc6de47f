"""Run logs: what a run writes, that it is on disk as it goes, and that replay matches."""

from __future__ import annotations

import functools
import json
import re
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from emir_console import cli
from emir_console.control import ControlLoop, LoopConfig, StopAll
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import ScriptedJoystick, parse_script
from emir_console.link import VirtualLink
from emir_console.metrics import TruthSample
from emir_console.protocol import decode_packet
from emir_console.record import SCHEMA, LogError, Recorder, read_log
from emir_console.replay import summarise_log
from emir_console.sim.world import World

SCRIPT = parse_script("t,x,y\n0,0,40\n1.5,40,40\n3,0,0\n")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    """One simulated headless run with a log: (the live summary, the log)."""
    log = tmp_path_factory.mktemp("run") / "run.jsonl"
    summary = run_simulated(RunOptions(script=SCRIPT, log=log, seed=3))
    return summary, log


def lines_of(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


# ---------------------------------------------------------------- a recorded run


def test_simulated_run_writes_every_kind_of_record(recorded: tuple[dict, Path]) -> None:
    summary, log = recorded
    records = lines_of(log)
    kinds = [r["type"] for r in records]
    assert kinds[0] == "header" and kinds[-1] == "end"
    assert {"telemetry", "step", "truth", "pose"} <= set(kinds)
    poses = [r for r in records if r["type"] == "pose"]
    assert {p["robot"] for p in poses} == {"red", "blue"}
    assert all(-180 < p["heading_deg"] <= 180 for p in poses)
    assert kinds.count("header") == 1 and kinds.count("end") == 1

    header = records[0]
    assert header["schema"] == SCHEMA
    assert header["robots"] == ["red", "blue"]
    assert header["source"] == "simulated"
    assert header["config"]["formation"] == "behind"
    assert header["config"]["seed"] == 3
    assert summary["log"] == str(log)


def test_logged_telemetry_is_the_packet_as_received(recorded: tuple[dict, Path]) -> None:
    _, log = recorded
    telemetry = [r for r in lines_of(log) if r["type"] == "telemetry"]
    assert {r["robot"] for r in telemetry} == {"red", "blue"}
    for record in telemetry[:20]:
        frame = decode_packet(record["raw"])
        assert list(frame.distances_cm) == record["distances_cm"]
        assert frame.battery_v == record["battery_v"]
    times = [r["t"] for r in telemetry]
    assert times == sorted(times)


def test_logged_steps_carry_commands_and_controller_terms(recorded: tuple[dict, Path]) -> None:
    _, log = recorded
    steps = [r for r in lines_of(log) if r["type"] == "step"]
    assert [s["seq"] for s in steps] == list(range(1, len(steps) + 1))
    assert len(steps) == 15  # 3 s at 5 Hz
    driving = [s for s in steps if s["commands"]["red"] is not None]
    assert driving
    # The leader gets the stick through the thesis mapping (the default controller may
    # slow it down, never speed it up): Y 40 -> v 40, then X 40 -> r 10 (clamped).
    for step in driving:
        v, r = step["commands"]["red"]
        x, y = step["joystick"]
        assert 0 < v <= y and 0 <= r <= min(10, x / 2)
    assert any(s["commands"]["red"][1] > 0 for s in driving if s["t"] > 1.5)
    with_terms = [s for s in steps if "blue" in s["terms"]]
    assert with_terms
    terms = with_terms[-1]["terms"]["blue"]
    assert {"gap_cm", "relative_heading_deg", "state", "distance", "angle"} <= set(terms)
    assert all(s["formation"] == "behind" and s["controller"] == "default" for s in steps)


def test_end_record_carries_the_run_time(recorded: tuple[dict, Path]) -> None:
    """Regression: the ``end`` record was stamped t = 0.0, before the run began."""
    _, log = recorded
    records = lines_of(log)
    assert records[-1]["t"] == max(r["t"] for r in records) > 3.0


def test_replay_gives_the_live_runs_figures(recorded: tuple[dict, Path]) -> None:
    """Regression: truth records were rounded to 0.01 cm, so replayed truth RMS/max
    differed from the live summary in the last digit."""
    summary, log = recorded
    replayed = summarise_log(log)
    assert replayed["followers"] == summary["followers"]
    blue = replayed["followers"]["blue"]
    assert blue["status_packets"] > 20
    assert blue["truth"]["gap_error_cm"]["rms"] is not None
    assert replayed["robots"] == ["red", "blue"]
    assert replayed["source"] == "simulated"
    assert replayed["complete"] is True
    assert replayed["steps"] == 15


def test_replay_command_prints_the_summary(recorded, capsys) -> None:
    summary, log = recorded
    assert cli.main(["replay", str(log)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["followers"] == summary["followers"]


def test_log_cut_off_mid_line_still_reads(recorded: tuple[dict, Path], tmp_path: Path) -> None:
    """A crash mid-write leaves half a line: everything before it is intact."""
    summary, log = recorded
    text = log.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    cut = tmp_path / "crashed.jsonl"
    # Drop the end record and half of the last record before it.
    cut.write_text("".join(lines[:-2]) + lines[-2][: len(lines[-2]) // 2], encoding="utf-8")
    records = list(read_log(cut))
    assert len(records) == len(lines) - 2
    replayed = summarise_log(cut)
    assert replayed["complete"] is False
    assert replayed["followers"]["blue"]["status_packets"] >= (
        summary["followers"]["blue"]["status_packets"] - 1
    )


# ---------------------------------------------------------------- flushed as it goes


@pytest.fixture
def loop_and_world() -> Iterator[tuple[ControlLoop, World, list[VirtualLink]]]:
    world = World(robots=("red", "blue"))
    clock = lambda: world.now_s  # noqa: E731
    links = [
        VirtualLink(n, functools.partial(world.write, n), functools.partial(world.read, n), clock)
        for n in world.names
    ]
    loop = ControlLoop(
        links,
        ScriptedJoystick(SCRIPT),
        LoopConfig(formation=FormationMode.BEHIND, start_armed=True),
        clock=clock,
    )
    yield loop, world, links


def test_recorder_flushes_each_step_without_close(loop_and_world, tmp_path: Path) -> None:
    loop, world, links = loop_and_world
    log = tmp_path / "live.jsonl"
    recorder = Recorder(log, ["red", "blue"], source="simulated", config={"rate_hz": 5})
    try:
        assert lines_of(log)[0]["type"] == "header"  # the header is on disk at once
        for link in links:
            link.add_listener(recorder.frame_listener(link.name))
        loop.add_listener(recorder.on_snapshot)
        world.step(0.25)
        for link in links:
            link.pump()
        loop.step(world.now_s)
        # Not closed: what a crash right now would leave on disk.
        on_disk = lines_of(log)
        assert [r["type"] for r in on_disk].count("telemetry") >= 2
        assert on_disk[-1]["type"] == "step" and on_disk[-1]["seq"] == 1
        assert len(on_disk) == recorder.lines
    finally:
        recorder.close("test over")
    assert lines_of(log)[-1] == {"type": "end", "t": pytest.approx(0.25), "reason": "test over"}


def test_recorder_logs_each_event_once(loop_and_world, tmp_path: Path) -> None:
    loop, world, _ = loop_and_world
    log = tmp_path / "events.jsonl"
    recorder = Recorder(log, ["red", "blue"], source="simulated", config={})
    loop.add_listener(recorder.on_snapshot)
    loop.post(StopAll("test stop"))
    for _ in range(3):
        world.step(0.2)
        loop.step(world.now_s)
    recorder.close()
    events = [r for r in lines_of(log) if r["type"] == "event"]
    assert len(events) == 1
    assert events[0]["level"] == "warning" and "test stop" in events[0]["message"]
    assert summarise_log(log)["events"] == 1


def test_recorder_is_safe_from_several_threads(tmp_path: Path) -> None:
    log = tmp_path / "threads.jsonl"
    recorder = Recorder(log, ["red"], source="serial", config={})

    def writer(k: int) -> None:
        for i in range(200):
            recorder.truth(float(i), f"robot{k}", TruthSample(17.0 + i, 0.5, True))

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    recorder.close()
    records = lines_of(log)  # every line is whole JSON
    assert len(records) == 1 + 4 * 200 + 1
    recorder.close()  # twice is harmless
    assert len(lines_of(log)) == len(records)


def test_unwritable_log_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "no-such-dir" / "run.jsonl"
    with pytest.raises(LogError, match=f"cannot write log '{re.escape(str(path))}': No such file"):
        Recorder(path, ["red"], source="simulated", config={})


# ---------------------------------------------------------------- bad logs


HEADER = json.dumps({"type": "header", "t": 0.0, "schema": SCHEMA, "robots": ["red", "blue"]})


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "is empty; expected an emir-console log"),
        (b"\n\n", "is empty; expected an emir-console log"),
        (b"hello world\n", ":1: not an emir-console log"),
        (b"t,x,y\n0,0,40\n2,0,0\n", ":1: not an emir-console log"),
        (b'{"type": "header", "schema": "other/9"}\n', ":1: not an emir-console log"),
        (b"[1, 2, 3]\n", ":1: not an emir-console log"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\xff", "is not a text log (not UTF-8)"),
        ((HEADER + "\ngarbage\n" + HEADER + "\n").encode(), ":2: not a JSON object"),
        ((HEADER + '\n{"t": 1.0}\n').encode(), ":2: a record needs a 'type'"),
        ((HEADER + "\n42\n").encode(), ":2: a record needs a 'type'"),
    ],
)
def test_bad_logs_name_the_file_and_line(tmp_path: Path, content: bytes, needle: str) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_bytes(content)
    with pytest.raises(LogError) as info:
        summarise_log(path)
    assert str(path) in str(info.value)
    assert needle in str(info.value)


def test_one_line_of_garbage_is_not_mistaken_for_a_crashed_log(tmp_path: Path) -> None:
    """Regression: a one-line non-log file was taken for a log cut off mid-line and read
    as no records at all, instead of being refused by name and line."""
    path = tmp_path / "notes.txt"
    path.write_text("remember to charge blue", encoding="utf-8")
    with pytest.raises(LogError, match=f"{re.escape(str(path))}:1: not an emir-console log"):
        list(read_log(path))


def test_header_after_a_blank_line_is_still_checked(tmp_path: Path) -> None:
    """Regression: the schema check looked only at line 1, so a leading blank line let
    any JSON Lines file through as a log."""
    path = tmp_path / "other.jsonl"
    path.write_text('\n{"type": "something", "t": 0}\n', encoding="utf-8")
    with pytest.raises(LogError, match=f"{re.escape(str(path))}:2: not an emir-console log"):
        list(read_log(path))


def test_missing_log_says_so(tmp_path: Path, capsys) -> None:
    path = tmp_path / "nope.jsonl"
    with pytest.raises(LogError, match=f"cannot read log '{re.escape(str(path))}': No such file"):
        summarise_log(path)
    assert cli.main(["replay", str(path)]) == 1
    assert f"cannot read log '{path}'" in capsys.readouterr().err


def test_log_that_is_a_directory_says_so(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"cannot read log .*Is a directory"):
        summarise_log(tmp_path)


def test_header_that_is_not_first_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "odd.jsonl"
    first = json.dumps({"type": "step", "t": 0.0, "schema": SCHEMA})
    path.write_text(first + "\n" + HEADER + "\n", encoding="utf-8")
    with pytest.raises(LogError, match="no header line"):
        summarise_log(path)


@pytest.mark.parametrize(
    ("record", "needle"),
    [
        ({"type": "step", "t": 1.0, "formation": "diagonal"}, ":2: unknown formation 'diagonal'"),
        ({"type": "telemetry", "t": 1.0, "robot": "blue"}, ":3: unreadable telemetry"),
        (
            {"type": "telemetry", "t": 1.0, "robot": "blue", "raw": "*12/"},
            ":3: unreadable telemetry",
        ),
        ({"type": "truth", "t": 1.0, "robot": "blue"}, ":2: a truth record needs numbers"),
        (
            {"type": "truth", "t": 1.0, "robot": "blue", "gap_cm": "far", "bearing_deg": 0},
            ":2: a truth record needs numbers",
        ),
    ],
)
def test_bad_records_name_the_line(tmp_path: Path, record: dict, needle: str) -> None:
    """Regression (truth): a truth record without numbers crashed replay with a KeyError."""
    path = tmp_path / "bad.jsonl"
    lines = [HEADER]
    if record["type"] == "telemetry":  # telemetry counts only while a formation is on
        lines.append(json.dumps({"type": "step", "t": 0.5, "formation": "behind"}))
    lines.append(json.dumps(record))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(LogError) as info:
        summarise_log(path)
    assert f"{path}{needle}" in str(info.value)

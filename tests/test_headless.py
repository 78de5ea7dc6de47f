"""Headless scripted runs end to end: ``emir-console run --headless`` on the simulator
(virtual clock) and in real time over socket:// against served simulated robots."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from emir_console import cli
from emir_console.headless import RunOptions, run_real_time, run_simulated
from emir_console.joystick import parse_script
from emir_console.protocol import Mode
from emir_console.sim import world as world_module
from emir_console.sim.server import SimServer, serve_in_background
from emir_console.sim.variation import vary_params
from tests.conftest import wait_for as _wait_for

COURSE = "t,x,y\n0,0,40\n1.5,40,40\n3,0,0\n"


def script(tmp_path: Path, text: str = COURSE, name: str = "course.csv") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    status = cli.main(["run", "--headless", *argv])
    out, err = capsys.readouterr()
    return status, out, err


def wait_for(condition, timeout_s: float = 2.0) -> bool:
    return _wait_for(condition, timeout_s, 0.02)


@pytest.fixture
def worlds(monkeypatch) -> list[world_module.World]:
    """Every World a simulated run creates, to look at the robots afterwards."""
    created: list[world_module.World] = []

    class RecordingWorld(world_module.World):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            created.append(self)

    monkeypatch.setattr(world_module, "World", RecordingWorld)
    return created


def assert_stopped(world: world_module.World, name: str) -> None:
    fw = world.firmware(name)
    assert fw.mode == Mode.STOPPED, f"{name} is in mode {fw.mode}"
    assert fw.drive.pwm_pct == [0.0, 0.0], f"{name}'s motors still have PWM {fw.drive.pwm_pct}"
    assert fw.commands_received["stop"] >= 1, f"{name} was never sent stop"


# ---------------------------------------------------------------- simulated, via the CLI


def test_simulated_run_prints_one_json_line_of_figures(tmp_path: Path, capsys) -> None:
    status, out, err = run_cli(capsys, "--script", script(tmp_path))
    assert status == 0, err
    assert out.endswith("\n") and out.count("\n") == 1
    summary = json.loads(out)
    assert summary["source"] == "simulated"
    assert summary["robots"] == ["red", "blue"]
    assert summary["formation"] == "behind" and summary["controller"] == "default"
    assert summary["duration_s"] == 3.0
    assert summary["vary"] is None  # nominal plants unless --vary
    blue = summary["followers"]["blue"]
    for figure in ("gap_error_cm", "plate_angle_deg"):
        assert set(blue[figure]) == {"rms", "max", "rms_uncorrected", "noise_rms"}
        assert 0 <= blue[figure]["rms"] <= blue[figure]["max"]
        # The rangers' noise taken out can only lower the RMS.
        assert blue[figure]["rms"] <= blue[figure]["rms_uncorrected"]
        assert blue[figure]["noise_rms"] > 0
    # The rangers cannot see the bearing to the plate's centre: said, not guessed.
    assert blue["bearing_error_deg"] is None
    assert "not measurable" in blue["not_measured"]["bearing_error_deg"]
    assert 0 <= blue["in_formation_pct"] <= 100
    assert 90 <= blue["valid_pct"] <= 100
    assert blue["loss_events"] == 0
    assert blue["status_packets"] > 20
    truth = blue["truth"]
    assert {
        "gap_error_cm",
        "bearing_error_deg",
        "plate_angle_deg",
        "in_formation_pct",
        "loss_events",
    } <= set(truth)
    assert truth["gap_error_cm"]["rms"] < 3.0  # the default controller holds the gap
    assert summary["collisions"] == 0
    assert summary["broken"] is None
    # 3 s at 40 % of ~0.3 m/s is 0.36 m; the follower locks on (0.4 s), the leader's
    # speed ramps up (0.7 s) and its wheels spin up: well over half of that remains.
    assert summary["leader_path_m"] > 0.2


def test_three_robots_beside_with_the_thesis_controller(tmp_path: Path, capsys) -> None:
    status, out, err = run_cli(
        capsys,
        "--script",
        script(tmp_path),
        "--robots",
        "red,blue,yellow",
        "--formation",
        "beside",
        "--controller",
        "thesis",
        "--rate",
        "10",
    )
    assert status == 0, err
    summary = json.loads(out)
    assert list(summary["followers"]) == ["blue", "yellow"]
    assert summary["formation"] == "beside" and summary["controller"] == "thesis"
    assert summary["loop"]["period_s"] == pytest.approx(0.1)
    assert all(f["status_packets"] > 0 for f in summary["followers"].values())


def test_duration_shorter_than_the_script(tmp_path: Path, capsys) -> None:
    path = script(tmp_path)
    _, full_out, _ = run_cli(capsys, "--script", path)
    status, out, err = run_cli(capsys, "--script", path, "--duration", "1")
    assert status == 0, err
    full, short = json.loads(full_out), json.loads(out)
    assert short["duration_s"] == 1.0
    assert short["leader_path_m"] < full["leader_path_m"] / 2
    assert (
        short["followers"]["blue"]["status_packets"] < full["followers"]["blue"]["status_packets"]
    )


def test_log_and_replay_from_the_command_line(tmp_path: Path, capsys) -> None:
    log = tmp_path / "run.jsonl"
    status, out, err = run_cli(capsys, "--script", script(tmp_path), "--log", str(log))
    assert status == 0, err
    live = json.loads(out)
    assert live["log"] == str(log)
    assert cli.main(["replay", str(log)]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["followers"] == live["followers"]


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--robots", "red,pink.2"], "robot name 'pink.2' is not a lowercase letter"),
        (["--robots", "red,red"], "robot 'red' is given twice"),
        (["--port", "2pink=socket://127.0.0.1:1"], "robot name '2pink' is not"),
        (["--port", "red"], "--port 'red': expected NAME=URL"),
        (
            ["--port", "red=/dev/rfcomm0", "--port", "blue=/dev/rfcomm0"],
            "/dev/rfcomm0 is already given to red",
        ),
        (["--rate", "0"], "--rate = 0 is out of range; use a value between 0 (exclusive) and 100"),
        (["--rate", "500"], "--rate = 500 is out of range"),
        (["--turn-limit", "200"], "--turn-limit = 200 is out of range"),
        (["--turn-limit", "0"], "--turn-limit = 0 is out of range"),
        (["--duration", "-1"], "--duration = -1 is out of range; use a value above 0"),
        (["--duration", "inf"], "--duration = inf is out of range"),
        (["--vary", "three"], "--vary 'three' is not a seed; give a whole number >= 0"),
        (["--vary", "-2"], "--vary '-2' is not a seed"),
        (["--start-offset", "5,0"], "--start-offset '5,0': expected GAP_CM,LATERAL_CM,HEADING_DEG"),
        (["--start-offset", "5,left,0"], "'left' is not a number"),
        (["--start-offset", "0,inf,0"], "'inf' is not a finite number"),
        (["--start-offset", "-17,0,0"], "use a gap offset above -17"),
        (["--start-offset", "0,0,-270"], "heading -270 deg is out of range; use -180..180"),
        (
            ["--port", "red=socket://127.0.0.1:1", "--vary", "3"],
            "--vary applies only to simulated robots, not to robots on --port",
        ),
        (
            ["--port", "red=socket://127.0.0.1:1", "--vary", "3", "--start-offset", "1,0,0"],
            "--vary and --start-offset apply only to simulated robots",
        ),
    ],
)
def test_bad_arguments_exit_2_with_the_message(
    tmp_path: Path, capsys, argv: list[str], needle: str
) -> None:
    status, out, err = run_cli(capsys, "--script", script(tmp_path), *argv)
    assert status == 2
    assert out == ""
    assert err.startswith("emir-console: ") and err.count("\n") == 1
    assert needle in err


def test_bad_script_row_exits_2_with_the_line_number(tmp_path: Path, capsys) -> None:
    path = script(tmp_path, "t,x,y\n0,0,40\n# pause\n1,0,fast\n2,0,0\n")
    status, out, err = run_cli(capsys, "--script", path)
    assert status == 2 and out == ""
    assert f"{path}:4: '1,0,fast' is not three numbers" in err


def test_missing_script_exits_2(tmp_path: Path, capsys) -> None:
    status, _, err = run_cli(capsys, "--script", str(tmp_path / "nope.csv"))
    assert status == 2
    assert "cannot read script" in err and "No such file" in err


def test_unwritable_log_exits_2_before_driving(tmp_path: Path, capsys, worlds) -> None:
    log = tmp_path / "missing-dir" / "run.jsonl"
    status, _, err = run_cli(capsys, "--script", script(tmp_path), "--log", str(log))
    assert status == 2
    assert f"cannot write log '{log}'" in err
    assert all(w.firmware("red").commands_received["move"] == 0 for w in worlds)


def test_run_needs_headless(tmp_path: Path, capsys) -> None:
    assert cli.main(["run", "--script", script(tmp_path)]) == 2
    assert "run needs --headless" in capsys.readouterr().err


# ---------------------------------------------------------------- varied plants, start offsets

SHORT = "t,x,y\n0,0,40\n1,0,0\n"


def test_vary_and_start_offset_from_the_command_line(tmp_path: Path, capsys, worlds) -> None:
    log = tmp_path / "run.jsonl"
    status, out, err = run_cli(
        capsys,
        *("--script", script(tmp_path, SHORT), "--log", str(log)),
        *("--vary", "3", "--start-offset", "-4,2.5,6"),  # a negative first value, no "="
    )
    assert status == 0, err
    summary = json.loads(out)
    assert summary["vary"] == 3
    (world,) = worlds
    config = world.config
    assert config.vary_seed == 3
    assert (config.start_gap_error_cm, config.start_lateral_error_cm) == (-4.0, 2.5)
    assert config.start_heading_error_deg == 6.0
    assert world.params("blue") == vary_params(3, ("red", "blue"))["blue"]
    assert world.params("red") != world.params("blue")
    header = json.loads(log.read_text(encoding="utf-8").splitlines()[0])
    assert header["config"]["vary"] == 3


def test_a_radio_latency_from_the_command_line(tmp_path: Path, capsys, worlds) -> None:
    log = tmp_path / "run.jsonl"
    argv = ("--script", script(tmp_path, SHORT), "--log", str(log), "--radio-latency", "40")
    status, out, err = run_cli(capsys, *argv)
    assert status == 0, err
    assert json.loads(out)["radio_latency_ms"] == 40.0
    (world,) = worlds
    assert world.config.radio_latency_s == 0.04
    header = json.loads(log.read_text(encoding="utf-8").splitlines()[0])
    assert header["config"]["radio_latency_ms"] == 40.0
    status, out, err = run_cli(capsys, "--script", script(tmp_path, SHORT), "--radio-latency", "2s")
    assert status == 2 and out == ""
    assert "--radio-latency '2s' is not a number; give milliseconds each way, 0..1000" in err


def test_a_nominal_log_says_nothing_of_variation(tmp_path: Path) -> None:
    log = tmp_path / "run.jsonl"
    run_simulated(RunOptions(script=parse_script(SHORT), log=log))
    header = json.loads(log.read_text(encoding="utf-8").splitlines()[0])
    assert "vary" not in header["config"]


def test_run_options_world_takes_the_vary_seed_and_start_errors(worlds) -> None:
    options = RunOptions(
        script=parse_script(SHORT),
        world={"vary_seed": 3, "start_lateral_error_cm": 5.0, "start_heading_error_deg": -4.0},
    )
    summary = run_simulated(options)
    assert summary["vary"] == 3
    (world,) = worlds
    assert world.params("red") == vary_params(3, ("red", "blue"))["red"]
    start = world_module.World(world.config).pose("blue")  # behind the leader, 5 cm left
    assert start.y_m == pytest.approx(0.05) and start.heading_deg == pytest.approx(-4.0)


# ---------------------------------------------------------------- robots stop at the end


def test_every_simulated_robot_is_stopped_at_the_end(worlds) -> None:
    options = RunOptions(
        script=parse_script("t,x,y\n0,-30,60\n2,0,0\n"), robots=("red", "blue", "yellow")
    )
    summary = run_simulated(options)
    assert summary["leader_path_m"] > 0.1  # 2 s at 60 %, after the lock and the ramp
    (world,) = worlds
    for name in world.names:
        assert_stopped(world, name)
        assert world.firmware(name).drive.speed_mps == pytest.approx([0.0, 0.0], abs=1e-3)
        assert world.firmware(name).powered  # stopped, not switched off


def test_the_leader_is_not_driven_at_the_scripts_end(tmp_path: Path) -> None:
    """Regression: the virtual clock sums 0.01 s steps and lands just short of the
    script's end, so one more control step ran at "t = 3.0" and drove the leader with
    the previous row for another period (16 steps for a 3 s script at 5 Hz)."""
    log = tmp_path / "run.jsonl"
    summary = run_simulated(RunOptions(script=parse_script(COURSE), log=log))
    steps = [
        record
        for record in map(json.loads, log.read_text(encoding="utf-8").splitlines())
        if record["type"] == "step"
    ]
    assert len(steps) == 15
    assert max(step["t"] for step in steps) < 3.0 - 0.1
    assert summary["followers"]["blue"]["status_packets"] > 0


# ---------------------------------------------------------------- real time over socket://


@pytest.fixture
def served() -> Iterator[SimServer]:
    server = serve_in_background(robots=("red", "blue"))
    try:
        yield server
    finally:
        server.stop()
    assert not server.running


def test_real_time_run_over_socket_drives_then_stops_the_robots(served: SimServer) -> None:
    urls = served.urls
    assert all(url.startswith("socket://127.0.0.1:") for url in urls.values())
    started = time.monotonic()
    summary = run_real_time(
        RunOptions(
            script=parse_script("t,x,y\n0,0,50\n1.5,30,50\n3,0,0\n"),
            ports={"red": urls["red"], "blue": urls["blue"]},
            rate_hz=10,
        )
    )
    elapsed = time.monotonic() - started
    assert elapsed >= 3.0  # the script's length, in real time (longer on a busy machine)
    assert summary["source"] == "serial"
    assert summary["robots"] == ["red", "blue"]
    assert summary["broken"] is None
    assert 10 <= summary["loop"]["steps"] <= 32  # 10 Hz for 3 s: never more (no burst)
    blue = summary["followers"]["blue"]
    assert blue["status_packets"] >= 15  # ~10 Hz telemetry counted while in formation
    assert blue["gap_error_cm"]["rms"] is not None

    def stopped() -> bool:
        with served.lock:
            return all(
                served.world.firmware(n).mode == Mode.STOPPED
                and served.world.firmware(n).commands_received["stop"] >= 1
                for n in ("red", "blue")
            )

    # Stopped by the console's stop, well before the robot's own 1 s watchdog would.
    assert wait_for(stopped, 0.8)
    with served.lock:
        world = served.world
        assert world.pose("red").x_m > 0.2  # the leader really drove
        for name in ("red", "blue"):
            assert_stopped(world, name)
            assert world.firmware(name).commands_received["move"] > 10


def test_real_time_run_from_the_command_line(served: SimServer, tmp_path: Path, capsys) -> None:
    urls = served.urls
    path = script(tmp_path, "t,x,y\n0,0,40\n5,0,0\n")
    status, out, err = run_cli(
        capsys,
        "--script",
        path,
        "--port",
        f"red={urls['red']}",
        "--port",
        f"blue={urls['blue']}",
        "--duration",
        "1.2",
    )
    assert status == 0, err
    summary = json.loads(out)
    assert summary["source"] == "serial" and summary["duration_s"] == 1.2
    assert summary["followers"]["blue"]["status_packets"] > 0

    def stopped() -> bool:
        with served.lock:
            return all(
                served.world.firmware(n).mode == Mode.STOPPED
                and served.world.firmware(n).commands_received["stop"] >= 1
                for n in ("red", "blue")
            )

    assert wait_for(stopped, 0.8)

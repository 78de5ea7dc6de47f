"""Ranger calibration: the fit, the config tables, the loop using it, the command."""

from __future__ import annotations

import functools
import io
import json
from pathlib import Path

import numpy as np
import pytest

from emir_console import cli
from emir_console.calibrate import Plan, fit, measure_real, measure_simulated, simulated_calibration
from emir_console.calibration import (
    CalibrationError,
    RangerCorrection,
    RangerReadings,
    RobotCalibration,
    fit_ranger,
    robust_mean,
)
from emir_console.config import ConfigError, load_config
from emir_console.control import ControlLoop, LoopConfig
from emir_console.formation import FormationMode
from emir_console.joystick import ScriptedJoystick, parse_script
from emir_console.link import RobotLink, VirtualLink
from emir_console.sim.server import serve_in_background
from emir_console.sim.variation import vary_params
from emir_console.sim.world import World
from tests.conftest import wait_for


def sharp_readings(true_cm: float, gain: float, offset_cm: float, n: int = 60, seed: int = 1):
    """Whole-cm readings of a ranger reading ``gain × d + offset`` with noise and a spike."""
    rng = np.random.default_rng(seed)
    values = [round(gain * true_cm + offset_cm + rng.normal(0, 0.45)) for _ in range(n)]
    values[7] = 63  # one spike
    return tuple(float(v) for v in values)


def test_one_gap_fits_the_offset_to_a_fraction_of_a_centimetre() -> None:
    fitted = fit_ranger([RangerReadings("bb", 17.0, sharp_readings(17.0, 1.0, 1.4))])
    assert fitted.correction.scale == 1.0
    assert fitted.correction.offset_cm == pytest.approx(-1.4, abs=0.15)
    assert fitted.dropped == 1  # the spike


def test_two_gaps_fit_scale_and_offset() -> None:
    stages = [
        RangerReadings("cc", d, sharp_readings(d, 1.07, -0.8, seed=k))
        for k, d in enumerate((17.0, 30.0))
    ]
    c = fit_ranger(stages).correction
    assert c.scale == pytest.approx(1 / 1.07, abs=0.02)
    for d in (17.0, 24.0, 30.0):
        assert c.apply(1.07 * d - 0.8) == pytest.approx(d, abs=0.25)


@pytest.mark.parametrize(
    ("stages", "needle"),
    [
        ([RangerReadings("bb", 17.0, (255.0,) * 50)], "bb gave 0 usable readings at 17 cm"),
        ([RangerReadings("bb", 17.0, (26.0,) * 50)], "is the target really at 17 cm?"),
        (
            [RangerReadings("bb", 17.0, (17.0,) * 50), RangerReadings("bb", 30.0, (17.0,) * 50)],
            "the target did not move",
        ),
        (
            [RangerReadings("bb", 17.0, (17.0,) * 50), RangerReadings("bb", 19.0, (19.0,) * 50)],
            "too close for a scale",
        ),
    ],
)
def test_readings_that_cannot_calibrate_say_why(stages, needle: str) -> None:
    with pytest.raises(CalibrationError, match=needle):
        fit_ranger(stages)


def test_a_correction_keeps_nothing_seen_and_too_close_as_they_were() -> None:
    c = RangerCorrection(1.05, -1.5)
    assert c.apply(81) == 81 and c.apply(0) == 0
    assert c.apply(10) == 10.0  # would be 9.0: it stays the closest reading there is
    assert c.apply(20) == pytest.approx(19.5)


def test_config_tables_load_and_bad_ones_name_the_value(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_text("[calibration.blue]\nbb = { scale = 1.02, offset_cm = -0.8 }\n")
    cfg = load_config(path)
    assert cfg.calibration["blue"].correction("bb") == RangerCorrection(1.02, -0.8)
    assert cfg.calibration["blue"].correction("cc") == RangerCorrection()
    for text, needle in [
        ("[calibration.blue]\nbb = { offset_cm = 9.0 }\n", "bb.offset_cm = 9.0 is beyond ±6"),
        ("[calibration.blue]\nzz = { offset_cm = 1.0 }\n", "zz: unknown ranger"),
        ("[calibration.blue]\nbb = { scale = 'x' }\n", "bb.scale = 'x' must be a number"),
        ('[calibration."grey 2"]\nbb = { scale = 1.0 }\n', "[calibration.grey 2]: robot name"),
    ]:
        path.write_text(text)
        with pytest.raises(ConfigError, match=__import__("re").escape(needle)):
            load_config(path)


def test_the_loop_gives_its_controllers_calibrated_readings() -> None:
    """A follower whose bb reads 3 cm long steers to a false tilt unless calibrated."""
    script = parse_script("t,x,y\n0,0,0\n6,0,0\n")

    def run(calibration):
        world = World(robots=("red", "blue"))
        params = world.params("blue")
        assert params.sharp.offsets_cm is None
        clock = lambda: world.now_s  # noqa: E731
        links = [
            VirtualLink(
                n, functools.partial(world.write, n), functools.partial(world.read, n), clock
            )
            for n in ("red", "blue")
        ]
        loop = ControlLoop(
            links,
            ScriptedJoystick(script),
            LoopConfig(formation=FormationMode.BEHIND, start_armed=True, calibration=calibration),
            clock=clock,
        )
        shifts = []
        for _step in range(25):
            for _ in range(20):
                world.step(0.01)
                for link in links:
                    link.pump()
            snap = loop.step(world.now_s)
            raw = links[1].latest()[0].distances_cm
            seen = snap.robots[1].telemetry.distances_cm
            assert snap.robots[1].calibrated == bool(calibration)
            shifts.append((raw[1] - seen[1], raw[2] - seen[2]))
        return loop, shifts

    # A calibration of −3 cm on bb: what the controllers see is the robot's reading
    # less 3 cm, and cc as it was.
    cal = {"blue": RobotCalibration({"bb": RangerCorrection(1.0, -3.0)})}
    plain_loop, plain = run({})
    cal_loop, calibrated = run(cal)
    assert set(plain) == {(0, 0)}
    assert set(calibrated) == {(3.0, 0)}
    plain_gap = plain_loop.figures.summary()["blue"]["gap_error_cm"]["rms"]
    cal_gap = cal_loop.figures.summary()["blue"]["gap_error_cm"]["rms"]
    assert plain_gap != cal_gap


def test_simulated_calibration_recovers_a_varied_robots_ranger_errors() -> None:
    """On a varied plant the fitted corrections undo most of the true error at 17 cm."""
    plan = Plan(("red", "blue"), FormationMode.BEHIND, (17.0,))
    before = measure_simulated(plan, vary_seed=33)
    corrections = simulated_calibration(("red", "blue"), FormationMode.BEHIND, vary_seed=33)
    raw_error = [robust_mean(before[0]["blue"][r].readings_cm)[0] - 17.0 for r in ("bb", "cc")]
    assert max(abs(e) for e in raw_error) > 1.0  # this plant is off by over a centimetre
    after = measure_simulated(plan, vary_seed=33, seed=5)  # fresh noise
    for r in ("bb", "cc"):
        readings = [
            corrections["blue"].correction(r).apply(v) for v in after[0]["blue"][r].readings_cm
        ]
        assert robust_mean(readings)[0] == pytest.approx(17.0, abs=0.3)
    assert vary_params(33, ("red", "blue"))["blue"].sharp.offsets_cm is not None


def test_calibrate_command_on_served_robots_saves_the_tables(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """The real-robot path end to end: TCP links, the operator's Enter, the config file."""
    config = tmp_path / "config.toml"
    config.write_text(
        'theme = "emir-polygon"\n\n[calibration.blue]\ndd = { scale = 1.0, offset_cm = 0.5 }\n'
    )
    server = serve_in_background(robots=("red", "blue"), vary_seed=3)
    try:
        monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
        status = cli.main(
            [
                "calibrate",
                "--port",
                f"red={server.urls['red']}",
                "--port",
                f"blue={server.urls['blue']}",
                "--config",
                str(config),
                "--samples",
                "20",
            ]
        )
    finally:
        server.stop()
    out, err = capsys.readouterr()
    assert status == 0, err
    assert "Place blue 17 cm behind red" in out and "saved to" in out
    saved = load_config(config)
    assert saved.theme == "emir-polygon"  # the rest of the file is kept
    blue = saved.calibration["blue"]
    assert blue.correction("dd") == RangerCorrection(1.0, 0.5)  # an earlier beside fit stays
    assert {"bb", "cc"} <= set(blue.corrections)
    # This plant's cc reads about 1 cm short at 17 cm (measure_simulated agrees).
    assert blue.correction("cc").offset_cm == pytest.approx(1.04, abs=0.4)


def test_calibrate_without_an_operator_says_so(monkeypatch) -> None:
    server = serve_in_background(robots=("red", "blue"))
    links = [RobotLink(server.urls[n], name=n).start() for n in ("red", "blue")]
    try:

        def no_operator(_message: str) -> None:
            raise CalibrationError("no operator at the terminal to place the robots")

        with pytest.raises(CalibrationError, match="no operator"):
            measure_real(Plan(("red", "blue")), links, no_operator)
        # The robots were sent stop before anything else (the server counts it once
        # its thread has read it).
        assert wait_for(
            lambda: all(server.world.commands_received(n) >= 1 for n in ("red", "blue"))
        )
    finally:
        for link in links:
            link.close()
        server.stop()


def test_simulated_calibrate_command_prints_and_saves_nothing(tmp_path: Path, capsys) -> None:
    status = cli.main(
        ["calibrate", "--vary", "3", "--second", "30", "--config", str(tmp_path / "c.toml")]
    )
    out, _ = capsys.readouterr()
    assert status == 0
    assert "blue bb: read" in out and "blue cc: read" in out and "nothing saved" in out
    assert not (tmp_path / "c.toml").exists()


def test_a_plan_needs_a_follower_and_sane_gaps() -> None:
    with pytest.raises(CalibrationError, match="a leader and at least one follower"):
        Plan(("red",))
    with pytest.raises(CalibrationError, match="50 cm is outside 12–40 cm"):
        Plan(("red", "blue"), distances_cm=(50.0,))


def test_fit_names_the_robot_and_the_ranger() -> None:
    plan = Plan(("red", "blue"), FormationMode.BESIDE)
    # Standing behind, not beside: blue's right-hand pair sees nothing.
    stages = measure_simulated(Plan(("red", "blue"), FormationMode.BEHIND), seed=0)
    beside_view = [{"blue": {"dd": RangerReadings("dd", 17.0, (255.0,) * 20)}}]
    assert stages[0]["blue"]["bb"].readings_cm
    with pytest.raises(CalibrationError, match="blue: dd gave 0 usable readings"):
        fit(plan, beside_view)


def test_run_calibrate_measures_simulated_robots_first(tmp_path: Path, capsys) -> None:
    """run --calibrate: the log's header carries the fitted tables, the figures use them."""
    script = tmp_path / "course.csv"
    script.write_text("t,x,y\n0,0,30\n3,0,0\n", encoding="utf-8")
    log = tmp_path / "run.jsonl"
    argv = ["run", "--headless", "--script", str(script), "--vary", "33", "--log", str(log)]
    assert cli.main([*argv, "--calibrate"]) == 0
    calibrated = json.loads(capsys.readouterr().out)
    header = json.loads(log.read_text(encoding="utf-8").splitlines()[0])
    assert set(header["config"]["calibration"]["blue"]) == {"bb", "cc"}
    assert cli.main(argv) == 0
    plain = json.loads(capsys.readouterr().out)
    # This plant's pair reads 1.4 cm apart at the same plate: calibrated, the plate
    # angle the figures see is smaller.
    blue_cal, blue_plain = calibrated["followers"]["blue"], plain["followers"]["blue"]
    assert blue_cal["plate_angle_deg"]["rms"] < blue_plain["plate_angle_deg"]["rms"]


def test_run_calibrate_is_refused_for_real_robots(tmp_path: Path, capsys) -> None:
    script = tmp_path / "course.csv"
    script.write_text("t,x,y\n0,0,30\n3,0,0\n", encoding="utf-8")
    argv = ["run", "--headless", "--script", str(script), "--port", "red=loop://"]
    assert cli.main([*argv, "--calibrate"]) == 2
    err = capsys.readouterr().err
    assert "--calibrate measures simulated robots" in err
    assert "emir-console calibrate --port" in err

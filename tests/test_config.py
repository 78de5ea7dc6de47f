"""Robots, ports and the TOML config file: every bad value is named, with the fix."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from emir_console.config import (
    ConfigError,
    FileConfig,
    default_config_path,
    load_config,
    parse_port_specs,
    parse_robot_names,
    positive,
)


def write(tmp_path: Path, text: str | bytes, name: str = "config.toml") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


# ---------------------------------------------------------------- --port NAME=URL


def test_port_specs_keep_the_leader_first() -> None:
    ports = parse_port_specs(["Blue = socket://127.0.0.1:7002", "red=/dev/rfcomm0"])
    assert list(ports.items()) == [
        ("blue", "socket://127.0.0.1:7002"),
        ("red", "/dev/rfcomm0"),
    ]


@pytest.mark.parametrize(
    ("specs", "needles"),
    [
        (["Pink!=/dev/rfcomm0"], ["'pink!'", "is not a lowercase letter, then up to 15"]),
        (
            ["red=/dev/rfcomm0", "red=/dev/rfcomm1"],
            ["'red=/dev/rfcomm1'", "robot 'red' is given twice"],
        ),
        (
            ["red=/dev/rfcomm0", "blue=/dev/rfcomm0"],
            ["/dev/rfcomm0 is already given to red", "each robot needs its own port"],
        ),
        (["/dev/rfcomm0"], ["'/dev/rfcomm0'", "expected NAME=URL", "red=/dev/rfcomm0"]),
        (["red="], ["'red='", "expected NAME=URL"]),
        (["=/dev/rfcomm0"], ["'=/dev/rfcomm0'", "expected NAME=URL"]),
    ],
)
def test_bad_port_specs_name_the_value_and_the_fix(specs: list[str], needles: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        parse_port_specs(specs)
    message = str(info.value)
    assert message.startswith("--port ")
    for needle in needles:
        assert needle in message


def test_unknown_robot_does_not_promise_a_config_fix_that_does_not_exist() -> None:
    """Regression: the message said "add others under [robots] in the config file",
    but the config file's [robots] table rejects unknown names too."""
    with pytest.raises(ConfigError) as info:
        parse_port_specs(["pink robot=/dev/rfcomm0"])
    assert "add others" not in str(info.value)


# ---------------------------------------------------------------- robot names


def test_robot_names_are_normalised() -> None:
    assert parse_robot_names(" Red, blue ,yellow") == ["red", "blue", "yellow"]


def test_any_robot_names_any_number() -> None:
    """A lab with more robots than the three colours: any names, ten and more."""
    names = [f"emir-{k:02d}" for k in range(12)]
    assert parse_robot_names(",".join(names)) == names
    ports = parse_port_specs([f"{n}=socket://127.0.0.1:{7000 + k}" for k, n in enumerate(names)])
    assert list(ports) == names


def test_robot_colours_come_from_the_name_alone() -> None:
    """A colour name keeps its colour; any other name gets a palette colour that depends
    on the name only (a watcher on another machine draws it the same)."""
    from emir_console.robots import PALETTE, ROBOT_COLOURS, robot_colour

    assert robot_colour("red") == ROBOT_COLOURS["red"]
    others = [f"emir-{k:02d}" for k in range(10)]
    assert all(robot_colour(n) in PALETTE for n in others)
    assert [robot_colour(n) for n in others] == [robot_colour(n) for n in list(others)]
    # A numbered fleet, however numbered, is told apart: up to 12 in a row.
    for fleet in (others, [f"r{k}" for k in range(10)], [f"robot{k}" for k in range(1, 13)]):
        assert len({robot_colour(n) for n in fleet}) == len(fleet), fleet
    words = ["alpha", "bravo", "charlie", "delta", "echo", "foxtrot", "golf", "hotel"]
    assert len({robot_colour(n) for n in words}) >= 5  # others spread over the palette
    assert not set(PALETTE) & set(ROBOT_COLOURS.values())


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("red,pink/2", ["robot name 'pink/2' is not", "'-' or '_'"]),
        ("red," + "x" * 17, ["is not a lowercase letter, then up to 15"]),
        ("red,blue,red", ["robot 'red' is given twice", "'red,blue,red'"]),
        (" , ", ["give at least one name", "red,blue"]),
    ],
)
def test_bad_robot_names(text: str, needles: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        parse_robot_names(text)
    for needle in needles:
        assert needle in str(info.value)


@pytest.mark.parametrize(
    ("value", "high", "needle"),
    [
        (0.0, 100.0, "--rate = 0 is out of range; use a value between 0 (exclusive) and 100"),
        (-1.0, None, "--rate = -1 is out of range; use a value above 0"),
        (200.0, 100.0, "--rate = 200 is out of range"),
        (float("nan"), None, "--rate = nan is out of range"),
    ],
)
def test_positive_names_the_option_and_range(value: float, high: float | None, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        positive("--rate", value, high=high)


def test_infinity_is_not_a_positive_number() -> None:
    """Regression: ``--duration inf`` passed validation and the simulated run never ended."""
    with pytest.raises(ConfigError, match="--duration = inf is out of range"):
        positive("--duration", float("inf"))


def test_positive_accepts_the_upper_limit() -> None:
    assert positive("--turn-limit", 100.0, high=100.0) == 100.0


# ---------------------------------------------------------------- the config file


def test_missing_default_file_is_an_empty_config(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert default_config_path() == tmp_path / "emir-console" / "config.toml"
    cfg = load_config(None)
    assert cfg == FileConfig(path=tmp_path / "emir-console" / "config.toml")


def test_default_path_falls_back_to_dot_config(monkeypatch) -> None:
    monkeypatch.delenv("XDG_CONFIG_HOME", raising=False)
    assert default_config_path() == Path.home() / ".config" / "emir-console" / "config.toml"


def test_missing_file_given_with_config_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=f"config file '{re.escape(str(path))}' does not exist"):
        load_config(path, required=True)


def test_full_config_reads_back(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
theme = "emir-high-contrast"
rate_hz = 10
turn_limit_pct = 25.5
controller = "thesis"
[robots]
blue = "/dev/rfcomm1"
red = "socket://127.0.0.1:7001"
[gains.default]
"speed.kp" = 3
[gains.thesis]
"distance.kp" = 2.5
angle.ki = 0.1
""",
    )
    cfg = load_config(path)
    assert list(cfg.ports.items()) == [("blue", "/dev/rfcomm1"), ("red", "socket://127.0.0.1:7001")]
    assert cfg.theme == "emir-high-contrast"
    assert cfg.rate_hz == 10.0 and isinstance(cfg.rate_hz, float)
    assert cfg.turn_limit_pct == 25.5
    assert cfg.controller == "thesis"
    assert cfg.gains == {
        "default": {"speed.kp": 3},
        "thesis": {"distance.kp": 2.5, "angle": {"ki": 0.1}},
    }
    assert cfg.path == path


def _options(tmp_path: Path, text: str, *argv: str):
    from emir_console.cli import build_parser, session_options

    path = write(tmp_path, text)
    return session_options(build_parser().parse_args(["--config", str(path), *argv]))


def test_flip_rotation_on_the_command_line_must_name_a_robot_of_the_run(tmp_path: Path) -> None:
    """Any name is a robot name now, so a typo would flip nothing, silently."""
    options, _theme = _options(tmp_path, "", "--robots", "red,blue", "--flip-rotation", "blue")
    assert options.flip_rotation == ("blue",)
    with pytest.raises(ConfigError, match=r"--flip-rotation bleu: not a robot of this run"):
        _options(tmp_path, "", "--robots", "red,blue", "--flip-rotation", "bleu")
    # The file may name robots that are not on today's polygon.
    options, _theme = _options(tmp_path, 'flip_rotation = ["yellow"]\n', "--robots", "red,blue")
    assert options.flip_rotation == ("yellow",)


def test_gains_from_the_file_reach_the_controllers(tmp_path: Path) -> None:
    options, _theme = _options(
        tmp_path, '[gains.default]\n"speed.kp" = 2.5\n[gains.thesis]\nangle.ki = 0.25\n'
    )
    assert options.controller_configs["default"].speed.kp == 2.5
    assert options.controller_configs["thesis"].angle.ki == 0.25


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("gap_kp = 3", "unknown gain 'gap_kp'; known: "),
        ("init_readings = 2.5", "init_readings = 2.5 must be a whole number"),
        ('"speed.kp" = -1', "speed.kp = -1 must not be negative"),
        ('"speed.kp" = inf', "speed.kp = inf is not a finite number"),
        ('"speed.kp" = nan', "speed.kp = nan is not a finite number"),
    ],
)
def test_a_gain_that_is_not_one_is_refused_at_start_up(tmp_path: Path, line, needle) -> None:
    with pytest.raises(ConfigError) as info:
        _options(tmp_path, f"[gains.default]\n{line}\n")
    assert needle in str(info.value)
    assert "[gains.default]" in str(info.value)  # where to fix it


def test_the_command_line_wins_over_the_config_file(tmp_path: Path) -> None:
    text = """
rate_hz = 10
turn_limit_pct = 25
controller = "thesis"
[robots]
red = "socket://127.0.0.1:7001"
blue = "socket://127.0.0.1:7002"
"""
    options, _ = _options(tmp_path, text)
    assert (options.rate_hz, options.controller) == (10.0, "thesis")
    assert options.mapping.turn_limit_pct == 25
    assert list(options.ports) == ["red", "blue"]
    options, _ = _options(
        tmp_path,
        text,
        "--rate", "7", "--controller", "default", "--turn-limit", "15",
        "--port", "yellow=socket://127.0.0.1:7003", "--port", "red=socket://127.0.0.1:7001",
    )  # fmt: skip
    assert (options.rate_hz, options.controller) == (7.0, "default")
    assert options.mapping.turn_limit_pct == 15
    assert list(options.ports) == ["yellow", "red"]  # the command line's robots, leader first


def test_bad_toml_names_the_file_and_the_line(tmp_path: Path) -> None:
    path = write(tmp_path, 'theme = "a"\nrate_hz 5\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: not valid TOML")
    assert "line 2" in message


def test_unknown_keys_are_listed_with_the_known_ones(tmp_path: Path) -> None:
    path = write(tmp_path, "rate = 5\nthem = 'x'\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "unknown setting(s) rate, them" in message
    known = (
        "bus, calibration, controller, flip_rotation, gains, rate_hz, robots, theme, turn_limit_pct"
    )
    assert f"known: {known}" in message


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("rate_hz = 'fast'", "rate_hz = 'fast' must be a number"),
        ("rate_hz = true", "rate_hz = True must be a number"),
        ("turn_limit_pct = [10]", "turn_limit_pct = [10] must be a number"),
        ("rate_hz = 0", "rate_hz = 0 is out of range"),
        ("turn_limit_pct = -5", "turn_limit_pct = -5 is out of range"),
        ("theme = 3", "theme = 3 must be a name in quotes"),
        ("robots = 'red'", '[robots] must be a table of name = "URL"'),
        ("gains = 1", "[gains.NAME] tables expected, e.g. [gains.default]"),
        ("[gains]\ndefault = 1", "[gains.NAME] tables expected"),
    ],
)
def test_wrong_types_and_ranges_name_the_value(tmp_path: Path, text: str, needle: str) -> None:
    path = write(tmp_path, text + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert needle in str(info.value)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (
            "[robots]\nred = 5",
            '[robots] red = 5 must be a port in quotes, e.g. red = "/dev/rfcomm0"',
        ),
        ("[robots]\nred = {path = 'x'}", "[robots] red = {'path': 'x'} must be a port in quotes"),
        ("controller = 5", "controller = 5 is unknown; use one of thesis, default"),
        ("controller = 'fancy'", "controller = 'fancy' is unknown; use one of thesis, default"),
        ("turn_limit_pct = 500", "turn_limit_pct = 500 is out of range"),
        ("rate_hz = 1000", "rate_hz = 1000 is out of range"),
        ("rate_hz = inf", "rate_hz = inf is out of range"),
        ("[gains.fancy]\nkp = 1", "[gains.fancy] names no controller; use [gains.thesis] or"),
        ("[gains.default]\ngap_kp = 'x'", "[gains.default] gap_kp = 'x' must be a number"),
        (
            "[gains.thesis]\ndistance.kp = true",
            "[gains.thesis] distance.kp = True must be a number",
        ),
    ],
)
def test_values_that_used_to_slip_through(tmp_path: Path, text: str, needle: str) -> None:
    """Regression: a number as a port (``red = 5`` became the URL "5"), an unknown or
    non-string controller, a turn limit above 100 % (the CLI refuses it), an infinite
    rate and non-numeric gains were all accepted by load_config."""
    path = write(tmp_path, text + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert needle in str(info.value)


@pytest.mark.parametrize(
    ("robots", "needles"),
    [
        ('"pink robot" = "/dev/rfcomm0"', ["robot name 'pink robot' is not"]),
        ('red = "/dev/rfcomm0"\nblue = "/dev/rfcomm0"', ["already given to red"]),
        ('red = ""', ["expected NAME=URL"]),
    ],
)
def test_robots_table_errors_name_the_file_not_a_flag(
    tmp_path: Path, robots: str, needles: list[str]
) -> None:
    """Regression: errors in the file's [robots] table said "--port …", a flag the
    user never typed, and did not name the file."""
    path = write(tmp_path, "[robots]\n" + robots + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: [robots] ")
    assert "--port" not in message
    for needle in needles:
        assert needle in message


def test_robot_given_twice_in_the_file_differing_only_in_case(tmp_path: Path) -> None:
    path = write(tmp_path, '[robots]\nred = "/dev/rfcomm0"\nRED = "/dev/rfcomm1"\n')
    with pytest.raises(ConfigError, match="robot 'red' is given twice"):
        load_config(path)


def test_unreadable_config_says_why(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.mkdir()  # a directory where the file should be
    with pytest.raises(
        ConfigError, match=f"cannot read config '{re.escape(str(path))}': Is a directory"
    ):
        load_config(path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_config_without_permission_says_why(tmp_path: Path) -> None:
    path = write(tmp_path, "rate_hz = 5\n")
    path.chmod(0)
    try:
        with pytest.raises(ConfigError, match="Permission denied"):
            load_config(path)
    finally:
        path.chmod(0o600)


def test_non_utf8_config_is_a_config_error(tmp_path: Path) -> None:
    """Regression: a config saved in Latin-1 crashed with a UnicodeDecodeError traceback."""
    path = write(tmp_path, 'theme = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="is not a UTF-8 text file; save it as UTF-8"):
        load_config(path)


def test_flip_rotation_names_robots(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, 'flip_rotation = ["blue"]\n')).flip_rotation == ["blue"]
    with pytest.raises(ConfigError, match="flip_rotation: robots 'green!': robot name 'green!'"):
        load_config(write(tmp_path, 'flip_rotation = ["green!"]\n'))
    with pytest.raises(ConfigError, match="must be a list of robot names"):
        load_config(write(tmp_path, 'flip_rotation = "blue"\n'))

"""Robots, ports and options from the command line and the config file, validated.

Every bad value gets a :class:`ConfigError` whose message names the value
and the fix. The config file is TOML; its default location is
``$XDG_CONFIG_HOME/emir-console/config.toml`` (``~/.config/…``).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.calibration import CalibrationError, RobotCalibration, calibration_from_table
from emir_console.formation import CONTROLLERS
from emir_console.robots import (  # noqa: F401 - re-exported
    LAB_ROBOTS,
    ROBOT_COLOURS,
    ROBOT_NAME_RULE,
    robot_name_problem,
)


class ConfigError(ValueError):
    """A bad configuration value or argument; the message names it and the fix."""


def default_config_path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(Path.home(), ".config")
    return Path(base) / "emir-console" / "config.toml"


def parse_port_specs(specs: Iterable[str], *, source: str = "--port") -> dict[str, str]:
    """``NAME=URL`` pairs (leader first) to an ordered {name: url}.

    ``source`` says where the pairs came from, for the messages (``--port`` or
    the config file's ``[robots]`` table).
    """
    ports: dict[str, str] = {}
    for spec in specs:
        name, sep, url = spec.partition("=")
        name, url = name.strip().lower(), url.strip()
        if not sep or not name or not url:
            raise ConfigError(
                f"{source} {spec!r}: expected NAME=URL, e.g. red=/dev/rfcomm0 or"
                " blue=socket://127.0.0.1:7002"
            )
        if (problem := robot_name_problem(name)) is not None:
            raise ConfigError(f"{source} {spec!r}: {problem}")
        if name in ports:
            raise ConfigError(f"{source} {spec!r}: robot {name!r} is given twice")
        for other, other_url in ports.items():
            if other_url == url:
                raise ConfigError(
                    f"{source} {spec!r}: {url} is already given to {other}; each robot needs"
                    " its own port"
                )
        ports[name] = url
    return ports


def parse_robot_names(text: str) -> list[str]:
    """``red,blue`` to a list, validated (robot names, none twice, at least one)."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise ConfigError(f"robots {text!r}: give at least one name, e.g. red,blue")
    for name in names:
        if (problem := robot_name_problem(name)) is not None:
            raise ConfigError(f"robots {text!r}: {problem}")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ConfigError(f"robot {name!r} is given twice in {text!r}")
        seen.add(name)
    return names


def positive(name: str, value: float, *, low: float = 0.0, high: float | None = None) -> float:
    """Check ``low < value <= high`` (and finite); the error names the option and range."""
    if not value > low or (high is not None and value > high) or not math.isfinite(value):
        limit = (
            f"between {low:g} (exclusive) and {high:g}" if high is not None else f"above {low:g}"
        )
        raise ConfigError(f"{name} = {value:g} is out of range; use a value {limit}")
    return value


@dataclass
class FileConfig:
    """What the TOML config file may set (all optional)."""

    ports: dict[str, str] = field(default_factory=dict)
    theme: str | None = None
    rate_hz: float | None = None
    turn_limit_pct: float | None = None
    controller: str | None = None
    flip_rotation: list[str] = field(default_factory=list)
    """Robots whose firmware turns the other way (positive r turns right)."""
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    calibration: dict[str, RobotCalibration] = field(default_factory=dict)
    """Per robot: its rangers' corrections (``emir-console calibrate`` writes them)."""
    bus: dict[str, Any] = field(default_factory=dict)
    """The ``[bus]`` table, checked: enabled, listen, connect, fleet, zenoh_config, user,
    password (docs/bus.md)."""
    path: Path | None = None


_TOP_KEYS = {
    "robots",
    "theme",
    "rate_hz",
    "turn_limit_pct",
    "controller",
    "gains",
    "flip_rotation",
    "calibration",
    "bus",
}

_BUS_KEYS: dict[str, type | tuple[type, ...]] = {
    "enabled": bool,
    "listen": (str, list),
    "connect": (str, list),
    "fleet": str,
    "zenoh_config": str,
    "user": str,
    "password": str,
}


def load_config(path: Path | None, *, required: bool = False) -> FileConfig:
    """Read the config file; a missing default file is an empty config.

    The format::

        theme = "emir-high-contrast"
        rate_hz = 5
        [robots]              # leader first
        red = "/dev/rfcomm0"
        blue = "/dev/rfcomm1"
        [gains.default]       # dotted names, as the gains dialog shows them
        "speed.kp" = 3.0
        lead_s = 0.2
        [calibration.blue]    # emir-console calibrate writes these
        bb = { scale = 1.0, offset_cm = -0.84 }

    A name that is not a gain (``gap_kp``) is refused when the console starts,
    with the list of the names that are.
    """
    path = path or default_config_path()
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if required:
            raise ConfigError(f"config file {str(path)!r} does not exist") from None
        return FileConfig(path=path)
    except OSError as exc:
        raise ConfigError(f"cannot read config {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(
            f"config {str(path)!r} is not a UTF-8 text file; save it as UTF-8 TOML"
        ) from None
    try:
        data: dict[str, Any] = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(
            f"{path}: unknown setting(s) {', '.join(sorted(unknown))}; known:"
            f" {', '.join(sorted(_TOP_KEYS))}"
        )
    cfg = FileConfig(path=path)
    robots = data.get("robots", {})
    if not isinstance(robots, dict):
        raise ConfigError(f'{path}: [robots] must be a table of name = "URL"')
    for name, url in robots.items():
        if not isinstance(url, str):
            raise ConfigError(
                f"{path}: [robots] {name} = {url!r} must be a port in quotes,"
                f' e.g. {name} = "/dev/rfcomm0"'
            )
    cfg.ports = parse_port_specs(
        (f"{k}={v}" for k, v in robots.items()), source=f"{path}: [robots]"
    )
    if "theme" in data:
        if not isinstance(data["theme"], str):
            raise ConfigError(f"{path}: theme = {data['theme']!r} must be a name in quotes")
        cfg.theme = data["theme"]
    for key in ("rate_hz", "turn_limit_pct"):
        if key in data:
            value = data[key]
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ConfigError(f"{path}: {key} = {value!r} must be a number")
            # The same ranges as --rate and --turn-limit on the command line.
            setattr(cfg, key, positive(f"{path}: {key}", float(value), high=100.0))
    if "controller" in data:
        if data["controller"] not in CONTROLLERS:
            raise ConfigError(
                f"{path}: controller = {data['controller']!r} is unknown; use one of"
                f" {', '.join(CONTROLLERS)} (in quotes)"
            )
        cfg.controller = data["controller"]
    flip = data.get("flip_rotation", [])
    if not isinstance(flip, list) or not all(isinstance(n, str) for n in flip):
        raise ConfigError(
            f"{path}: flip_rotation = {flip!r} must be a list of robot names,"
            ' e.g. flip_rotation = ["blue"]'
        )
    try:
        cfg.flip_rotation = parse_robot_names(",".join(flip)) if flip else []
    except ConfigError as exc:
        raise ConfigError(f"{path}: flip_rotation: {exc}") from None
    gains = data.get("gains", {})
    if not isinstance(gains, dict) or not all(isinstance(v, dict) for v in gains.values()):
        raise ConfigError(f"{path}: [gains.NAME] tables expected, e.g. [gains.default]")
    for controller, table in gains.items():
        if controller not in CONTROLLERS:
            raise ConfigError(
                f"{path}: [gains.{controller}] names no controller; use"
                f" {' or '.join(f'[gains.{c}]' for c in CONTROLLERS)}"
            )
        for key, value in table.items():
            # A dotted key (distance.kp = 2) or a sub-table is one level deeper.
            entries = value.items() if isinstance(value, dict) else [("", value)]
            for sub, number in entries:
                if not isinstance(number, int | float) or isinstance(number, bool):
                    name = f"{key}.{sub}" if sub else key
                    raise ConfigError(
                        f"{path}: [gains.{controller}] {name} = {number!r} must be a number"
                    )
    cfg.gains = gains
    cfg.calibration = _calibration(path, data.get("calibration", {}))
    cfg.bus = _bus_table(path, data.get("bus", {}))
    return cfg


def _bus_table(path: Path, table: object) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f'{path}: [bus] must be a table, e.g. [bus] fleet = "lab"')
    unknown = set(table) - set(_BUS_KEYS)
    if unknown:
        raise ConfigError(
            f"{path}: [bus] unknown setting(s) {', '.join(sorted(unknown))}; known:"
            f" {', '.join(_BUS_KEYS)}"
        )
    out: dict[str, Any] = {}
    for key, value in table.items():
        if not isinstance(value, _BUS_KEYS[key]):
            raise ConfigError(f"{path}: [bus] {key} = {value!r} has the wrong type")
        if key in ("listen", "connect"):
            value = [value] if isinstance(value, str) else value
            if not all(isinstance(v, str) for v in value):
                raise ConfigError(
                    f"{path}: [bus] {key} = {value!r} must be endpoints in quotes,"
                    ' e.g. ["tcp/127.0.0.1:7447"]'
                )
        out[key] = value
    return out


def _calibration(path: Path, tables: object) -> dict[str, RobotCalibration]:
    if not isinstance(tables, dict) or not all(isinstance(v, dict) for v in tables.values()):
        raise ConfigError(f"{path}: [calibration.NAME] tables expected, e.g. [calibration.blue]")
    out: dict[str, RobotCalibration] = {}
    for robot, table in tables.items():
        if (problem := robot_name_problem(robot)) is not None:
            raise ConfigError(f"{path}: [calibration.{robot}]: {problem}")
        try:
            out[robot] = calibration_from_table(table, f"{path}: [calibration.{robot}]")
        except CalibrationError as exc:
            raise ConfigError(str(exc)) from None
    return out


def save_gains(path: Path, controller: str, table: str) -> None:
    """Write the ``[gains.CONTROLLER]`` table into the config file, keeping the rest."""
    save_table(path, f"[gains.{controller}]", table)


def save_table(path: Path, header: str, table: str) -> None:
    """Write ``table`` (starting with ``header``, e.g. ``[calibration.blue]``) into the
    config file, keeping the rest.

    An existing table of that name is replaced; the file is created if needed.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        text = ""
    lines = text.splitlines()
    out: list[str] = []
    skipping = False
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("["):
            skipping = stripped.split("#", 1)[0].strip() == header
        if not skipping:
            out.append(line)
    while out and not out[-1].strip():
        out.pop()
    new_text = ("\n".join(out) + "\n\n" if out else "") + table
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(new_text, encoding="utf-8")
    tmp.replace(path)

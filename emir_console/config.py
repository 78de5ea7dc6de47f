"""Robots, ports and options from the command line and the config file, validated.

Every bad value gets a :class:`ConfigError` whose message names the value
and the fix. The config file is TOML; its default location is
``$XDG_CONFIG_HOME/emir-console/config.toml`` (``~/.config/…``).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROBOT_COLOURS: dict[str, str] = {"red": "#d8363a", "blue": "#3a6fd8", "yellow": "#e8c21c"}
"""The three eMIRs and their top-plate colours."""


class ConfigError(ValueError):
    """A bad configuration value or argument; the message names it and the fix."""


def default_config_path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(Path.home(), ".config")
    return Path(base) / "emir-console" / "config.toml"


def parse_port_specs(specs: Iterable[str], known: Iterable[str] = ROBOT_COLOURS) -> dict[str, str]:
    """``NAME=URL`` pairs (leader first) to an ordered {name: url}."""
    known = list(known)
    ports: dict[str, str] = {}
    for spec in specs:
        name, sep, url = spec.partition("=")
        name, url = name.strip().lower(), url.strip()
        if not sep or not name or not url:
            raise ConfigError(
                f"--port {spec!r}: expected NAME=URL, e.g. red=/dev/rfcomm0 or"
                " blue=socket://127.0.0.1:7002"
            )
        if name not in known:
            raise ConfigError(
                f"--port {spec!r}: unknown robot {name!r}; known robots: {', '.join(known)}"
                " (add others under [robots] in the config file)"
            )
        if name in ports:
            raise ConfigError(f"--port {spec!r}: robot {name!r} is given twice")
        for other, other_url in ports.items():
            if other_url == url:
                raise ConfigError(
                    f"--port {spec!r}: {url} is already given to {other}; each robot needs"
                    " its own port"
                )
        ports[name] = url
    return ports


def parse_robot_names(text: str, known: Iterable[str] = ROBOT_COLOURS) -> list[str]:
    """``red,blue`` to a list, validated (known names, none twice, at least one)."""
    known = list(known)
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise ConfigError(f"robots {text!r}: give at least one name, e.g. red,blue")
    for name in names:
        if name not in known:
            raise ConfigError(f"unknown robot {name!r}; known robots: {', '.join(known)}")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ConfigError(f"robot {name!r} is given twice in {text!r}")
        seen.add(name)
    return names


def positive(name: str, value: float, *, low: float = 0.0, high: float | None = None) -> float:
    """Check ``low < value <= high``; the error names the option and range."""
    if not value > low or (high is not None and value > high):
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
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    path: Path | None = None


_TOP_KEYS = {"robots", "theme", "rate_hz", "turn_limit_pct", "controller", "gains"}


def load_config(path: Path | None, *, required: bool = False) -> FileConfig:
    """Read the config file; a missing default file is an empty config.

    The format::

        theme = "emir-high-contrast"
        rate_hz = 5
        [robots]              # leader first
        red = "/dev/rfcomm0"
        blue = "/dev/rfcomm1"
        [gains.default]
        gap_kp = 3.0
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
    cfg.ports = parse_port_specs(f"{k}={v}" for k, v in robots.items())
    if "theme" in data:
        if not isinstance(data["theme"], str):
            raise ConfigError(f"{path}: theme = {data['theme']!r} must be a name in quotes")
        cfg.theme = data["theme"]
    for key in ("rate_hz", "turn_limit_pct"):
        if key in data:
            value = data[key]
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ConfigError(f"{path}: {key} = {value!r} must be a number")
            setattr(cfg, key, positive(f"{path}: {key}", float(value)))
    if "controller" in data:
        cfg.controller = str(data["controller"])
    gains = data.get("gains", {})
    if not isinstance(gains, dict) or not all(isinstance(v, dict) for v in gains.values()):
        raise ConfigError(f"{path}: [gains.NAME] tables expected, e.g. [gains.default]")
    cfg.gains = gains
    return cfg

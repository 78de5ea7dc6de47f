"""Controller gains as flat, named numbers: for the tuning dialog and the config file.

A controller's config is a frozen dataclass, possibly with nested ones
(``distance.kp``). :func:`tunable` lists its numbers by dotted path;
:func:`with_value` returns a new config with one changed, validated.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from emir_console.formation import DefaultConfig, ThesisConfig

CONFIG_TYPES: dict[str, type] = {"thesis": ThesisConfig, "default": DefaultConfig}


class GainError(ValueError):
    """A gain name or value that cannot be used; the message says why."""


def default_config(controller: str) -> Any:
    try:
        return CONFIG_TYPES[controller]()
    except KeyError:
        raise GainError(
            f"unknown controller {controller!r}; choose one of: {', '.join(CONFIG_TYPES)}"
        ) from None


def tunable(config: Any, prefix: str = "") -> dict[str, float]:
    """Every number in ``config`` (ints and floats, nested dataclasses too) by dotted path."""
    out: dict[str, float] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(tunable(value, path + "."))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out[path] = value
    return out


TUNING_NAMES = frozenset(
    {
        "kp",
        "ki",
        "kd",
        "lead_s",
        "integral_limit_pct",
        "heading_max_deg",
        "side_bias_max_deg",
        "max_speed_pct",
        "max_rotation_pct",
        "speed_limit_pct",
        "min_leader_scale",
    }
)
"""Numbers an operator tunes (besides any ``*_gain_*`` and ``*_ki_*``): the rest is
geometry, noise models and thresholds, shown under "Advanced"."""


def is_tuning_gain(path: str) -> bool:
    """True for a gain an operator tunes (``speed.kp``, ``heading_gain_per_s``)."""
    if path.startswith(("noise.", "beside_noise.", "sensors.", "reverse.")):
        return False
    last = path.rsplit(".", 1)[-1]
    return last in TUNING_NAMES or "_gain_" in last or "_ki_" in last


def split_tuning(values: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """(the tuning gains, everything else), each in the config's order."""
    tuning = {k: v for k, v in values.items() if is_tuning_gain(k)}
    return tuning, {k: v for k, v in values.items() if k not in tuning}


def with_value(config: Any, path: str, value: float, _whole: str | None = None) -> Any:
    """A copy of ``config`` with the number at ``path`` set to ``value``.

    Errors name the whole dotted path (``speed.kp``), as the file and the dialog do.
    """
    whole = path if _whole is None else _whole
    if not math.isfinite(value):
        raise GainError(f"{whole} = {value} is not a finite number")
    head, _, rest = path.partition(".")
    names = {f.name for f in dataclasses.fields(config)}
    if head not in names:
        if _whole is None:
            known = ", ".join(sorted(tunable(config)))
            raise GainError(f"unknown gain {whole!r}; known: {known}")
        raise GainError(f"unknown gain {whole!r}")
    current = getattr(config, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise GainError(f"{head} has no part {rest!r}")
        return dataclasses.replace(config, **{head: with_value(current, rest, value, whole)})
    if isinstance(current, bool) or not isinstance(current, int | float):
        raise GainError(f"{whole} is not a number")
    if isinstance(current, int):
        if value != int(value):
            raise GainError(f"{whole} = {value:g} must be a whole number")
        value = int(value)
    if value < 0:
        raise GainError(f"{whole} = {value:g} must not be negative")
    return dataclasses.replace(config, **{head: value})


def apply_all(config: Any, values: dict[str, Any], source: str = "config") -> Any:
    """Apply a {dotted path: number} table (e.g. from the config file)."""
    for path, value in values.items():
        if isinstance(value, dict):
            for sub, sub_value in value.items():
                config = _apply_one(config, f"{path}.{sub}", sub_value, source)
        else:
            config = _apply_one(config, path, value, source)
    return config


def _apply_one(config: Any, path: str, value: Any, source: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GainError(f"{source}: gain {path} = {value!r} must be a number")
    try:
        return with_value(config, path, float(value))
    except GainError as exc:
        raise GainError(f"{source}: {exc}") from None


def to_toml(controller: str, config: Any) -> str:
    """The ``[gains.NAME]`` table for the changed numbers of ``config``."""
    base = tunable(default_config(controller))
    lines = [f"[gains.{controller}]"]
    for path, value in tunable(config).items():
        if base.get(path) != value:
            lines.append(f"{_quote(path)} = {value!r}")
    return "\n".join(lines) + "\n"


def _quote(path: str) -> str:
    return f'"{path}"' if "." in path else path

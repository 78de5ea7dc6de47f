"""Formation controllers: the public face of :mod:`emir_console.controllers`.

Pure: no I/O, no threads, no clock reads. The control loop calls
``controller.step(FollowerInputs(...))`` once per follower per tick; the
guard (:mod:`emir_console.controllers.guard`) then vetoes what the raw
rangers say is unsafe, and the governor
(:mod:`emir_console.controllers.governor`) shapes the leader's command to
what the followers can hold. Everything is re-exported here, so
``from emir_console.formation import ...`` is the public API.

Sign conventions (shared docs, emir-robot.md): ``move(v, r)`` mixes left =
v − r, right = v + r, so positive r turns the robot left (counter-clockwise).
A bearing/relative heading is positive when the leader is turned
counter-clockwise relative to the follower.
"""

from __future__ import annotations

from emir_console.controllers.default import DefaultConfig, DefaultController
from emir_console.controllers.thesis import ThesisConfig, ThesisController
from emir_console.controllers.types import (
    REFERENCE_GAP_CM,
    Controller,
    ControlState,
    ControlTerms,
    FollowerCommand,
    FollowerInputs,
    FormationMode,
    PidGains,
    PidTerms,
    SensorPairs,
    clamp,
    stopped,
)

CONTROLLERS = ("thesis", "default")


def make_controller(name: str, config: ThesisConfig | DefaultConfig | None = None) -> Controller:
    """A fresh controller by name ("thesis" or "default")."""
    if name == "thesis":
        if config is not None and not isinstance(config, ThesisConfig):
            raise ValueError("the thesis controller takes a ThesisConfig")
        return ThesisController(config)
    if name == "default":
        if config is not None and not isinstance(config, DefaultConfig):
            raise ValueError("the default controller takes a DefaultConfig")
        return DefaultController(config)
    raise ValueError(f"unknown controller {name!r}; choose one of: {', '.join(CONTROLLERS)}")


__all__ = [
    "CONTROLLERS",
    "REFERENCE_GAP_CM",
    "ControlState",
    "ControlTerms",
    "Controller",
    "DefaultConfig",
    "DefaultController",
    "FollowerCommand",
    "FollowerInputs",
    "FormationMode",
    "PidGains",
    "PidTerms",
    "SensorPairs",
    "ThesisConfig",
    "ThesisController",
    "clamp",
    "make_controller",
    "stopped",
]

"""Operator intents: what the UI (or a script) asks of the control loop.

The UI never writes bytes to a robot; it posts one of these and the loop
applies it at its next step (design.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from emir_console.formation import FormationMode


@dataclass(frozen=True)
class SetFormation:
    """Operator: formation off, behind or beside (also re-arms a broken formation)."""

    mode: FormationMode


@dataclass(frozen=True)
class SetController:
    """Operator: use the named controller (``thesis`` or ``default``) from now on."""

    name: str


@dataclass(frozen=True)
class SetControllerConfig:
    """Operator: new gains for a controller (its state restarts)."""

    name: str
    config: object


@dataclass(frozen=True)
class SetTurnLimit:
    turn_limit_pct: float


@dataclass(frozen=True)
class Beep:
    """Every robot beeps for ``duration_ds`` tenths of a second."""

    duration_ds: int = 3


@dataclass(frozen=True)
class StopAll:
    """Everything stops at once; formation off; the stick must return to neutral."""

    reason: str = "stop pressed"


@dataclass(frozen=True)
class TurnOff:
    """Every robot is stopped and switched off."""


Intent = (
    SetFormation | SetController | SetControllerConfig | SetTurnLimit | Beep | StopAll | TurnOff
)

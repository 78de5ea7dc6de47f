"""Immutable snapshots the control loop publishes each step, for the UI and the recorder."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from emir_console.formation import ControlTerms, FormationMode
from emir_console.link_types import LinkStats
from emir_console.metrics import MeasuredView
from emir_console.protocol import Telemetry

BATTERY_WARNING_V = 11.0
"""Below this a robot's battery is low: the loop warns, its panel turns yellow."""
BATTERY_CRITICAL_V = 10.7
"""Below this it is critical: the loop warns again, its panel turns red."""
BATTERY_CUTOUT_V = 10.5
"""The robot cuts out here."""
STALE_AFTER_S = 0.5
"""Status older than this is stale: the loop stops a follower on it, panels grey it."""


def battery_band(battery_v: float) -> str:
    """``ok``, ``warning`` or ``critical`` for a battery voltage."""
    if battery_v < BATTERY_CRITICAL_V:
        return "critical"
    if battery_v < BATTERY_WARNING_V:
        return "warning"
    return "ok"


@dataclass(frozen=True, slots=True)
class JoystickReading:
    """One joystick sample: X (turn, + = left) and Y (speed, + = forward), −100…100."""

    x: int
    y: int
    source: str


@dataclass(frozen=True)
class Event:
    """Something the operator should read: a failsafe, a warning, a change."""

    t_s: float
    level: str
    """info, warning or error."""
    message: str
    seq: int = 0
    """Counts up over the run, so a reader can tell new events from seen ones."""

    @property
    def guard_robot(self) -> str | None:
        """The robot a guard event is about (see :func:`guard_event_message`), else None."""
        if not self.message.startswith(GUARD_EVENT_PREFIX):
            return None
        return self.message[len(GUARD_EVENT_PREFIX) :].split(":", 1)[0]


GUARD_EVENT_PREFIX = "guard on "


def guard_event_message(robot: str, actions: Sequence[str]) -> str:
    """The event the loop raises when the guard starts acting on ``robot``. Its form is
    part of the log and the bus (docs/log-format.md, `event`): readers tell guard
    events, and their robot, by it."""
    return f"{GUARD_EVENT_PREFIX}{robot}: {'; '.join(actions)}"


@dataclass(frozen=True)
class RobotView:
    """One robot as the loop saw it at one step."""

    name: str
    role: str
    """``leader`` or ``follower k``."""
    link: LinkStats
    telemetry: Telemetry | None
    telemetry_age_s: float | None
    command: tuple[int, int] | None
    """The (speed, rotation) sent this step; None means ``stop`` was sent."""
    sent: bool
    """False if the link was down and nothing could be sent."""
    terms: ControlTerms | None = None
    battery: str = "ok"
    """ok, warning (< 11.0 V) or critical (< 10.7 V)."""
    requested: tuple[int, int] | None = None
    """What the controller (or, for the leader, the governor) asked before the guard."""
    guard: tuple[str, ...] = ()
    """What the guard changed this step (empty: nothing)."""
    shaped: str | None = None
    """A chain's follower that leads the next: what shaping its command for that one
    changed this step (e.g. "turn held to +5 % for r3"), or None."""
    calibrated: bool = False
    """Its readings here are corrected by its ranger calibration (the panel says so)."""
    measured: MeasuredView | None = None
    """A follower's measured figures (filtered gap and plate angle, time in formation)
    while the formation is on; None for the leader and with the formation off."""

    @property
    def measured_gap_cm(self) -> float | None:
        """The rangers' filtered gap this step (None: no valid sample), as plotted."""
        sample = None if self.measured is None else self.measured.latest
        return None if sample is None or not sample.valid else sample.gap_cm

    @property
    def relative_heading_deg(self) -> float | None:
        """The controller's relative heading this step (None: not tracking), as plotted."""
        return None if self.terms is None else self.terms.relative_heading_deg


@dataclass(frozen=True)
class LoopSnapshot:
    """Everything the UI and the recorder need, immutable."""

    t_s: float
    seq: int
    formation: FormationMode
    controller: str
    broken: str | None
    """Why the formation is broken (everything stopped until the operator acts), or None."""
    holding: str | None
    """Why the formation is waiting (everything stopped until the reason clears), or None."""
    armed: bool
    """False until the stick has returned to neutral after a stop."""
    joystick: JoystickReading | None
    leader_command: tuple[int, int]
    robots: tuple[RobotView, ...]
    rate_hz: float
    period_s: float | None
    """Measured mean period over the last steps."""
    jitter_s: float | None
    """Standard deviation of the measured period."""
    turn_limit_pct: float
    leader_request: tuple[int, int] = (0, 0)
    """The operator's command as mapped, before the governor (leader_command is after)."""
    governor: tuple[str, ...] = ()
    """What the governor changed this step, as sentences (empty: nothing)."""
    events: tuple[Event, ...] = ()
    error: str | None = None

    @property
    def leader(self) -> RobotView:
        return self.robots[0]

"""The formation controllers' shared vocabulary: modes, sensor pairs, inputs, terms.

Pure data and two helpers; :mod:`emir_console.formation` re-exports all of it.

Sign conventions (shared docs, emir-robot.md): ``move(v, r)`` mixes left =
v − r, right = v + r, so positive r turns the robot left (counter-clockwise).
A bearing/relative heading is positive when the leader is turned
counter-clockwise relative to the follower.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal, Protocol

from emir_console.protocol import Telemetry

REFERENCE_GAP_CM = 17.0
"""The formation's gap: the follower keeps 17 cm behind, or beside, the leader."""
ROBOT_LENGTH_CM = 30.0
ROBOT_WIDTH_CM = 25.0
"""An eMIR's body (its rear plate spans the full width)."""
RANGER_SPACING_CM = 14.0
"""Between the two rays of a formation pair (L in the thesis)."""
WHEEL_SPEED_MPS_AT_100 = 0.30
"""Wheel speed at a 100 % speed command (emir-robot.md's decision)."""
TRACK_M = 0.22
"""Between the wheels."""


def spin_rate_per_pct(wheel_speed_mps_at_100: float, track_m: float) -> float:
    """rad/s per % of rotation command: both wheels at ±r % turn at 2 v / track."""
    return 2 * wheel_speed_mps_at_100 / track_m / 100.0


class FormationMode(enum.StrEnum):
    """How followers sit relative to their predecessor."""

    OFF = "off"
    BEHIND = "behind"
    BESIDE = "beside"


class ControlState(enum.StrEnum):
    """What a controller is doing this step, for display and logs."""

    TRACKING = "tracking"
    CORRECTING = "correcting"
    LEADER_LOST = "leader lost"
    MOVING = "moving to place"
    """A planned move to the new formation's place after a switch (the leader held)."""
    STOPPED = "stopped"


@dataclass(frozen=True)
class SensorPairs:
    """Which rangers (indices into ``Telemetry.distances_cm``) each formation uses.

    ``behind``: (bb front-left, cc front-right); ``beside``: (dd right-front,
    ee right-rear). ``spacing_cm`` is L, the distance between the two rays.
    """

    behind: tuple[int, int] = (1, 2)
    beside: tuple[int, int] = (3, 4)
    spacing_cm: float = RANGER_SPACING_CM

    def pair(self, mode: FormationMode) -> tuple[int, int]:
        """The (s1, s2) indices for ``mode``."""
        if mode is FormationMode.BEHIND:
            return self.behind
        if mode is FormationMode.BESIDE:
            return self.beside
        raise ValueError(f"formation mode {mode!s} has no sensor pair; use behind or beside")

    @staticmethod
    def names(mode: FormationMode) -> tuple[str, str]:
        """Human names of s1 and s2 in ``mode``."""
        return ("left", "right") if mode is FormationMode.BEHIND else ("front", "rear")


@dataclass(frozen=True)
class PidGains:
    """Gains of one PID channel and the clamp on its output."""

    kp: float
    ki: float
    kd: float
    out_limit: float


@dataclass(frozen=True)
class PidTerms:
    """One channel's error and its P, I, D parts and output, as computed this step."""

    error: float = 0.0
    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    output: float = 0.0


@dataclass(frozen=True)
class ControlTerms:
    """Everything a step computed, for the UI and the log.

    ``distance`` is the speed channel and ``angle`` the rotation channel;
    for the default controller ``output`` also holds the feed-forward part
    (``output − p − i − d``).
    """

    gap_cm: float | None
    relative_heading_deg: float | None
    """The leader's heading relative to the follower's, + = turned counter-clockwise:
    the default controller's estimate; the thesis controller's raw plate angle
    (its alpha). On a curve it is large by design: it is not an error."""
    distance: PidTerms
    angle: PidTerms
    state: ControlState
    reason: str


@dataclass(frozen=True)
class FollowerInputs:
    """What the loop knows about one follower and its predecessor at one step."""

    now_s: float
    dt_s: float
    mode: FormationMode
    telemetry: Telemetry | None
    telemetry_age_s: float
    telemetry_fresh: bool
    leader_command: tuple[int, int]
    """(speed_pct, rotation_pct) sent to the predecessor this step."""
    leader_telemetry: Telemetry | None
    joystick_y: int
    leader_telemetry_age_s: float | None = None
    """Age of ``leader_telemetry`` (None: unknown, or none yet)."""
    head_command: tuple[int, int] | None = None
    """(speed_pct, rotation_pct) sent to the chain's leader this step; None: the
    predecessor is the chain's leader (``leader_command``)."""
    rangers_calibrated: bool = False
    """The follower's readings arrive corrected by its ranger calibration
    (``emir-console calibrate``): its pair's differential bias is small."""
    leader_turn_added_pct: int = 0
    """The part of ``leader_command``'s turn the governor added at this follower's
    request (``FollowerCommand.leader_turn_add_pct``), as sent: not the operator's."""
    successors: int = 0
    """How many followers ride behind this one (0: the chain's last)."""

    @property
    def follows_a_follower(self) -> bool:
        """The predecessor is itself a follower (a chain of three or more)."""
        return self.head_command is not None


@dataclass(frozen=True)
class FollowerCommand:
    """The move to send to a follower, and why."""

    speed_pct: int
    rotation_pct: int
    terms: ControlTerms
    leader_speed_scale: float = 1.0
    """0..1: the loop should scale the leader's command (speed and turn) by this."""
    leader_turn_scale: float = 1.0
    """0..1: the loop should scale the leader's turn (only) by this, e.g. to keep a
    reversing pair on an arc the follower can hold."""
    leader_turn_add_pct: float = 0.0
    """A turn (%) the loop should add to the leader's while the pair backs up behind:
    the leader's turn moves the follower sideways in the leader's frame at once, which
    the follower's own steering cannot do backing up without losing the plate."""
    notice: str | None = None
    """Something the operator must act on, said once (the loop raises it as an event
    with the follower's name, at ``notice_level``): e.g. after a switch of formation,
    where to place the follower."""
    notice_level: Literal["warning", "info"] = "warning"
    """"warning", or "info" for news that takes a warning back (the follower found its
    leader after all)."""
    moving_to_place: bool = False
    """A planned move to the formation's place with the leader held (after a switch):
    not following on prediction, so the guard's blind timers, which bound that, keep
    watching the pair but do not veto it; its stop, slow and turn rules do."""


class Controller(Protocol):
    """A formation controller for one follower."""

    name: str

    def step(self, inputs: FollowerInputs) -> FollowerCommand: ...

    def reset(self) -> None: ...

    def switch_formation(self) -> None:
        """The operator switched straight from one formation to the other, the robots
        stepped all along: forget the formation's state; keep what still holds (where
        the robots are) if the controller has any."""
        ...


def clamp(value: float, limit: float) -> float:
    """``value`` limited to ±``limit``."""
    return max(-limit, min(limit, value))


def stopped(
    reason: str, state: ControlState = ControlState.STOPPED, leader_speed_scale: float = 1.0
) -> FollowerCommand:
    """A zero command with empty terms."""
    terms = ControlTerms(None, None, PidTerms(), PidTerms(), state, reason)
    return FollowerCommand(0, 0, terms, leader_speed_scale)

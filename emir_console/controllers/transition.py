"""Driving a follower from one formation's place to the other's (behind ↔ beside).

Pure: no I/O, no clock. A switch of formation leaves the follower where the old
formation held it: behind, no turn on the spot shows its right-side pair the
leader's left flank; beside, none shows its front pair the rear plate. It has to
move. With the leader held still, the plan is an L of two straight legs, each
begun with a turn on the spot, and a last turn to the leader's heading:

* to beside, first sideways at the distance it stood behind (the leader's rear
  plate stays ahead of its corners), then forward along the line it will hold
  beside, where its right-side pair meets the flank;
* to behind, first straight back along the line it held beside, then sideways at
  the distance it will hold behind, where its front pair meets the plate.

Every leg keeps the follower's body clear of the leader's by ``clearance_cm``
(checked on the plan, corner swing included), and the legs run in the leader's
frame on both robots' odometry: the leader held, that is the follower's own
track. The plan ends when the follower faces the leader's heading at the goal;
the rangers then take over (the controller locks on only on a pair that reads
the leader where the tracks carry it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from emir_console.controllers.odometry import State, inverse


def _wrap(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


@dataclass(frozen=True)
class MoveConfig:
    """Speeds (%), tolerances and the body clearance of a move between formations."""

    speed_pct: int = 30
    """Straight legs, well above the wheels' stiction (3–10 % PWM on real eMIRs)."""
    slow_speed_pct: int = 12
    """The last ``slow_within_cm`` of a leg: the wheels' lag (0.15–0.4 s) overshoots less."""
    slow_within_cm: float = 10.0
    turn_pct: int = 15
    """Turns on the spot (as the search turns, ≈ 23 °/s)."""
    slow_turn_pct: int = 7
    slow_turn_within_deg: float = 20.0
    heading_tolerance_deg: float = 3.0
    position_tolerance_cm: float = 1.0
    steer_pct_per_rad: float = 40.0
    """On a leg, the turn that holds the line to the waypoint (%, per rad of bearing)."""
    clearance_cm: float = 4.0
    """The least gap between the two bodies anywhere along the plan."""
    behind_room_cm: float = 8.0
    """To behind, the move ends this much farther back than the formation's gap: its
    last turn on the spot swings the front corner toward the plate, and at 17 cm it
    passes 11.5 cm from it, inside the guard's corner veto. The rangers then see the
    plate at about 25 cm, and following closes the gap."""
    beside_room_cm: float = 8.0
    """To beside, the forward leg runs this much wider than the formation's side gap:
    on varied plants the two legs' dead reckoning ended up to 13 cm off (an unseen
    tyre mismatch curves a leg by 6°), and at 17 cm that error drove the follower's
    nose into the leader's flank. The pair then reads the flank at about 25 cm, and
    following closes the gap."""
    timeout_s: float = 45.0
    """A move that has not ended by then (the guard held it, the wheels slip) gives up."""


@dataclass(frozen=True)
class Leg:
    """Drive to ``(x_cm, y_cm)`` in the leader's frame, forward or (``reverse``) backing."""

    x_cm: float
    y_cm: float
    reverse: bool


def plan_legs(start: State, goal: State, to_beside: bool) -> tuple[Leg, Leg]:
    """The two legs of the L from ``start`` to ``goal`` (follower poses, leader's frame).

    The corner is at the behind pose's distance and the beside pose's line: to
    beside, (start x, goal y); to behind, (goal x, start y). A leg whose point lies
    behind the follower is driven backing up (beside → behind: straight back)."""
    corner = (start[0], goal[1]) if to_beside else (goal[0], start[1])
    legs = []
    at = start
    for point in (corner, goal[:2]):
        bearing = math.atan2(point[1] - at[1], point[0] - at[0])
        reverse = abs(_wrap(bearing - at[2])) > math.radians(100.0)
        legs.append(Leg(point[0], point[1], reverse))
        heading = _wrap(bearing + math.pi) if reverse else bearing
        at = (point[0], point[1], heading)
    return legs[0], legs[1]


def _box_distance(x: float, y: float, half_l: float, half_w: float) -> float:
    """Distance from (x, y) to an axis-aligned box centred on the origin (0 inside)."""
    dx, dy = max(abs(x) - half_l, 0.0), max(abs(y) - half_w, 0.0)
    return math.hypot(dx, dy)


def plan_clear(
    start: State, legs: tuple[Leg, ...], length_cm: float, width_cm: float, clearance_cm: float
) -> bool:
    """Whether the follower's body, swept along ``legs`` from ``start`` (turns on the
    spot included), stays ``clearance_cm`` clear of the leader's (both ``length_cm`` ×
    ``width_cm``; the leader at the origin of its frame).

    Conservative: the follower is taken as the disc that holds it (its half-diagonal)
    at every point of each leg, sampled every centimetre."""
    radius = math.hypot(length_cm, width_cm) / 2
    need = radius + clearance_cm
    half_l, half_w = length_cm / 2, width_cm / 2
    x, y = start[0], start[1]
    for leg in legs:
        span = math.hypot(leg.x_cm - x, leg.y_cm - y)
        n = max(int(span), 1)
        for i in range(n + 1):
            px = x + (leg.x_cm - x) * i / n
            py = y + (leg.y_cm - y) * i / n
            if _box_distance(px, py, half_l, half_w) < need:
                return False
        x, y = leg.x_cm, leg.y_cm
    return True


@dataclass
class Move:
    """A planned move between formations, stepped with the follower's pose in the
    leader's frame; :meth:`step` gives (speed %, rotation %, what it is doing) or None
    once the follower faces the leader's heading at the goal."""

    legs: tuple[Leg, Leg]
    goal: State
    started_s: float
    config: MoveConfig
    _leg: int = 0
    _turning: bool = True
    """At the start of each leg, turn on the spot to face along it."""

    @property
    def stage(self) -> str:
        """Where the move is, for the operator ("leg 1 of 2", …)."""
        if self._leg >= len(self.legs):
            return "turning to the leader's heading"
        return f"leg {self._leg + 1} of {len(self.legs)}"

    @property
    def turning(self) -> bool:
        """Turning on the spot: at a leg's start, or to the leader's heading at the end."""
        return self._turning or self._leg >= len(self.legs)

    @property
    def on_first_leg(self) -> bool:
        """Turning to face along the first leg, or driving it."""
        return self._leg == 0

    @property
    def on_last_leg(self) -> bool:
        """Driving the last leg, or turning to the leader's heading at its end."""
        return self._leg >= len(self.legs) - 1

    def timed_out(self, now_s: float) -> bool:
        return now_s - self.started_s > self.config.timeout_s

    def step(self, pose: State) -> tuple[int, int, str] | None:
        cfg = self.config
        x, y, heading = pose
        if self._leg >= len(self.legs):
            error = _wrap(self.goal[2] - heading)
            if abs(error) <= math.radians(cfg.heading_tolerance_deg):
                return None
            return 0, self._turn(error), "turning to the leader's heading"
        leg = self.legs[self._leg]
        dx, dy = leg.x_cm - x, leg.y_cm - y
        c, s = math.cos(heading), math.sin(heading)
        along, across = c * dx + s * dy, -s * dx + c * dy
        if leg.reverse:
            along, across = -along, -across
        # There (within the tolerance), or, once under way along the leg, just past it.
        reached = math.hypot(dx, dy) <= cfg.position_tolerance_cm
        if reached or (not self._turning and along <= cfg.position_tolerance_cm):
            self._leg += 1
            self._turning = True
            return self.step(pose)
        bearing = math.atan2(across, along)  # + : the line lies to the left
        if self._turning and abs(bearing) > math.radians(cfg.heading_tolerance_deg):
            return 0, self._turn(bearing), f"{self.stage}: turning to face along it"
        self._turning = False
        speed = cfg.speed_pct if along > cfg.slow_within_cm else cfg.slow_speed_pct
        rotation = round(max(-cfg.turn_pct, min(cfg.turn_pct, cfg.steer_pct_per_rad * bearing)))
        direction = "backing up" if leg.reverse else "driving"
        doing = f"{self.stage}: {direction} {along:.0f} cm"
        return (-speed if leg.reverse else speed), rotation, doing

    def _turn(self, error_rad: float) -> int:
        cfg = self.config
        far = abs(error_rad) > math.radians(cfg.slow_turn_within_deg)
        pct = cfg.turn_pct if far else cfg.slow_turn_pct
        return pct if error_rad > 0 else -pct


def plan_move(
    start: State,
    reference: State,
    to_beside: bool,
    length_cm: float,
    width_cm: float,
    now_s: float,
    config: MoveConfig | None = None,
) -> Move | None:
    """A move from ``start`` (the follower in the leader's frame) to the place where the
    new formation sees the leader at ``reference`` (the geometry's reference pose, in
    the follower's frame); None if its legs would not keep the bodies clear (the
    follower is not where one formation or the other put it)."""
    cfg = config or MoveConfig()
    goal = inverse(reference)  # the follower in the leader's frame, in formation
    c, s = math.cos(goal[2]), math.sin(goal[2])
    if to_beside:  # farther out to the leader's left (the follower's own left)
        goal = (goal[0] - s * cfg.beside_room_cm, goal[1] + c * cfg.beside_room_cm, goal[2])
    else:  # farther back
        goal = (goal[0] - c * cfg.behind_room_cm, goal[1] - s * cfg.behind_room_cm, goal[2])
    legs = plan_legs(start, goal, to_beside)
    if not plan_clear(start, legs, length_cm, width_cm, cfg.clearance_cm):
        return None
    return Move(legs, goal, now_s, cfg)

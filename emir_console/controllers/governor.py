"""The formation governor: the leader's command shaped to what the followers can hold.

Pure: no I/O, no clock. The envelope is derived from the configured geometry
(shared docs, formation-envelope.md), not tuned by hand:

* **Behind**, a follower holds a steady turn only while both of its forward
  rays stay on the leader's rear plate, clear of its edges and of the
  Sharp's fold-back: that sets a smallest turning radius
  (:func:`behind_min_radius_cm`, about 1.7 m by default), i.e. a curvature
  limit ``|ω| ≤ |v| / R_min``. Standing still that allows no spin at all, so
  a spin behind is refused with a message.
* **Beside**, each follower rides a concentric circle ``k · (width + gap)``
  to the left: turning toward it the follower must not stop or reverse,
  turning away it must not exceed its top speed
  (:func:`beside_rotation_bounds`). A spin is refused.
* The leader's speed is capped below the followers' top speed (they need
  headroom to catch up), its speed and turn rise at bounded rates (a
  follower answers through a lag of a few hundred ms), and it is scaled
  down when a follower lags or the guard holds one back.

Decreases always pass at once: the governor never delays a stop. With the
formation off nothing is shaped.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from emir_console.controllers.estimation import PairGeometry, behind_geometry, ray_hit
from emir_console.controllers.types import (
    RANGER_SPACING_CM,
    REFERENCE_GAP_CM,
    ROBOT_LENGTH_CM,
    ROBOT_WIDTH_CM,
    TRACK_M,
    WHEEL_SPEED_MPS_AT_100,
    FormationMode,
    spin_rate_per_pct,
)


@dataclass(frozen=True)
class GovernorConfig:
    """The geometry and limits the envelope is derived from (units in the names)."""

    reference_gap_cm: float = REFERENCE_GAP_CM
    robot_length_cm: float = ROBOT_LENGTH_CM
    robot_width_cm: float = ROBOT_WIDTH_CM
    """The leader's rear plate spans its full width."""
    spacing_cm: float = RANGER_SPACING_CM
    """Between the two rays of a formation pair."""
    wheel_speed_mps_at_100: float = WHEEL_SPEED_MPS_AT_100
    track_m: float = TRACK_M
    behind_min_ray_cm: float = 15.0
    """Behind, in a steady turn the nearer ray must read at least this: two centimetres
    clear of the guard's slow zone (below 13 cm; fold-back latched at 12). At 13 the
    inner ray of a follower on the tightest allowed curve read 12 cm, the guard
    stopped it and it fell behind (robustness sweep: 853 guard steps, against 413).
    At 14 (R ≥ 1.14 m) a leader whose wheels curve it unseen (a ±4 % tyre mismatch is
    ±0.8 % of turn at 40 %) tightened its circle past that, the near ray read 12–14 cm
    at 25–30° of plate, and the guard's fold-back stops set a cycle: four behind runs
    over 3 cm RMS in the world sweep, three of them circles (worst 3.08), calibrated
    worst 2.62. At 15 (R ≥ 1.67 m; with the estimate's edge push): none over 3 cm,
    worst 2.96 and 1.88 (benchmarks/formation_notes.md, session 18)."""
    behind_edge_margin_cm: float = 2.0
    """…and both rays must hit the plate this far inside its edges."""
    leader_speed_max_pct: float = 80.0
    """The followers' headroom: a robot ±10 % off nominal still catches up."""
    beside_follower_max_pct: float = 75.0
    """Beside, the outermost follower's speed on a turn away from it stays below this…"""
    beside_follower_extra_pct: float = 10.0
    """…and no more than this above the leader's: its plant may be 10 % slower than the
    leader's, and it needs speed to spare for correcting the gap and the slip."""
    beside_follower_min_share: float = 0.5
    """Beside, the innermost follower keeps at least this share of the leader's speed."""
    link_turn_allowance_pct: float = 5.0
    """Behind, in a chain, a follower with a successor is that successor's leader: its
    turn is held to the envelope too, but never below this (it must still square up to
    its own predecessor standing still). Unshaped, a chain's followers spun at 30 % to
    find their predecessors and the followers behind them lost the swinging plate (a
    chain of 10 behind: worst follower 5.0 cm, loss events; shaped: 1.2 cm, none)."""
    speed_rise_pct_per_s: float = 60.0
    """Speed magnitude may grow this fast (it may always fall at once)."""
    turn_rise_pct_per_s: float = 20.0
    """Rotation magnitude may grow this fast."""

    @property
    def cm_s_per_pct(self) -> float:
        return self.wheel_speed_mps_at_100

    @property
    def rad_s_per_pct(self) -> float:
        return spin_rate_per_pct(self.wheel_speed_mps_at_100, self.track_m)


@dataclass(frozen=True)
class FollowerState:
    """What one follower asked of its leader at the last step."""

    name: str
    speed_scale: float = 1.0
    """0…1: slow the leader (speed and turn together)."""
    turn_scale: float = 1.0
    """0…1: ease the leader's turn only (the first follower, reversing)."""
    held_by_guard: str | None = None
    """The guard held this follower back for a formation reason (why), or None."""
    turn_add_pct: float = 0.0
    """A turn to add to the leader's while it backs up behind (the first follower:
    re-centring itself on the plate)."""


@dataclass(frozen=True)
class GovernorResult:
    """The shaped command, and what was changed (kind, sentence) — empty: nothing."""

    speed_pct: int
    rotation_pct: int
    notes: tuple[tuple[str, str], ...] = ()
    turn_added_pct: int = 0
    """The part of ``rotation_pct`` added to re-centre the first follower."""

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(kind for kind, _ in self.notes)

    @property
    def message(self) -> str:
        """One line for the drive line: every change, most important first."""
        return "; ".join(text for _, text in self.notes)


# ------------------------------------------------------------------ envelope


def _steady_pair(
    radius_cm: float, offset_cm: float, lag_rad: float, geo: PairGeometry
) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """Both rays' (range, along) for a follower on a concentric circle, lagging by a chord.

    Leader axle on a circle of ``radius_cm`` turning left; the follower's axle
    on radius ``radius_cm + offset_cm``, ``lag_rad`` behind along the circle.
    """
    rf = radius_cm + offset_cm
    # Follower at angle 0, the leader lag_rad further counter-clockwise; centre at origin.
    fx, fy, fh = rf, 0.0, math.pi / 2
    lx, ly = radius_cm * math.cos(lag_rad), radius_cm * math.sin(lag_rad)
    dx, dy = lx - fx, ly - fy
    c, s = math.cos(fh), math.sin(fh)
    rel = (c * dx + s * dy, -s * dx + c * dy, lag_rad)
    hits = [ray_hit(ray, geo.surface, rel) for ray in geo.rays]
    return hits[0], hits[1]


def _steady_pose_ok(radius_cm: float, cfg: GovernorConfig) -> bool:
    """Is there a steady behind pose on a turn of this radius within the margins?"""
    half = cfg.robot_width_cm / 2 - cfg.behind_edge_margin_cm
    target = cfg.reference_gap_cm
    geo = behind_geometry(
        cfg.robot_length_cm, cfg.robot_width_cm, cfg.spacing_cm, cfg.reference_gap_cm
    )
    for offset in range(-30, 31):  # the follower's circle, cm outside the leader's
        # Bracket the lag by the chord between the axles: bodies touching … far apart.
        lo = 2 * math.asin(min(1.0, (cfg.robot_length_cm + 2) / (2 * radius_cm)))
        hi = 2 * math.asin(min(1.0, (cfg.robot_length_cm + 3 * target) / (2 * radius_cm)))

        def mean_range(lag: float, offset: float = offset) -> float | None:
            a, b = _steady_pair(radius_cm, offset, lag, geo)
            if a is None or b is None:
                return None
            return (a[0] + b[0]) / 2

        bracket = _bracket(mean_range, lo, hi, target)
        if bracket is None:
            continue
        lo, hi = bracket
        for _ in range(20):
            mid = (lo + hi) / 2
            m = mean_range(mid)
            if m is None:
                break
            lo, hi = (mid, hi) if m < target else (lo, mid)
        a, b = _steady_pair(radius_cm, offset, (lo + hi) / 2, geo)
        if a is None or b is None:
            continue
        if min(a[0], b[0]) >= cfg.behind_min_ray_cm and max(abs(a[1]), abs(b[1])) <= half:
            return True
    return False


def _bracket(f, lo: float, hi: float, target: float, steps: int = 30):
    """Two neighbouring samples of ``f`` on [lo, hi] with ``target`` between them."""
    prev = None
    for k in range(steps + 1):
        x = lo + (hi - lo) * k / steps
        y = f(x)
        if y is not None and prev is not None and prev[1] < target <= y:
            return prev[0], x
        prev = None if y is None else (x, y)
    return None


@functools.lru_cache(maxsize=16)
def behind_min_radius_cm(cfg: GovernorConfig) -> float:
    """The smallest steady turning radius (leader axle) a follower behind can hold, cm."""
    lo, hi = 20.0, 1000.0
    if not _steady_pose_ok(hi, cfg):
        return math.inf
    while hi - lo > 0.5:  # cm
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _steady_pose_ok(mid, cfg) else (mid, hi)
    return hi


def behind_max_rotation_pct(speed_pct: float, cfg: GovernorConfig) -> float:
    """|r| allowed behind at leader speed ``speed_pct`` (0 standing still)."""
    radius = behind_min_radius_cm(cfg)
    return abs(speed_pct) * cfg.cm_s_per_pct / (radius * cfg.rad_s_per_pct)


def link_rotation_pct(
    command: tuple[int, int], mode: FormationMode, cfg: GovernorConfig
) -> tuple[int, str | None]:
    """A chain's follower with a successor: its rotation, shaped for that successor.

    Behind, held to the curvature the successor can follow at its speed (as the
    leader's is), with ``link_turn_allowance_pct`` left for squaring up. Beside, not
    shaped: a flank follower corrects its heading by turning, and the bounds that keep
    the leader's turn followable forbid any turn standing still (measured: far worse).
    Returns (rotation, what was changed or None).
    """
    speed, rotation = command
    if mode is not FormationMode.BEHIND:
        return rotation, None
    limit = max(cfg.link_turn_allowance_pct, behind_max_rotation_pct(speed, cfg))
    if abs(rotation) <= limit:
        return rotation, None
    shaped = _toward_zero(math.copysign(limit, rotation))
    return shaped, f"turn held to {shaped:+d} %"


def beside_rotation_bounds(
    speed_pct: float, followers: int, cfg: GovernorConfig
) -> tuple[float, float]:
    """(lowest, highest) r allowed beside with ``followers`` robots to the leader's left.

    Follower k rides ``k·(width + gap)`` to the left, at speed v − ω·k·d: it must
    keep the leader's direction and ``beside_follower_min_share`` of its speed,
    and stay under ``beside_follower_max_pct``.
    """
    if followers <= 0 or speed_pct == 0:
        return (0.0, 0.0)
    d_cm = followers * (cfg.robot_width_cm + cfg.reference_gap_cm)
    v = speed_pct * cfg.cm_s_per_pct
    vmax_pct = min(cfg.beside_follower_max_pct, abs(speed_pct) + cfg.beside_follower_extra_pct)
    vmax = vmax_pct * cfg.cm_s_per_pct
    slowest = cfg.beside_follower_min_share * abs(v)
    if v > 0:  # follower speed v − ω·d within [slowest, vmax]
        w_lo, w_hi = (v - vmax) / d_cm, (v - slowest) / d_cm
    else:  # within [−vmax, −slowest]
        w_lo, w_hi = (v + slowest) / d_cm, (v + vmax) / d_cm
    w_lo, w_hi = min(w_lo, 0.0), max(w_hi, 0.0)
    return (w_lo / cfg.rad_s_per_pct, w_hi / cfg.rad_s_per_pct)


# ------------------------------------------------------------------ governor


def _toward_zero(value: float) -> int:
    return math.trunc(value)


class Governor:
    """Shapes the leader's command each step; remembers only what it last sent."""

    def __init__(self, config: GovernorConfig | None = None) -> None:
        self.config = config or GovernorConfig()
        # The envelope is solved once here (a fraction of a second), not on the control
        # loop's first turn, where it would stall a step.
        self.behind_min_radius_cm = behind_min_radius_cm(self.config)
        self.reset()

    def reset(self) -> None:
        """Forget the last command (the next rise starts from a standstill)."""
        self._last = (0.0, 0.0)

    def step(
        self,
        command: tuple[int, int],
        dt_s: float,
        mode: FormationMode,
        followers: Sequence[FollowerState],
        *,
        envelope: bool = True,
    ) -> GovernorResult:
        """The command to send the leader. ``envelope=False`` keeps only the followers'
        own slow-down requests (to measure a bare controller)."""
        cfg = self.config
        v, r = float(command[0]), float(command[1])
        notes: list[tuple[str, str]] = []
        if mode is FormationMode.OFF:
            self._last = (v, r)
            return GovernorResult(command[0], command[1])
        if envelope:
            if abs(v) > cfg.leader_speed_max_pct:
                v = math.copysign(cfg.leader_speed_max_pct, v)
                notes.append(("speed", f"speed held to {v:+.0f} % (followers' headroom)"))
            if r != 0:
                r = self._turn_envelope(v, r, mode, len(followers), notes)
        # The followers' own requests: a lagging one slows the leader, path kept.
        scale, slow_for = 1.0, None
        for f in followers:
            s = 0.0 if f.held_by_guard else max(0.0, min(1.0, f.speed_scale))
            if s < scale:
                scale, slow_for = s, f
        if slow_for is not None and (v or r):
            v, r = v * scale, r * scale
            why = f" (guard: {slow_for.held_by_guard})" if slow_for.held_by_guard else ""
            # A share of what was asked, not a speed: "held to 99 %" beside "v +29 %"
            # read as a speed (tmux review).
            held = "held" if scale == 0.0 else f"slowed to {scale:.0%} of the asked speed"
            notes.append(("followers", f"leader {held} for {slow_for.name}{why}"))
        if followers and r:
            turn = max(0.0, min(1.0, followers[0].turn_scale))
            if turn < 1.0:
                r *= turn
                notes.append(("turn", f"turn eased to {turn:.0%} for {followers[0].name}"))
        if envelope and dt_s > 0:
            v, r = self._rise_limited(v, r, dt_s, notes)
        out = (_toward_zero(v), _toward_zero(r))
        added = 0
        if followers and mode is FormationMode.BEHIND and out[0] < 0:
            # Whole percent on the whole-percent turn: the follower takes exactly this
            # off what it sees (the operator's arc is what its reversing law holds).
            added = _toward_zero(followers[0].turn_add_pct)
            if added:
                out = (out[0], out[1] + added)
                notes.append(("recentre", f"turn {added:+d} % to re-centre {followers[0].name}"))
        self._last = (float(out[0]), float(out[1]))
        return GovernorResult(out[0], out[1], tuple(notes), added)

    def _turn_envelope(
        self, v: float, r: float, mode: FormationMode, followers: int, notes: list
    ) -> float:
        cfg = self.config
        if mode is FormationMode.BEHIND:
            limit = behind_max_rotation_pct(v, cfg)
            lo, hi = -limit, limit
        else:
            lo, hi = beside_rotation_bounds(v, followers, cfg)
        if lo <= r <= hi:
            return r
        shaped = max(lo, min(hi, r))
        if abs(v) < 1 or _toward_zero(shaped) == 0:
            how = "drive forward to turn" if mode is FormationMode.BEHIND else "drive to turn"
            notes.append(("spin", f"spin refused {mode}: {how}"))
            return 0.0
        radius_m = abs(v) * cfg.cm_s_per_pct / (abs(shaped) * cfg.rad_s_per_pct) / 100
        notes.append(("turn", f"turn held to {_toward_zero(shaped):+d} % (R ≥ {radius_m:.2f} m)"))
        return shaped

    def _rise_limited(self, v: float, r: float, dt_s: float, notes: list) -> tuple[float, float]:
        """Magnitudes may grow at bounded rates; a sign change passes through zero."""
        cfg = self.config
        last_v, last_r = self._last
        ramped = False

        def limit(new: float, old: float, rate: float) -> float:
            nonlocal ramped
            base = old if old * new > 0 else 0.0
            if abs(new) <= abs(base):
                return new
            step = rate * dt_s
            if abs(new) - abs(base) <= step:
                return new
            ramped = True
            return math.copysign(abs(base) + step, new)

        v2 = limit(v, last_v, cfg.speed_rise_pct_per_s)
        r2 = limit(r, last_r, cfg.turn_rise_pct_per_s)
        if ramped:
            notes.append(("ramp", f"ramping to v{v:+.0f} r{r:+.0f} %"))
        return v2, r2

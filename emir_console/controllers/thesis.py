"""The thesis's formation algorithm, step for step (the baseline to reproduce and beat).

Pure: no I/O, no threads, no clock reads. Re-exported by :mod:`emir_console.formation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from emir_console.controllers.types import (
    REFERENCE_GAP_CM,
    ControlState,
    ControlTerms,
    FollowerCommand,
    FollowerInputs,
    PidGains,
    PidTerms,
    SensorPairs,
    clamp,
    stopped,
)
from emir_console.protocol import Mode


@dataclass(frozen=True)
class ThesisConfig:
    """The thesis's constants (emir-robot.md, "The thesis's formation algorithm")."""

    sensors: SensorPairs = field(default_factory=SensorPairs)
    distance: PidGains = PidGains(2.0, 0.1, 0.6, 50.0)  # noqa: RUF009 - frozen
    angle: PidGains = PidGains(2.0, 0.1, 0.6, 50.0)  # noqa: RUF009 - frozen
    reference_cm: int = round(REFERENCE_GAP_CM)
    dead_band_low_cm: int = 15
    """Strictly between low and high the distance counts as the reference."""
    dead_band_high_cm: int = 19
    angle_band_deg: float = 5.0
    """|α| below this counts as 0."""
    lost_cm: int = 65
    """A reading above this means the leader is about to be lost on that side."""
    lost_bearing_deg: float = 50.0
    speed_limit_pct: int = 100
    busy_mode: int = int(Mode.TRANSLATE)
    """Follower work mode in which the thesis sends no angle command (mode 2)."""
    hold_bearing_when_equal: bool = False
    """True reproduces the original defect: α keeps its old value when s1 = s2."""


class _PidMemory:
    """The thesis PID's memory: the error sum and the previous error."""

    def __init__(self) -> None:
        self.integral = 0.0
        self.prev_error = 0.0

    def step(self, error: float, gains: PidGains) -> PidTerms:
        """u = kp·e + ki·I + kd·(e − e_prev), clamped; *then* I += e and e_prev = e.

        Faithful to the thesis: the integral term uses the sum *before* this
        step's error is added.
        """
        p = gains.kp * error
        i = gains.ki * self.integral
        d = gains.kd * (error - self.prev_error)
        output = clamp(p + i + d, gains.out_limit)
        self.integral += error
        self.prev_error = error
        return PidTerms(error, p, i, d, output)

    def hold(self) -> PidTerms:
        """Inside a dead band: u = 0, I = 0, e_prev = 0."""
        self.integral = 0.0
        self.prev_error = 0.0
        return PidTerms()


class ThesisController:
    """The thesis's sequential distance-then-angle algorithm, step for step.

    Choices where the thesis's C code is not reproducible literally:

    * d = (s1 + s2) // 2: readings are unsigned, so floor equals C's truncation.
    * α = asin((s2 − s1) / L) with the ratio clamped to [−1, 1] (the original
      gives NaN when |s2 − s1| > L). When s1 = s2, α = 0 (the original kept the
      previous α; ``hold_bearing_when_equal`` restores that). The 65 cm rule is
      applied s2 first, then s1, so both far gives α = −50°.
    * Both PIDs are updated every step; then one command is chosen.
    * Command values are C-style truncated toward zero: int(Y + u_dist) and
      int(u_angle / 2).
    * In follower work mode 2 the thesis sends nothing; here the previous
      command is repeated (the loop must send something for the watchdog).

    Sign mapping, behind (s1 = bb left, s2 = cc right): a leader turned
    counter-clockwise by ψ puts its plate farther from the right ray, s2 − s1 =
    L·tan ψ, so α ≈ ψ > 0 → u > 0 → r > 0 → the follower turns left, toward
    the leader's heading; and a leader drifted left (the right ray past the
    plate, s2 > 65) gives α = +50° → turn left. The thesis is physically right
    under this project's "positive r turns left" decision. Beside (s1 = dd
    front, s2 = ee rear, the thesis's "ee replaces cc"): a leader whose nose
    points toward the follower gives ee > dd, α > 0 → turn left, aligning
    heading; but the distance branch corrects the *side* gap by driving
    faster or slower, which only moves the follower along the leader's flank
    until a ray leaves it — the thesis's beside mode holds the gap by luck and
    the operator, and is reproduced as is.
    """

    name = "thesis"

    def __init__(self, config: ThesisConfig | None = None) -> None:
        self.config = config or ThesisConfig()
        self.reset()

    def reset(self) -> None:
        """Forget integrators, the previous bearing and the previous command."""
        self._distance = _PidMemory()
        self._angle = _PidMemory()
        self._bearing_deg = 0.0
        self._last_command = (0, 0)

    def switch_formation(self) -> None:
        """The thesis keeps nothing across a switch (it reads one pair or the other)."""
        self.reset()

    def bearing_deg(self, s1_cm: int, s2_cm: int) -> float:
        """α from one pair of readings, including the 65 cm rule."""
        cfg = self.config
        if s1_cm == s2_cm and cfg.hold_bearing_when_equal:
            alpha = self._bearing_deg
        else:
            ratio = max(-1.0, min(1.0, (s2_cm - s1_cm) / cfg.sensors.spacing_cm))
            alpha = math.degrees(math.asin(ratio))
        if s2_cm > cfg.lost_cm:
            alpha = cfg.lost_bearing_deg
        if s1_cm > cfg.lost_cm:
            alpha = -cfg.lost_bearing_deg
        return alpha

    def step(self, inputs: FollowerInputs) -> FollowerCommand:
        cfg = self.config
        tel = inputs.telemetry
        if tel is None:
            return stopped("no status from the follower yet")
        i1, i2 = cfg.sensors.pair(inputs.mode)
        s1, s2 = tel.distances_cm[i1], tel.distances_cm[i2]
        gap = (s1 + s2) // 2
        alpha = self._bearing_deg = self.bearing_deg(s1, s2)

        in_band = cfg.dead_band_low_cm < gap < cfg.dead_band_high_cm
        d_used = cfg.reference_cm if in_band else gap
        if in_band:
            dist = self._distance.hold()
        else:
            dist = self._distance.step(d_used - cfg.reference_cm, cfg.distance)
        if -cfg.angle_band_deg < alpha < cfg.angle_band_deg:
            ang = self._angle.hold()
        else:
            ang = self._angle.step(alpha, cfg.angle)

        both_seen = s1 < cfg.lost_cm and s2 < cfg.lost_cm
        if d_used != cfg.reference_cm and both_seen:
            speed = math.trunc(clamp(inputs.joystick_y + dist.output, cfg.speed_limit_pct))
            command, branch = (speed, 0), f"distance branch: gap {gap} cm"
        elif int(tel.mode) == cfg.busy_mode:
            command, branch = self._last_command, "follower busy (mode 2): command repeated"
        else:
            command, branch = (0, math.trunc(ang.output / 2)), f"angle branch: {alpha:.1f}°"
        self._last_command = command

        n1, n2 = SensorPairs.names(inputs.mode)
        if s2 > cfg.lost_cm or s1 > cfg.lost_cm:
            far = [n for n, s in ((n1, s1), (n2, s2)) if s > cfg.lost_cm]
            where = "both sensors" if len(far) == 2 else f"the {far[0]} sensor"
            state = ControlState.LEADER_LOST
            reason = f"leader beyond {cfg.lost_cm} cm on {where}"
        elif command == (0, 0):
            state, reason = ControlState.TRACKING, "inside the dead bands"
        else:
            state, reason = ControlState.CORRECTING, branch
        terms = ControlTerms(float(gap), alpha, dist, ang, state, reason)
        return FollowerCommand(command[0], command[1], terms)

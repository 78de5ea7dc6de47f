"""Formation controllers: the thesis's baseline and the default that beats it.

Pure: no I/O, no threads, no clock reads. The control loop calls
``controller.step(FollowerInputs(...))`` once per follower per tick and sends
the returned ``move(speed_pct, rotation_pct)``; time arrives as arguments.

Sign conventions (shared docs, emir-robot.md): ``move(v, r)`` mixes left =
v − r, right = v + r, so positive r turns the robot left (counter-clockwise).
A bearing/relative heading is positive when the leader is turned
counter-clockwise relative to the follower.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

from emir_console.estimation import (
    FilterNoise,
    LeaderPoseFilter,
    PairGeometry,
    behind_geometry,
    beside_geometry,
    propagate,
)
from emir_console.protocol import Mode, Telemetry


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
    STOPPED = "stopped"


@dataclass(frozen=True)
class SensorPairs:
    """Which rangers (indices into ``Telemetry.distances_cm``) each formation uses.

    ``behind``: (bb front-left, cc front-right); ``beside``: (dd right-front,
    ee right-rear). ``spacing_cm`` is L, the distance between the two rays.
    """

    behind: tuple[int, int] = (1, 2)
    beside: tuple[int, int] = (3, 4)
    spacing_cm: float = 14.0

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
    bearing_deg: float | None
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


@dataclass(frozen=True)
class FollowerCommand:
    """The move to send to a follower, and why."""

    speed_pct: int
    rotation_pct: int
    terms: ControlTerms
    leader_speed_scale: float = 1.0
    """0..1: the loop should scale the leader's command (speed and turn) by this."""


class Controller(Protocol):
    """A formation controller for one follower."""

    name: str

    def step(self, inputs: FollowerInputs) -> FollowerCommand: ...

    def reset(self) -> None: ...


def clamp(value: float, limit: float) -> float:
    """``value`` limited to ±``limit``."""
    return max(-limit, min(limit, value))


def stopped(
    reason: str, state: ControlState = ControlState.STOPPED, leader_speed_scale: float = 1.0
) -> FollowerCommand:
    """A zero command with empty terms."""
    terms = ControlTerms(None, None, PidTerms(), PidTerms(), state, reason)
    return FollowerCommand(0, 0, terms, leader_speed_scale)


# --------------------------------------------------------------------------
# thesis
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ThesisConfig:
    """The thesis's constants (emir-robot.md, "The thesis's formation algorithm")."""

    sensors: SensorPairs = field(default_factory=SensorPairs)
    distance: PidGains = PidGains(2.0, 0.1, 0.6, 50.0)
    angle: PidGains = PidGains(2.0, 0.1, 0.6, 50.0)
    reference_cm: int = 17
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


# --------------------------------------------------------------------------
# default
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class DefaultConfig:
    """Every constant of the default controller, with units in the names."""

    sensors: SensorPairs = field(default_factory=SensorPairs)
    reference_gap_cm: float = 17.0
    robot_length_cm: float = 30.0
    robot_width_cm: float = 25.0
    """The leader's rear plate is its full width."""
    wheel_speed_mps_at_100: float = 0.30
    track_m: float = 0.22
    command_lag_s: float = 0.3
    """First-order lag of the robots' own wheel loop (a few hundred ms)."""
    motion_source: str = "command"
    """"command": both robots' motion from their lagged commands; "telemetry": reported."""
    range_min_cm: int = 10
    range_max_cm: int = 80
    noise: FilterNoise = field(default_factory=FilterNoise)
    speed: PidGains = PidGains(kp=3.0, ki=0.6, kd=0.0, out_limit=100.0)
    """Speed channel: % per cm of gap error (behind) or along-track slip (beside)."""
    integral_limit_pct: float = 15.0
    lateral_gain_per_s: float = 1.0
    """Behind: how fast the leader's line-of-sight offset is steered away."""
    heading_gain_per_s: float = 1.5
    side_gap_gain_per_s: float = 0.6
    """Beside: rate at which the side-gap error is closed by heading in."""
    heading_max_deg: float = 20.0
    """Beside: largest heading used to close a side gap."""
    lead_s: float = 0.2
    """Control acts on the estimate predicted this far ahead (wheel lag compensation)."""
    reverse_blend_cm_s: float = 3.0
    max_speed_pct: int = 100
    max_rotation_pct: int = 60
    tracking_band_cm: float = 2.0
    tracking_band_deg: float = 5.0
    stale_after_s: float = 0.5
    lost_after_s: float = 0.6
    """No usable reading for this long, or sigma beyond the limits below: leader lost."""
    lost_gap_sigma_cm: float = 8.0
    lost_heading_sigma_deg: float = 25.0
    reacquire_steps: int = 2
    search_rotation_pct: int = 15
    search_time_s: float = 4.0
    slow_start_cm: float = 3.0
    """Leader slow-down (moderate by design: a leader that crawls "wins" by standing
    still). It starts once the gap error exceeds this (above the rangers' noise)…"""
    slow_span_cm: float = 10.0
    """…and reaches ``min_leader_scale`` this much further."""
    slow_heading_start_deg: float = 30.0
    slow_heading_span_deg: float = 30.0
    slow_edge_margin_cm: float = 1.0
    """Slow down when a ray's hit is estimated within this of the plate's edge."""
    min_leader_scale: float = 0.5

    @property
    def cm_s_per_pct(self) -> float:
        """Wheel speed per % of speed command."""
        return self.wheel_speed_mps_at_100

    @property
    def rad_s_per_pct(self) -> float:
        """Spin rate per % of rotation command (r = 100 % ≈ 156 °/s by default)."""
        return 2 * self.wheel_speed_mps_at_100 / self.track_m / 100.0

    def geometry(self, mode: FormationMode) -> PairGeometry:
        """The sensing geometry of ``mode``."""
        build = behind_geometry if mode is FormationMode.BEHIND else beside_geometry
        args = (self.robot_length_cm, self.robot_width_cm, self.sensors.spacing_cm)
        return build(*args, self.reference_gap_cm)


class DefaultController:
    """Simultaneous speed and rotation from an estimated leader pose, with feed-forward.

    Each step: advance a lag model of both robots' commands, predict the
    leader's relative pose (EKF) with that motion, correct it with the two
    rangers (range gate, spike gate, edge pseudo-measurements), then compute
    speed = leader feed-forward + gap PI and rotation = a look-ahead law
    (behind) or a heading cascade (beside). Lost leader: stop, then rotate
    toward its last bearing for a bounded time; never drive without a fix.
    """

    name = "default"

    def __init__(self, config: DefaultConfig | None = None) -> None:
        self.config = config or DefaultConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the leader, integrators and the motion models."""
        self._mode: FormationMode | None = None
        self._filter: LeaderPoseFilter | None = None
        self._own_command = (0, 0)
        self._leader_command = (0, 0)
        self._own_motion = (0.0, 0.0)
        self._leader_motion = (0.0, 0.0)
        self._integral = 0.0
        self._prev_error: float | None = None
        self._last_seen_s: float | None = None
        self._lost_since_s: float | None = None
        self._search_sign = 0.0
        self._valid_pairs = 0

    # -- motion -------------------------------------------------------------

    def _lagged(self, motion: tuple[float, float], cmd: tuple[int, int], dt_s: float):
        a = 1.0 - math.exp(-max(dt_s, 0.0) / max(self.config.command_lag_s, 1e-3))
        return (motion[0] + a * (cmd[0] - motion[0]), motion[1] + a * (cmd[1] - motion[1]))

    def _si(self, motion_pct: tuple[float, float]) -> tuple[float, float]:
        """(speed %, rotation %) as (cm/s, rad/s)."""
        cfg = self.config
        return motion_pct[0] * cfg.cm_s_per_pct, motion_pct[1] * cfg.rad_s_per_pct

    def _advance_motion(self, inputs: FollowerInputs) -> tuple[tuple[float, float], ...]:
        """Both robots' (cm/s, rad/s) over the last interval."""
        own = self._lagged(self._own_motion, self._own_command, inputs.dt_s)
        lead = self._lagged(self._leader_motion, self._leader_command, inputs.dt_s)
        mid_own = ((own[0] + self._own_motion[0]) / 2, (own[1] + self._own_motion[1]) / 2)
        mid_lead = ((lead[0] + self._leader_motion[0]) / 2, (lead[1] + self._leader_motion[1]) / 2)
        self._own_motion, self._leader_motion = own, lead
        if self.config.motion_source == "telemetry":
            if inputs.telemetry is not None:
                mid_own = (inputs.telemetry.speed_pct, inputs.telemetry.rotation_pct)
            if inputs.leader_telemetry is not None:
                t = inputs.leader_telemetry
                mid_lead = (t.speed_pct, t.rotation_pct)
        return self._si(mid_own), self._si(mid_lead)

    # -- step ---------------------------------------------------------------

    def _readings(self, tel: Telemetry, mode: FormationMode) -> tuple[int | None, int | None]:
        cfg = self.config
        i1, i2 = cfg.sensors.pair(mode)
        raw = (tel.distances_cm[i1], tel.distances_cm[i2])
        ok = [cfg.range_min_cm <= r <= cfg.range_max_cm for r in raw]
        return (raw[0] if ok[0] else None, raw[1] if ok[1] else None)

    def step(self, inputs: FollowerInputs) -> FollowerCommand:
        cfg = self.config
        if inputs.mode is not self._mode:
            self.reset()
            self._mode = inputs.mode
            self._filter = LeaderPoseFilter(cfg.geometry(inputs.mode), cfg.noise)
        flt = self._filter
        assert flt is not None
        own_si, lead_si = self._advance_motion(inputs)
        self._leader_command = inputs.leader_command
        tel = inputs.telemetry
        if tel is None:
            return self._emit(stopped("no status from the follower yet"))
        if inputs.telemetry_age_s > cfg.stale_after_s:
            flt.reset()
            reason = f"follower status is {inputs.telemetry_age_s:.1f} s old"
            return self._emit(stopped(reason, leader_speed_scale=0.0))
        flt.predict(inputs.dt_s, own_si, lead_si)
        if inputs.telemetry_fresh:
            readings = self._readings(tel, inputs.mode)
            both = readings[0] is not None and readings[1] is not None
            self._valid_pairs = self._valid_pairs + 1 if both else 0
            if flt.initialized:
                if any(flt.update(readings).used):
                    self._last_seen_s = inputs.now_s
            elif both and (self._lost_since_s is None or self._valid_pairs >= cfg.reacquire_steps):
                flt.initialize(readings[0], readings[1])  # type: ignore[arg-type]
                self._last_seen_s = inputs.now_s
                self._lost_since_s = None
        lost_reason = self._lost_reason(inputs.now_s)
        if lost_reason is not None:
            return self._emit(self._search(inputs.now_s, lost_reason))
        return self._emit(self._track(inputs))

    def _lost_reason(self, now_s: float) -> str | None:
        cfg, flt = self.config, self._filter
        assert flt is not None
        if not flt.initialized:
            return "leader not in view of both sensors"
        if self._last_seen_s is None or now_s - self._last_seen_s > cfg.lost_after_s:
            return f"no usable reading for over {cfg.lost_after_s:.1f} s"
        if not math.isfinite(flt.gap_cm()):
            return "leader's face out of the rays' reach"
        sx, sy, spsi = flt.std()
        gap_sigma = sx if self._mode is FormationMode.BEHIND else sy
        if gap_sigma > cfg.lost_gap_sigma_cm or spsi > cfg.lost_heading_sigma_deg:
            return "estimate too uncertain"
        return None

    def _search(self, now_s: float, reason: str) -> FollowerCommand:
        """Stop; rotate toward the leader's last bearing for a bounded time."""
        cfg, flt = self.config, self._filter
        assert flt is not None
        if self._lost_since_s is None:
            self._lost_since_s = now_s
            self._search_sign = self._bearing_side() if flt.initialized else 0.0
            self._valid_pairs = 0
            flt.reset()
        searching = now_s - self._lost_since_s < cfg.search_time_s and self._search_sign != 0.0
        rotation = round(self._search_sign * cfg.search_rotation_pct) if searching else 0
        if self._search_sign != 0.0 and not searching:
            reason += "; search timed out"
        elif searching:
            reason += "; searching " + ("left" if rotation > 0 else "right")
        terms = ControlTerms(
            None, None, PidTerms(), PidTerms(output=rotation), ControlState.LEADER_LOST, reason
        )
        return FollowerCommand(0, rotation, terms, leader_speed_scale=0.0)

    def _bearing_side(self) -> float:
        """+1 to turn left, −1 right: whichever swings the pair's boresight toward the leader."""
        flt = self._filter
        assert flt is not None
        r1, r2 = flt.geometry.rays
        ox, oy = (r1.origin_x_cm + r2.origin_x_cm) / 2, (r1.origin_y_cm + r2.origin_y_cm) / 2
        x, y, _ = flt.state
        seen = math.atan2(y - oy, x - ox)
        boresight = math.atan2(r1.dir_y, r1.dir_x)
        off = math.atan2(math.sin(seen - boresight), math.cos(seen - boresight))
        return 1.0 if off >= 0 else -1.0

    def _track(self, inputs: FollowerInputs) -> FollowerCommand:
        cfg, flt = self.config, self._filter
        assert flt is not None
        v_l = inputs.leader_command[0] * cfg.cm_s_per_pct
        w_l = inputs.leader_command[1] * cfg.rad_s_per_pct
        own_si = self._si(self._own_motion)
        lead_si = self._si(self._leader_motion)
        x, y, psi = propagate(flt.state, own_si, lead_si, cfg.lead_s)
        gap_cm = flt.gap_cm((x, y, psi))
        gap_error = gap_cm - cfg.reference_gap_cm
        ref_x = flt.geometry.reference[0]
        blend = max(-1.0, min(1.0, v_l / cfg.reverse_blend_cm_s))
        if self._mode is FormationMode.BEHIND:
            # Look-ahead point at the reference gap tracks the centre of the leader's
            # plate, so both rays stay on it (the plate swings out when the leader turns).
            face = flt.geometry.surface
            c, s = math.cos(psi), math.sin(psi)
            qx = x + c * face.center_x_cm - s * face.center_y_cm
            qy = y + s * face.center_x_cm + c * face.center_y_cm
            qy_rate = v_l * s + w_l * (c * face.center_x_cm - s * face.center_y_cm)
            look_cm = max(qx, 20.0)
            w_pursuit = (qy_rate + cfg.lateral_gain_per_s * qy) / look_cm
            w_align = w_l + cfg.heading_gain_per_s * psi
            forward = max(blend, 0.0)
            w_cmd = forward * w_pursuit + (1 - forward) * w_align
            angle_error_deg = math.degrees(math.atan2(qy, qx))
            angle_p = forward * cfg.lateral_gain_per_s * qy / look_cm
            speed_error = gap_error
            along_rate = v_l * c - w_l * (s * face.center_x_cm + c * face.center_y_cm)
            lateral_arm = qy
        else:
            # Close the side gap by heading in (sign follows the direction of travel).
            speed_ref = max(abs(v_l), 5.0)
            psi_max = math.radians(cfg.heading_max_deg)
            psi_des = blend * clamp(cfg.side_gap_gain_per_s * gap_error / speed_ref, psi_max)
            heading_error = psi - psi_des
            w_cmd = w_l + cfg.heading_gain_per_s * heading_error
            angle_error_deg = math.degrees(heading_error)
            angle_p = cfg.heading_gain_per_s * heading_error
            speed_error = x - ref_x  # along-track slip: leader ahead → speed up
            along_rate, lateral_arm = v_l * math.cos(psi), y
        rot_pct = clamp(w_cmd / cfg.rad_s_per_pct, cfg.max_rotation_pct)
        w_cmd = rot_pct * cfg.rad_s_per_pct
        feed_pct = (along_rate + w_cmd * lateral_arm) / cfg.cm_s_per_pct
        distance = self._speed_terms(speed_error, feed_pct, inputs.dt_s)
        speed = round(clamp(distance.output, cfg.max_speed_pct))
        rotation = round(rot_pct)
        angle = PidTerms(angle_error_deg, angle_p / cfg.rad_s_per_pct, 0.0, 0.0, rotation)
        ok = abs(gap_error) < cfg.tracking_band_cm and abs(angle_error_deg) < cfg.tracking_band_deg
        state = ControlState.TRACKING if ok else ControlState.CORRECTING
        reason = f"gap {gap_cm:.1f} cm, heading {math.degrees(psi):.1f}°"
        terms = ControlTerms(gap_cm, math.degrees(psi), distance, angle, state, reason)
        scale = self._leader_scale(gap_error, psi)
        return FollowerCommand(speed, rotation, terms, scale)

    def _speed_terms(self, error: float, feed_pct: float, dt_s: float) -> PidTerms:
        """Feed-forward + PI(D) on ``error`` (cm), with a clamped integrator."""
        gains = self.config.speed
        limit = self.config.integral_limit_pct
        d = 0.0
        if self._prev_error is not None and dt_s > 0:
            d = gains.kd * (error - self._prev_error) / dt_s
        self._prev_error = error
        p = gains.kp * error
        unclamped = feed_pct + p + gains.ki * self._integral + d
        if abs(unclamped) < gains.out_limit:  # no windup while saturated
            self._integral += error * dt_s
        if gains.ki > 0:
            self._integral = clamp(self._integral, limit / gains.ki)
        i = gains.ki * self._integral
        return PidTerms(error, p, i, d, clamp(feed_pct + p + i + d, gains.out_limit))

    def _leader_scale(self, gap_error_cm: float, psi_rad: float) -> float:
        """Slow the leader when the follower lags, turns hard or nears the face's edge."""
        cfg, flt = self.config, self._filter
        assert flt is not None
        lag = (abs(gap_error_cm) - cfg.slow_start_cm) / cfg.slow_span_cm
        turn = (abs(math.degrees(psi_rad)) - cfg.slow_heading_start_deg) / cfg.slow_heading_span_deg
        hits = [h for h in flt.predicted() if h is not None]
        margin = min((flt.geometry.surface.half_length_cm - abs(h[1]) for h in hits), default=0.0)
        edge = 1.0 - margin / cfg.slow_edge_margin_cm
        worst = max(0.0, min(1.0, max(lag, turn, edge)))
        return round(1.0 - (1.0 - cfg.min_leader_scale) * worst, 3)

    def _emit(self, command: FollowerCommand) -> FollowerCommand:
        self._own_command = (command.speed_pct, command.rotation_pct)
        return command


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
    "make_controller",
]

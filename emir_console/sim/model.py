"""The eMIR robot's physics: parameters, drive train, wheel-speed loop, battery, pose.

Pure: no clock, no I/O, no threads. Time enters only as ``dt_s`` arguments.

**Wheel-speed loop (the robot's own microcontroller).** The doc gives: speed
measured every ~260 ms, set-point recomputed every ~100 ms, PI with Kp = 1 and
an integrator that steps ±1 while the error is non-zero, and "a lag of a few
hundred ms". Taken literally with the PI acting every 100 ms on a measurement
that is up to 260 ms old, the loop answers at once and overshoots ~80 %
(it acts two or three times on the same stale error). The model used here
keeps every documented element and that lag:

* every ``setpoint_period_s`` (100 ms) the firmware turns the latest command
  into wheel set-points (mixing, clamps, obstacle stop) — a command waits
  0…100 ms;
* every ``measure_period_s`` (260 ms) it counts encoder ticks over the window
  (whole ticks, then whole %), and only then runs the PI,
  ``pwm = set + Kp·(set − measured) + I``, ``I += sign(set − measured)``
  — the set-point is a feed-forward, as it must be for the ±1 integrator to
  settle within a second;
* a wheel whose set-point is 0 gets PWM 0 and its integrator cleared at once
  (the firmware does not hold a stopped wheel with an integrator residue);
* the motor and the 3.5 kg body follow the PWM as a first-order lag
  (``motor_time_constant_s``), with a static-friction dead zone.

Result for a step to 50 % (measured over the loop's phases): the wheels start
0–0.36 s after the command (mean ~0.2 s), reach half speed 0.1–0.4 s after
it, overshoot to ~80 % (the first PI update sees a measured 0 and doubles the
PWM) and settle within ±5 % after ~1 s; the status reports the measured,
260 ms-old, speeds. ``speed_kp`` < 1 gives a gentler robot if the field says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from emir_console.protocol import DEFAULT_SCALES, Scales
from emir_console.sim.sensors import SensorLayout, SharpParams


@dataclass(frozen=True, slots=True)
class RobotParams:
    """Every constant of one simulated robot, with units (doc decisions as defaults)."""

    # -- body and kinematics
    full_speed_mps: float = 0.30
    """Wheel speed at 100 % PWM in steady state, m/s (doc decision)."""
    track_m: float = 0.22
    """Distance between the wheels, m (doc decision: r = 100 % spins ≈156 °/s)."""
    length_m: float = 0.30
    """Body length along x, m."""
    width_m: float = 0.25
    """Body width along y, m."""
    rotation_flipped: bool = False
    """Mix left = v + r, right = v − r instead (positive r then turns clockwise;
    the reported rotation and the angle counter follow the firmware's sign)."""
    # -- motors and the wheel-speed loop
    dead_zone_pct: float = 4.0
    """Static friction: a wheel does not turn below this PWM, %."""
    motor_time_constant_s: float = 0.15
    """First-order lag of wheel speed behind PWM (motor + 3.5 kg body), s."""
    setpoint_period_s: float = 0.10
    """Period at which the firmware recomputes the wheel set-points, s."""
    measure_period_s: float = 0.26
    """Encoder measurement window (the PI runs once per window), s."""
    speed_kp: float = 1.0
    """Proportional gain of the wheel PI, % PWM per % speed error."""
    integrator_step_pct: float = 1.0
    """The integrator moves by ±this per PI update while the error is non-zero, %."""
    integrator_limit_pct: float = 100.0
    """Anti-windup clamp of the integrator, %."""
    encoder_ticks_per_m: float = 2527.0
    """497 ticks per wheel turn (7 × 71) over a 62.6 mm wheel (6500 rpm / 71 at 0.30 m/s)."""
    wheel_mismatch: float = 0.0
    """Left/right wheel size mismatch m: over the ground the left wheel travels ×(1 + m)
    and the right ×(1 − m) of what its encoder counts (worn or unequal tyres). The
    wheel-speed loop and the odometry see only the encoders, so a straight command
    curves (m > 0: to the right) and neither the firmware nor the status notices."""
    # -- battery
    battery_full_v: float = 12.4
    """Open-circuit voltage when full, V."""
    battery_empty_v: float = 10.0
    """Open-circuit voltage at zero charge (linear in between), V."""
    battery_capacity_ah: float = 2.2
    """Charge when full, Ah."""
    battery_resistance_ohm: float = 0.1
    """Internal resistance: the reported voltage sags under load, Ω."""
    battery_cutoff_v: float = 10.5
    """The robot switches itself off when the terminal voltage falls below this, V."""
    base_current_a: float = 0.25
    """Electronics and radio, A."""
    sensors_current_a: float = 0.15
    """IR rangers and camera while powered (base + this ≈ the doc's 400 mA), A."""
    motor_current_a: float = 1.0
    """Current of one motor at 100 % PWM (proportional to |PWM|), A."""
    # -- firmware timing
    command_watchdog_s: float = 1.0
    """No valid command for this long: stop."""
    shutdown_watchdog_s: float = 120.0
    """No valid command for this long: switch off."""
    watchdog_stops_jobs: bool = True
    """**Decision:** the 1 s watchdog also ends translate/rotate jobs (the strict
    reading; a console that keeps its heartbeat works either way)."""
    obstacle_half_angle_deg: float = 30.0
    """Rangers facing within ±this of forward feed the obstacle stop (bb, cc)."""
    # -- sensors and status scales
    sensor_layout: SensorLayout = field(default_factory=SensorLayout)
    """Where the six rangers sit."""
    sharp: SharpParams = field(default_factory=SharpParams)
    """The rangers' optics and noise."""
    scales: Scales = DEFAULT_SCALES
    """Status field scales (battery, azimuth, counters)."""
    path_counter_scale: float = 1.0
    """The reported path counter ``pp`` is the true encoder path × this (the doc's
    "cm ≈ 1.03 × pp" is approximate); translate jobs are not affected."""
    angle_counter_scale: float = 1.0
    """The reported angle counter ``ss`` is the true encoder angle × this (the doc's
    "degrees ≈ 2.14 × ss" is approximate); the azimuth ``kk`` (exactly 2° per unit
    in the doc) and rotate jobs are not affected."""

    def __post_init__(self) -> None:
        if not -0.5 < self.wheel_mismatch < 0.5:
            raise ValueError(f"wheel_mismatch must be in (-0.5, 0.5), got {self.wheel_mismatch}")
        for name in ("path_counter_scale", "angle_counter_scale"):
            value = getattr(self, name)
            if not 0 < value < 10:
                raise ValueError(f"{name} must be in (0, 10), got {value}")

    @property
    def half_diagonal_m(self) -> float:
        """Radius of the body's bounding circle, m."""
        return math.hypot(self.length_m, self.width_m) / 2


@dataclass(frozen=True, slots=True)
class Pose:
    """Ground-truth pose: position in metres, heading 0 = +x, counter-clockwise positive."""

    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.heading_rad)

    def to_local(self, x_m: float, y_m: float) -> tuple[float, float]:
        """A world point in this pose's frame (x forward, y left)."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        dx, dy = x_m - self.x_m, y_m - self.y_m
        return c * dx + s * dy, -s * dx + c * dy

    def to_world(self, x_m: float, y_m: float) -> tuple[float, float]:
        """A point of this pose's frame in world coordinates."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return self.x_m + c * x_m - s * y_m, self.y_m + s * x_m + c * y_m


def wrap_angle_rad(angle_rad: float) -> float:
    """The angle in (−π, π]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def mix_wheels(speed_pct: float, rotation_pct: float, flipped: bool = False) -> tuple[float, float]:
    """Wheel set-points (left, right) in % from v and r, clamped to ±100.

    left = v − r, right = v + r: positive r turns left (CCW), unless ``flipped``.
    """
    if flipped:
        rotation_pct = -rotation_pct
    left = max(-100.0, min(100.0, speed_pct - rotation_pct))
    right = max(-100.0, min(100.0, speed_pct + rotation_pct))
    return left, right


def advance_pose(pose: Pose, left_m: float, right_m: float, track_m: float) -> Pose:
    """The pose after the wheels travelled ``left_m`` and ``right_m`` (exact for arcs)."""
    ds = (left_m + right_m) / 2
    dth = (right_m - left_m) / track_m
    mid = pose.heading_rad + dth / 2
    # The chord of an arc is shorter than the arc itself.
    chord = ds * math.sin(dth / 2) / (dth / 2) if abs(dth) > 1e-9 else ds
    return Pose(
        pose.x_m + chord * math.cos(mid),
        pose.y_m + chord * math.sin(mid),
        wrap_angle_rad(pose.heading_rad + dth),
    )


def body_corners(pose: Pose, length_m: float, width_m: float) -> list[tuple[float, float]]:
    """The body rectangle's corners in world coordinates, counter-clockwise from front-left."""
    c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    hl, hw = length_m / 2, width_m / 2
    out = []
    for lx, ly in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)):
        out.append((pose.x_m + c * lx - s * ly, pose.y_m + s * lx + c * ly))
    return out


def separation_m(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> float:
    """Separating-axis gap between two convex polygons: > 0 apart, ≤ 0 overlapping.

    The gap is the largest projection gap over the edge normals of both (a lower
    bound on the true distance; exact when faces are parallel). A polygon may
    be a two-point segment (a wall).
    """
    best = -math.inf
    for poly in (a, b):
        n = len(poly)
        for i in range(n if n > 2 else 1):
            x1, y1 = poly[i]
            x2, y2 = poly[(i + 1) % n]
            nx, ny = y2 - y1, x1 - x2
            norm = math.hypot(nx, ny)
            if norm == 0:
                continue
            nx, ny = nx / norm, ny / norm
            pa = [nx * x + ny * y for x, y in a]
            pb = [nx * x + ny * y for x, y in b]
            gap = max(min(pb) - max(pa), min(pa) - max(pb))
            best = max(best, gap)
    return best


class Drivetrain:
    """Two DC motors with their wheels: PWM in, wheel speed and encoder travel out.

    Between PWM changes each wheel follows a first-order lag exactly (closed
    form), so results do not depend on the caller's step size. Speeds and
    travel are what the encoders count; :attr:`ground_scale` turns encoder
    travel into travel over the ground (``wheel_mismatch``).
    """

    __slots__ = (
        "_a",
        "_tau",
        "dead_zone_pct",
        "full_mps",
        "ground_scale",
        "pwm_pct",
        "speed_mps",
        "travel_m",
    )

    def __init__(self, params: RobotParams) -> None:
        self._tau = params.motor_time_constant_s
        self.dead_zone_pct = params.dead_zone_pct
        self.full_mps = params.full_speed_mps
        self.pwm_pct = [0.0, 0.0]
        """PWM per wheel (left, right), %."""
        self.speed_mps = [0.0, 0.0]
        """Actual wheel surface speed (left, right), m/s."""
        self.travel_m = [0.0, 0.0]
        """Encoder travel since start (left, right), m."""
        self.ground_scale = (1.0 + params.wheel_mismatch, 1.0 - params.wheel_mismatch)
        """Ground travel per metre of encoder travel (left, right); (1, 1) when nominal."""
        self._a = 0.0

    def steady_mps(self, pwm_pct: float) -> float:
        """Steady wheel speed for a PWM: zero inside the dead zone, full at 100 %."""
        mag = abs(pwm_pct) - self.dead_zone_pct
        if mag <= 0:
            return 0.0
        v = mag / (100.0 - self.dead_zone_pct) * self.full_mps
        return v if pwm_pct > 0 else -v

    def advance(self, dt_s: float) -> tuple[float, float]:
        """Run the motors for ``dt_s`` at the present PWM; returns the wheel travel (m)."""
        if dt_s <= 0:
            return 0.0, 0.0
        a = math.exp(-dt_s / self._tau)
        k = self._tau * (1.0 - a)
        out = []
        for i in (0, 1):
            ss = self.steady_mps(self.pwm_pct[i])
            w = self.speed_mps[i]
            if ss == 0.0 and w == 0.0:
                out.append(0.0)
                continue
            dist = ss * dt_s + (w - ss) * k
            w = ss + (w - ss) * a
            # Static friction holds a coasting wheel once it is nearly still.
            self.speed_mps[i] = 0.0 if ss == 0.0 and abs(w) < 0.01 * self.full_mps else w
            self.travel_m[i] += dist
            out.append(dist)
        return out[0], out[1]

    def block(self) -> None:
        """The wheels are stalled by an obstacle: their speed drops to zero."""
        self.speed_mps[0] = self.speed_mps[1] = 0.0


class SpeedLoop:
    """The firmware's wheel-speed PI (see the module docstring for the timing)."""

    __slots__ = (
        "_kp",
        "_last_ticks",
        "_limit",
        "_step",
        "_ticks_per_m",
        "_to_pct",
        "integrator",
        "measured_pct",
        "setpoint_pct",
    )

    def __init__(self, params: RobotParams) -> None:
        self._kp = params.speed_kp
        self._step = params.integrator_step_pct
        self._limit = params.integrator_limit_pct
        self._ticks_per_m = params.encoder_ticks_per_m
        self._to_pct = 100.0 / (
            params.encoder_ticks_per_m * params.full_speed_mps * params.measure_period_s
        )
        self._last_ticks = [0, 0]
        self.setpoint_pct = [0.0, 0.0]
        """Latched wheel set-points (left, right), %."""
        self.measured_pct = [0, 0]
        """Last measured wheel speeds (left, right), whole %."""
        self.integrator = [0.0, 0.0]

    def latch(self, left_pct: float, right_pct: float, drive: Drivetrain) -> None:
        """New set-points (every 100 ms). A zero set-point cuts that wheel's PWM at once."""
        self.setpoint_pct = [left_pct, right_pct]
        for i in (0, 1):
            if self.setpoint_pct[i] == 0.0:
                self.integrator[i] = 0.0
                drive.pwm_pct[i] = 0.0

    def measure(self, drive: Drivetrain) -> None:
        """End of a measurement window: count ticks, then one PI update per wheel."""
        for i in (0, 1):
            ticks = math.floor(drive.travel_m[i] * self._ticks_per_m)
            self.measured_pct[i] = round((ticks - self._last_ticks[i]) * self._to_pct)
            self._last_ticks[i] = ticks
            target = self.setpoint_pct[i]
            if target == 0.0:
                self.integrator[i] = 0.0
                drive.pwm_pct[i] = 0.0
                continue
            error = target - self.measured_pct[i]
            if error:
                step = self._step if error > 0 else -self._step
                self.integrator[i] = max(-self._limit, min(self._limit, self.integrator[i] + step))
            pwm = target + self._kp * error + self.integrator[i]
            drive.pwm_pct[i] = float(max(-100, min(100, round(pwm))))

    def reset(self, drive: Drivetrain) -> None:
        """Emergency stop: set-points, integrators and PWM to zero."""
        self.setpoint_pct = [0.0, 0.0]
        self.integrator = [0.0, 0.0]
        drive.pwm_pct[0] = drive.pwm_pct[1] = 0.0


class Battery:
    """A 12 V pack: linear open-circuit voltage over charge, internal resistance."""

    __slots__ = ("charge_ah", "params")

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        self.charge_ah = params.battery_capacity_ah
        """Remaining charge, Ah."""

    @property
    def open_circuit_v(self) -> float:
        p = self.params
        soc = max(0.0, self.charge_ah / p.battery_capacity_ah)
        return p.battery_empty_v + (p.battery_full_v - p.battery_empty_v) * soc

    def terminal_v(self, current_a: float) -> float:
        """Voltage at the terminals while drawing ``current_a``, V."""
        return self.open_circuit_v - current_a * self.params.battery_resistance_ohm

    def drain(self, current_a: float, dt_s: float) -> None:
        self.charge_ah = max(0.0, self.charge_ah - current_a * dt_s / 3600.0)

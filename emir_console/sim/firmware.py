"""One simulated eMIR robot's microcontroller, speaking the protocol byte for byte.

Pure: time enters only as ``now_s`` arguments; no clock, no I/O. The firmware
owns the robot's own hardware (drive train, wheel-speed loop, battery); the
world moves the body with the wheel travel and feeds the ranger readings in.

Behaviour (doc decisions marked in :class:`~emir_console.sim.model.RobotParams`):

* ``stop`` cuts the PWM at once and aborts any job; ``move`` is continuous;
  ``translate``/``rotate`` are jobs (mode 2/3) that end in mode 0 when the
  encoder path/angle reaches the target (checked at the 100 ms set-point tick,
  so they overshoot a little, as a real one does).
* ``set-min-distance`` D > 0: at each set-point tick, if a forward ranger (bb,
  cc) reads < D the robot refuses to drive forward (rotation and reverse still
  work). D = 0 (the start value) disables it. Folded-back readings fool it, as
  they would the real robot.
* ``set-max-speed``/``set-max-rotation`` clamp |v| and |r| (start: 100 %).
* ``sensors`` off: all six readings become ``OUT_OF_RANGE_CM`` (the rangers are
  unpowered; the firmware's 1/d conversion of ~0 V means "nothing seen").
* Watchdogs: no *valid* command for 1 s → stop (mode 0); for 120 s → off.
* Turn-off, the 120 s watchdog and battery cut-off (< 10.5 V) make the robot
  dark: no status, PWM 0, every byte ignored until :meth:`power_on`.
* Bad frames (parser errors, status frames, unknown command numbers) are
  ignored and counted in :attr:`bad_packets`; they do not feed the watchdog.
* Arguments beyond ±100 % are saturated, as firmware would.
* Plant variation (:mod:`emir_console.sim.variation`): the odometry counts
  encoder travel while the body moves by ground travel (``wheel_mismatch``),
  and the reported ``pp``/``ss`` counters carry ``path_counter_scale`` and
  ``angle_counter_scale``; all are exact no-ops at their defaults.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

from emir_console.protocol import (
    CommandPacket,
    FrameParser,
    Mode,
    encode_status,
)
from emir_console.sim.model import Battery, Drivetrain, RobotParams, SpeedLoop
from emir_console.sim.sensors import OUT_OF_RANGE_CM

_INF = math.inf
OUTPUT_BUFFER_BYTES = 65536
"""Status bytes kept for a reader that does not read; older ones are lost."""


def _wrap_signed_byte(n: int) -> int:
    return (n + 128) % 256 - 128


def _sign(x: float) -> float:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


class Firmware:
    """One robot: feed it command bytes, tick it, read its status bytes."""

    def __init__(
        self,
        params: RobotParams | None = None,
        *,
        status_rate_hz: float = 10.0,
        long_status: bool = True,
        start_s: float = 0.0,
    ) -> None:
        if status_rate_hz <= 0:
            raise ValueError(f"status_rate_hz must be > 0, got {status_rate_hz}")
        self.params = p = params or RobotParams()
        self.status_period_s = 1.0 / status_rate_hz
        self.long_status = long_status
        """34-digit status (with path/angle counters) if True, else the 30-digit form."""
        self.drive = Drivetrain(p)
        self.loop = SpeedLoop(p)
        self.battery = Battery(p)
        self._parser = FrameParser(scales=p.scales)
        self._out = bytearray()
        self._front = p.sensor_layout.front_indices(p.obstacle_half_angle_deg)
        self._rot_sign = -1.0 if p.rotation_flipped else 1.0
        # counters a user (or test) may inspect
        self.commands_received: Counter[str] = Counter()
        """Valid commands by name (kebab-case, as in the protocol table)."""
        self.bad_packets = 0
        """Frames ignored: parser errors, status frames, unknown command numbers."""
        self.digital_outputs: dict[int, int] = {}
        """Last state written to each digital output."""
        self.digital_inputs = 0
        """Bit field reported in ``jj`` (set it to simulate inputs)."""
        self.power_on(start_s)

    # ------------------------------------------------------------------ state

    def power_on(self, now_s: float) -> None:
        """Press the power button: fresh firmware state (the battery keeps its charge)."""
        self._t = now_s
        self.powered = True
        """False once the robot is off (turn-off, watchdog, battery): it is dark."""
        self.off_reason = ""
        """Why it went dark: "turn-off", "watchdog", "battery"."""
        self.mode = Mode.STOPPED
        self.telemetry_on = False
        self.sensors_on = True
        self.min_distance_cm = 0
        self.max_speed_pct = 100
        self.max_rotation_pct = 100
        self.beep_until_s = -_INF
        self.readings_cm = [OUT_OF_RANGE_CM] * 6
        """The held ranger readings, as the status reports them."""
        self._cmd_v = 0.0
        self._cmd_r = 0.0
        self._job_target = 0.0
        self._job_start = 0.0
        self._odo_path_m = 0.0
        self._odo_angle_rad = 0.0
        self._path_zero_m = 0.0
        self._angle_zero_rad = 0.0
        self._azimuth_zero_rad = 0.0
        self._last_cmd_s = now_s
        self._stop_fired = True
        self._n_latch = self._n_measure = self._n_status = 0
        self._t_on = now_s
        self._t_tel = now_s
        self._next_latch = now_s + self.params.setpoint_period_s
        self._next_measure = now_s + self.params.measure_period_s
        self._next_status = _INF
        self.loop.reset(self.drive)

    def is_beeping(self, now_s: float) -> bool:
        return self.powered and now_s < self.beep_until_s

    @property
    def commands_total(self) -> int:
        return sum(self.commands_received.values())

    @property
    def current_a(self) -> float:
        """Battery current right now, A."""
        if not self.powered:
            return 0.0
        p = self.params
        motors = (abs(self.drive.pwm_pct[0]) + abs(self.drive.pwm_pct[1])) / 100.0
        return (
            p.base_current_a
            + (p.sensors_current_a if self.sensors_on else 0.0)
            + p.motor_current_a * motors
        )

    @property
    def battery_v(self) -> float:
        """Terminal voltage under the present load, V."""
        return self.battery.terminal_v(self.current_a)

    @property
    def path_m(self) -> float:
        """Encoder path since the last counter reset, m (forward positive)."""
        return self._odo_path_m - self._path_zero_m

    @property
    def angle_deg(self) -> float:
        """Encoder angle since the last counter reset, degrees (firmware's sign)."""
        return math.degrees(self._odo_angle_rad - self._angle_zero_rad)

    @property
    def azimuth_deg(self) -> float:
        """Encoder heading since the last set-azimuth, 0..360 degrees (firmware's sign)."""
        return math.degrees(self._odo_angle_rad - self._azimuth_zero_rad) % 360.0

    def measured_speeds_pct(self) -> tuple[float, float]:
        """The (speed, rotation) the status reports: from the last 260 ms measurement."""
        ml, mr = self.loop.measured_pct
        return (ml + mr) / 2, self._rot_sign * (mr - ml) / 2

    # ------------------------------------------------------------------ bytes

    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes from the console arriving at ``now_s``."""
        self.tick(now_s)
        if not self.powered:
            return
        before = self._parser.error_total
        frames = self._parser.feed(data)
        self.bad_packets += self._parser.error_total - before
        for frame in frames:
            if not isinstance(frame, CommandPacket) or frame.spec is None:
                self.bad_packets += 1
                continue
            self._execute(frame, now_s)
            if not self.powered:
                return

    def read(self) -> bytes:
        """Status bytes sent since the last read."""
        out = bytes(self._out)
        self._out.clear()
        return out

    def set_readings(self, readings_cm: Sequence[int]) -> None:
        """New ranger readings from the world (ignored while the sensors are off)."""
        if self.sensors_on:
            self.readings_cm = [int(r) for r in readings_cm]

    # ------------------------------------------------------------------ time

    def tick(self, now_s: float) -> tuple[float, float]:
        """Advance to ``now_s``; returns the wheels' ground travel (left, right) in m meanwhile."""
        left = right = 0.0
        while now_s > self._t:
            if self.powered:
                t_next = min(
                    self._next_latch,
                    self._next_measure,
                    self._next_status,
                    _INF if self._stop_fired else self._last_cmd_s + self.params.command_watchdog_s,
                    self._last_cmd_s + self.params.shutdown_watchdog_s,
                )
            else:
                t_next = _INF
            t = min(t_next, now_s)
            dl, dr = self._advance(t - self._t)
            left += dl
            right += dr
            self._t = t
            if t_next <= now_s:
                self._events(t)
        return left, right

    def _advance(self, dt_s: float) -> tuple[float, float]:
        if dt_s <= 0:
            return 0.0, 0.0
        current = self.current_a
        dl, dr = self.drive.advance(dt_s)
        if self.powered:
            self.battery.drain(current, dt_s)
        self._odo_path_m += (dl + dr) / 2
        self._odo_angle_rad += self._rot_sign * (dr - dl) / self.params.track_m
        # The odometry counts encoder travel; the body moves by ground travel.
        gl, gr = self.drive.ground_scale
        return dl * gl, dr * gr

    def _events(self, t: float) -> None:
        p = self.params
        if not self._stop_fired and t >= self._last_cmd_s + p.command_watchdog_s:
            self._stop_fired = True
            if self.mode == Mode.MOVE or p.watchdog_stops_jobs:
                self._stop()
        if t >= self._last_cmd_s + p.shutdown_watchdog_s:
            self._switch_off("watchdog")
            return
        if t >= self._next_latch:
            self._n_latch += 1
            self._next_latch = self._t_on + (self._n_latch + 1) * p.setpoint_period_s
            self._latch()
        if t >= self._next_measure:
            self._n_measure += 1
            self._next_measure = self._t_on + (self._n_measure + 1) * p.measure_period_s
            self.loop.measure(self.drive)
        if self.battery_v < p.battery_cutoff_v:
            self._switch_off("battery")
            return
        if t >= self._next_status:
            self._n_status += 1
            self._next_status = self._t_tel + self._n_status * self.status_period_s
            self._emit_status()

    # ------------------------------------------------------------------ behaviour

    def _latch(self) -> None:
        """The 100 ms set-point tick: job progress, clamps, obstacle stop, mixing."""
        v = r = 0.0
        if self.mode == Mode.MOVE:
            v, r = self._cmd_v, self._cmd_r
        elif self.mode == Mode.TRANSLATE:
            if abs(self._odo_path_m - self._job_start) * 100 >= abs(self._job_target):
                self._stop()
            else:
                v = _sign(self._job_target) * self._cmd_v
        elif self.mode == Mode.ROTATE:
            done = abs(math.degrees(self._odo_angle_rad - self._job_start))
            if done >= abs(self._job_target):
                self._stop()
            else:
                r = _sign(self._job_target) * self._cmd_r
        v = max(-self.max_speed_pct, min(self.max_speed_pct, v))
        r = max(-self.max_rotation_pct, min(self.max_rotation_pct, r))
        if self._obstacle_ahead() and v > 0:
            v = 0.0
        flip = self.params.rotation_flipped
        left = max(-100.0, min(100.0, v - (-r if flip else r)))
        right = max(-100.0, min(100.0, v + (-r if flip else r)))
        self.loop.latch(left, right, self.drive)

    def _obstacle_ahead(self) -> bool:
        """A forward ranger reads closer than the minimum distance (0 = check off)."""
        d = self.min_distance_cm
        return d > 0 and self.sensors_on and any(self.readings_cm[i] < d for i in self._front)

    def _stop(self) -> None:
        self.mode = Mode.STOPPED
        self._cmd_v = self._cmd_r = 0.0
        self.loop.reset(self.drive)

    def _switch_off(self, reason: str) -> None:
        self._stop()
        self.powered = False
        self.off_reason = reason
        self.telemetry_on = False
        self._next_status = _INF

    def _execute(self, packet: CommandPacket, now_s: float) -> None:
        spec = packet.spec
        assert spec is not None
        name = spec.name
        self.commands_received[name] += 1
        self._last_cmd_s = now_s
        self._stop_fired = False
        a, b = packet.a, packet.b
        sa, sb = packet.signed_a, packet.signed_b
        if name == "stop":
            self._stop()
        elif name == "move":
            self.mode = Mode.MOVE
            self._cmd_v = float(max(-100, min(100, sa)))
            self._cmd_r = float(max(-100, min(100, sb)))
        elif name == "translate":
            self.mode = Mode.TRANSLATE
            self._job_target = float(sa)
            self._job_start = self._odo_path_m
            self._cmd_v = float(min(100, b))
        elif name == "rotate":
            self.mode = Mode.ROTATE
            self._job_target = float(sa * 2)
            self._job_start = self._odo_angle_rad
            self._cmd_r = float(min(100, b))
        elif name == "beep":
            self.beep_until_s = now_s + a / 10.0
        elif name == "sensors":
            self.sensors_on = bool(a)
            if not self.sensors_on:
                self.readings_cm = [OUT_OF_RANGE_CM] * 6
        elif name == "digital-output":
            self.digital_outputs[a] = int(bool(b))
        elif name == "telemetry":
            on = bool(a)
            if on and not self.telemetry_on:
                self._t_tel = now_s
                self._n_status = 0
                self._next_status = now_s
            elif not on:
                self._next_status = _INF
            self.telemetry_on = on
        elif name == "set-min-distance":
            self.min_distance_cm = a
        elif name == "set-max-speed":
            self.max_speed_pct = min(100, a)
        elif name == "set-max-rotation":
            self.max_rotation_pct = min(100, a)
        elif name == "set-azimuth":
            self._azimuth_zero_rad = self._odo_angle_rad
        elif name == "reset-counters":
            self._path_zero_m = self._odo_path_m
            self._angle_zero_rad = self._odo_angle_rad
        elif name == "turn-off":
            self._switch_off("turn-off")

    def _emit_status(self) -> None:
        p = self.params
        speed, rotation = self.measured_speeds_pct()
        path = angle = None
        if self.long_status:
            path_cm = self.path_m * p.path_counter_scale * 100
            path = _wrap_signed_byte(int(path_cm / p.scales.path_cm_per_unit))
            angle_deg = self.angle_deg * p.angle_counter_scale
            angle = _wrap_signed_byte(int(angle_deg / p.scales.angle_deg_per_unit))
        packet = encode_status(
            self.readings_cm,
            self.battery_v,
            speed,
            rotation,
            self.drive.pwm_pct[0],
            self.drive.pwm_pct[1],
            int(self.mode),
            self.digital_inputs,
            self.azimuth_deg,
            path,
            angle,
            scales=p.scales,
        )
        self._out += packet
        if len(self._out) > OUTPUT_BUFFER_BYTES:
            del self._out[: len(self._out) - OUTPUT_BUFFER_BYTES]

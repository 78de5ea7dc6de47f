"""Each robot's own motion, from what it reports, for the leader-pose filter.

Pure: no I/O, no clock; times arrive as arguments. A :class:`RobotOdometry`
turns one robot's status stream into a dead-reckoned pose in the robot's own
start frame, ``pose_at(t_s)`` at any time (interpolated between packets,
extrapolated past the last one with the commanded motion through the wheel
loop's lag). Differencing two robots' tracks moves the leader's relative pose
*including the lateral offset* that two parallel rays cannot see.

Signals, best first, each validated before it is trusted (an independent
firmware may leave a field constant, flip a sign or omit it):

* heading: the angle counter ``ss`` (34-digit form only; 2.14° steps,
  truncated, wrapping signed byte) and the azimuth ``kk`` (2° steps, rounded,
  0…358). Each is a *cell* the true heading lies in; the reported rotation %
  is integrated between packets and clamped into every live cell, which is
  finer than either step. A signal that does not move while the robot turns
  (by the other signals) is dead; one that moves against the reported
  rotation has its sign learned.
* path: the path counter ``pp`` (1.03 cm steps, truncated), the same way
  with the reported speed %.
* rates: reported speed/rotation %; a robot that reports 0 while commanded
  well past its dead zone for longer than its lag has dead rate fields and
  the commanded motion (first-order lag) stands in.

The reported rates' scale (±20 % from an unknown wheel speed) matters little
to the track: the counters carry the true distance and angle, and where they
are absent both robots share the scale error, so it cancels in their
difference. It does not cancel in a speed feed-forward (two robots whose top
speeds differ need different % for one speed), so each robot's scale is
learned from its path counter (:attr:`RobotOdometry.speed_gain`). Used for the
track's extrapolation past the last packet as well, it measured worse
(benchmarks/formation_notes.md, session 17), and it is not.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from emir_console.controllers.types import TRACK_M, WHEEL_SPEED_MPS_AT_100, spin_rate_per_pct

State = tuple[float, float, float]
"""A pose: x_cm, y_cm, heading_rad."""


def compose(a: State, b: State) -> State:
    """Pose ``b`` (given in ``a``'s frame) in the frame ``a`` is given in."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def inverse(a: State) -> State:
    """The pose whose composition with ``a`` is the identity."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def between(a: State, b: State) -> State:
    """Pose ``b`` seen from pose ``a`` (both in one frame): the motion from a to b."""
    return compose(inverse(a), b)


@dataclass(frozen=True)
class OdometryConfig:
    """Scales and thresholds of one robot's odometry."""

    cm_s_per_pct: float = WHEEL_SPEED_MPS_AT_100
    """Wheel speed per % of speed (0.30 m/s at 100 %, the doc's decision)."""
    rad_s_per_pct: float = spin_rate_per_pct(WHEEL_SPEED_MPS_AT_100, TRACK_M)
    command_lag_s: float = 0.3
    path_cm_per_unit: float = 1.03
    angle_deg_per_unit: float = 2.14
    azimuth_deg_per_unit: float = 2.0
    dead_after_cells: float = 3.0
    """A cell signal that stays put while the robot moved this many of its steps is dead."""
    rates_dead_command_pct: float = 10.0
    rates_dead_after_s: float = 0.8
    """Reported rates all 0 while |command| ≥ the % above for this long: rate fields dead."""
    max_packet_gap_s: float = 1.0
    """Packets further apart than this restart the track's integration."""
    history: int = 40
    learn_speed_gain: bool = True
    """Learn this robot's speed per % from its path counter (:attr:`RobotOdometry.speed_gain`)."""
    speed_gain_memory_s: float = 4.0
    """The learning's memory: older travel weighs less, by e^(−age / this)."""
    speed_gain_min_pct: float = 12.0
    """Only packets moving at least this fast (reported or modelled %) teach it: below,
    stiction makes the wheels' speed no longer proportional to the %."""
    speed_gain_min_cm: float = 15.0
    """…and only once this much travel (by the %, weighted) has been seen."""
    speed_gain_limits: tuple[float, float] = (0.75, 1.3)
    """A gain outside these is a counter or a rate field gone wrong: not believed."""


class CellSignal:
    """A quantized absolute reading (a counter or the azimuth) and its health."""

    def __init__(self, step: float, rounding: bool, modulo_units: int | None) -> None:
        self.step = step
        self.rounding = rounding
        """True: the firmware rounds (cell ±step/2); False: it truncates toward zero."""
        self.modulo_units = modulo_units
        self.units: int | None = None
        """The reading, unwrapped (whole units)."""
        self.sign = 1.0
        self._votes = 0.0
        self._window_rate = 0.0
        self._window_units = 0
        self.moved_since_change = 0.0
        """How far the robot went (signal's units × step) since the reading last changed."""
        self.alive = True

    def observe(self, raw_units: int) -> int:
        """Take one reading; returns the change in units (unwrapped)."""
        if self.units is None:
            self.units = raw_units
            return 0
        m = self.modulo_units
        prev = self.units % m if m else self.units
        delta = raw_units - prev
        if m:
            delta = (delta + m // 2) % m - m // 2
        self.units += delta
        return delta

    def learn(self, delta_units: int, rate_motion: float, other_motion: float, cells: float):
        """Health from this packet's change against the robot's motion (same units).

        ``rate_motion``: the integrated reported rate. Over windows of a clear
        turn (≥ 5 steps of it) the reading's movement votes on the sign: a
        firmware with the other rotation sign is learned, not fought.
        ``other_motion``: the larger of that and another signal's movement
        (liveness: a reading that stays put while the robot moved ``cells``
        steps is dead).
        """
        self._window_rate += rate_motion
        self._window_units += delta_units
        if abs(self._window_rate) > 5 * self.step:
            moved = self._window_units * self.step
            if abs(moved) > 0.5 * abs(self._window_rate):
                self._votes += 1.0 if moved * self._window_rate > 0 else -1.0
                self._votes = max(-3.0, min(3.0, self._votes))
                self.sign = -1.0 if self._votes <= -2 else 1.0 if self._votes >= 2 else self.sign
            self._window_rate = 0.0
            self._window_units = 0
        if delta_units:
            self.alive = True
            self.moved_since_change = 0.0
        else:
            self.moved_since_change += other_motion
            if abs(self.moved_since_change) > cells * self.step:
                self.alive = False

    def cell(self, offset: float) -> tuple[float, float]:
        """The interval the true value lies in (in the fused value's frame)."""
        q = self.units or 0
        if self.rounding:
            lo, hi = (q - 0.5) * self.step, (q + 0.5) * self.step
        elif q > 0:
            lo, hi = q * self.step, (q + 1) * self.step
        elif q < 0:
            lo, hi = (q - 1) * self.step, q * self.step
        else:
            lo, hi = -self.step, self.step
        if self.sign < 0:
            lo, hi = -hi, -lo
        return lo + offset, hi + offset


class FusedAxis:
    """One coordinate (path or heading): integrated rate, clamped into every live cell."""

    def __init__(self, signals: list[CellSignal]) -> None:
        self.signals = signals
        self.value = 0.0
        self._offsets: list[float | None] = [None] * len(signals)

    def advance(self, delta: float) -> None:
        self.value += delta

    def clamp(self) -> str:
        """Pull the value into the live cells; returns the names of the ones used."""
        used = []
        lo_all, hi_all = -math.inf, math.inf
        for k, sig in enumerate(self.signals):
            if sig.units is None or not sig.alive:
                continue
            if self._offsets[k] is None:
                lo, hi = sig.cell(0.0)
                self._offsets[k] = self.value - (lo + hi) / 2  # align its frame to ours
            lo, hi = sig.cell(self._offsets[k])  # type: ignore[arg-type]
            if self.value < lo - 30 * sig.step or self.value > hi + 30 * sig.step:
                self._offsets[k] = None  # the counter was reset: re-align, don't jump
                continue
            lo_all, hi_all = max(lo_all, lo), min(hi_all, hi)
            used.append(k)
        if used and lo_all <= hi_all:
            self.value = min(hi_all, max(lo_all, self.value))
        elif used:  # cells disagree (a bad signal): take their middle
            self.value = (lo_all + hi_all) / 2
        return ",".join(str(k) for k in used)


class RobotOdometry:
    """One robot's dead-reckoned pose from its status packets (see the module docstring)."""

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.reset()

    def reset(self) -> None:
        cfg = self.config
        self.angle_counter = CellSignal(cfg.angle_deg_per_unit, rounding=False, modulo_units=256)
        self.azimuth = CellSignal(cfg.azimuth_deg_per_unit, rounding=True, modulo_units=180)
        self.path_counter = CellSignal(cfg.path_cm_per_unit, rounding=False, modulo_units=256)
        self._heading = FusedAxis([self.angle_counter, self.azimuth])
        self._path = FusedAxis([self.path_counter])
        self._track: deque[tuple[float, State]] = deque(maxlen=cfg.history)
        self._last_t: float | None = None
        self._rates = (0.0, 0.0)
        """(speed %, rotation %) at the last packet (reported, or the lag model)."""
        self._command = (0, 0)
        self._command_t: float | None = None
        self._model = (0.0, 0.0)
        """The commanded motion through the wheel lag, %, at ``_model_t``."""
        self._model_t: float | None = None
        self._zero_since: float | None = None
        self.rates_alive = False
        """Unproven until a non-zero report: until then the lagged command stands in."""
        self.sources = "command"
        """Which signals fed the last packet (for display and logs)."""
        self._gain_counter_cm = 0.0
        self._gain_rate_cm = 0.0
        self.speed_gain = 1.0
        """This robot's travel per the travel its % gives at the nominal wheel speed: its
        path counter's over its rates', with a memory; 1.0 until the counter has shown
        enough of it. Real eMIRs' top speeds differ (the issue's plants: ±10 %), and a
        formation's speed feed-forward must send the follower what *its* wheels need to
        match the leader's (see ``DefaultConfig.speed_gains``). The track itself does not
        use it (the counters carry the distance; see the module docstring)."""

    # -- commands -------------------------------------------------------------

    def _lag(self, rates: tuple[float, float], cmd: tuple[int, int], dt_s: float):
        a = 1.0 - math.exp(-max(dt_s, 0.0) / max(self.config.command_lag_s, 1e-3))
        return (rates[0] + a * (cmd[0] - rates[0]), rates[1] + a * (cmd[1] - rates[1]))

    def _model_at(self, t_s: float) -> tuple[float, float]:
        if self._model_t is None:
            return self._model
        return self._lag(self._model, self._command, t_s - self._model_t)

    def command(self, cmd: tuple[int, int], t_s: float) -> None:
        """The (speed %, rotation %) sent to this robot at ``t_s`` (held until the next)."""
        self._model = self._model_at(t_s)
        self._model_t = t_s
        self._command = cmd

    @property
    def last_command(self) -> tuple[int, int]:
        """The (speed %, rotation %) last sent (see :meth:`command`)."""
        return self._command

    # -- packets ----------------------------------------------------------------

    def observe(
        self,
        speed_pct: float,
        rotation_pct: float,
        t_s: float,
        *,
        azimuth_deg: float | None = None,
        path_count: int | None = None,
        angle_count: int | None = None,
    ) -> None:
        """One status packet stamped ``t_s`` (the time the robot sent it)."""
        cfg = self.config
        if self._last_t is not None and t_s <= self._last_t:
            return
        self._check_rates(speed_pct, rotation_pct, t_s)
        rates = (speed_pct, rotation_pct) if self.rates_alive else self._model_at(t_s)
        if self._last_t is None or t_s - self._last_t > cfg.max_packet_gap_s:
            start = self._track[-1][1] if self._track else (0.0, 0.0, 0.0)
            self._track.clear()
            self._track.append((t_s, start))
            self._last_t, self._rates = t_s, rates
            self._read_cells(azimuth_deg, path_count, angle_count, 0.0, 0.0)
            self._heading.clamp()
            self._path.clamp()
            return
        dt = t_s - self._last_t
        mid_v = (self._rates[0] + rates[0]) / 2 * cfg.cm_s_per_pct
        mid_w = (self._rates[1] + rates[1]) / 2 * cfg.rad_s_per_pct
        d_path, d_heading = mid_v * dt, mid_w * dt
        path0, heading0 = self._path.value, self._heading.value
        self._path.advance(d_path)
        self._heading.advance(math.degrees(d_heading))
        units = self._read_cells(
            azimuth_deg, path_count, angle_count, d_path, math.degrees(d_heading)
        )
        used_h = self._heading.clamp()
        used_p = self._path.clamp()
        if used_p and units is not None:
            self._learn_gain(units, (self._rates[0] + rates[0]) / 2, dt)
        ds = self._path.value - path0
        dth = math.radians(self._heading.value - heading0)
        x, y, th = self._track[-1][1]
        mid = th + dth / 2
        chord = ds * (math.sin(dth / 2) / (dth / 2) if abs(dth) > 1e-9 else 1.0)
        self._track.append((t_s, (x + chord * math.cos(mid), y + chord * math.sin(mid), th + dth)))
        self._last_t, self._rates = t_s, rates
        names = []
        if "0" in used_h.split(","):
            names.append("angle counter")
        if "1" in used_h.split(","):
            names.append("azimuth")
        if used_p:
            names.append("path counter")
        names.append("reported rates" if self.rates_alive else "command model")
        self.sources = " + ".join(names)

    def _learn_gain(self, counter_units: int, mid_pct: float, dt_s: float) -> None:
        """One packet's path-counter travel against the travel its % gives."""
        cfg = self.config
        if not cfg.learn_speed_gain:
            return
        keep = math.exp(-dt_s / max(cfg.speed_gain_memory_s, 1e-3))
        self._gain_counter_cm *= keep
        self._gain_rate_cm *= keep
        if abs(mid_pct) < cfg.speed_gain_min_pct:
            return
        sign = 1.0 if mid_pct > 0 else -1.0
        sig = self.path_counter
        self._gain_counter_cm += sign * sig.sign * counter_units * sig.step
        self._gain_rate_cm += abs(mid_pct) * cfg.cm_s_per_pct * dt_s
        if self._gain_rate_cm < cfg.speed_gain_min_cm:
            return
        gain = self._gain_counter_cm / self._gain_rate_cm
        lo, hi = cfg.speed_gain_limits
        if lo <= gain <= hi:
            self.speed_gain = gain

    def _check_rates(self, speed_pct: float, rotation_pct: float, t_s: float) -> None:
        cfg = self.config
        commanded = max(abs(self._command[0]), abs(self._command[1]))
        if speed_pct or rotation_pct:
            self._zero_since, self.rates_alive = None, True
        elif commanded >= cfg.rates_dead_command_pct:
            if self._zero_since is None:
                self._zero_since = t_s
            elif t_s - self._zero_since > cfg.rates_dead_after_s:
                self.rates_alive = False
        else:
            self._zero_since = None

    def _read_cells(
        self, azimuth_deg, path_count, angle_count, d_path, d_heading_deg
    ) -> int | None:
        """Read the packet's cells; returns the path counter's change (None: no counter)."""
        cfg = self.config
        motion_deg = d_heading_deg
        moved = {}
        if angle_count is not None:
            moved["angle"] = self.angle_counter.observe(int(angle_count))
        if azimuth_deg is not None:
            moved["azimuth"] = self.azimuth.observe(round(azimuth_deg / cfg.azimuth_deg_per_unit))
        # Each heading signal is checked against the larger of the rate integral and
        # the other signal's movement, so a frozen azimuth is caught even when the
        # rotation is too slow for the rate field to show.
        for name, sig, other in (
            ("angle", self.angle_counter, "azimuth"),
            ("azimuth", self.azimuth, "angle"),
        ):
            if name not in moved:
                continue
            ref = motion_deg
            if moved.get(other):
                o = self.azimuth if other == "azimuth" else self.angle_counter
                if o.alive:
                    ref_other = moved[other] * o.step * o.sign
                    ref = ref_other if abs(ref_other) > abs(ref) else ref
            rate = motion_deg if self.rates_alive else 0.0
            sig.learn(moved[name], rate, ref, cfg.dead_after_cells)
        if path_count is not None:
            delta = self.path_counter.observe(int(path_count))
            rate = d_path if self.rates_alive else 0.0
            self.path_counter.learn(delta, rate, d_path, cfg.dead_after_cells)
            return delta
        return None

    # -- poses ------------------------------------------------------------------

    @property
    def started(self) -> bool:
        return bool(self._track)

    def coast(self, t_s: float) -> None:
        """No status from this robot: advance the track by the commanded motion alone."""
        if not self._track:
            self._track.append((t_s, (0.0, 0.0, 0.0)))
            self._last_t, self._rates = t_s, self._model_at(t_s)
            return
        if t_s <= self._track[-1][0]:
            return
        pose = self.pose_at(t_s)
        self._track.append((t_s, pose))
        self._last_t, self._rates = t_s, self._model_at(t_s)
        self.sources = "command model (no status)"

    def pose_at(self, t_s: float, hold_after_s: float | None = None) -> State:
        """The dead-reckoned pose at ``t_s``: interpolated, or extrapolated by the command.

        Past the last packet the rates relax toward the command; past
        ``hold_after_s`` (a look-ahead) they are held, so a prediction does not
        assume a command this robot has not been sent yet.
        """
        if not self._track:
            return (0.0, 0.0, 0.0)
        t_last, last = self._track[-1]
        if t_s >= t_last:
            if hold_after_s is None or t_s <= hold_after_s:
                return compose(last, self._extrapolate(t_s - t_last))
            until = max(hold_after_s - t_last, 0.0)
            pose = compose(last, self._extrapolate(until))
            v, w = self._rates_after(until)
            return compose(pose, _arc(v, w, t_s - t_last - until))
        track = list(self._track)
        for (t0, p0), (t1, p1) in zip(track[-2::-1], track[:0:-1], strict=True):
            if t0 <= t_s <= t1:
                f = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
                return tuple(a + f * (b - a) for a, b in zip(p0, p1, strict=True))  # type: ignore[return-value]
        return self._track[0][1]

    def _rates_after(self, dt_s: float) -> tuple[float, float]:
        """(cm/s, rad/s) ``dt_s`` after the last packet."""
        cfg = self.config
        v, w = self._lag(self._rates, self._command, dt_s)
        return v * cfg.cm_s_per_pct, w * cfg.rad_s_per_pct

    def _extrapolate(self, dt_s: float) -> State:
        """Motion over ``dt_s`` after the last packet: its rates relaxing to the command."""
        cfg = self.config
        if dt_s <= 0:
            return (0.0, 0.0, 0.0)
        tau = max(cfg.command_lag_s, 1e-3)
        k = tau * (1.0 - math.exp(-dt_s / tau))
        cmd = self._command
        dist_pct = cmd[0] * dt_s + (self._rates[0] - cmd[0]) * k
        turn_pct = cmd[1] * dt_s + (self._rates[1] - cmd[1]) * k
        return _arc(dist_pct * cfg.cm_s_per_pct, turn_pct * cfg.rad_s_per_pct, 1.0)


def _arc(v: float, w: float, dt_s: float) -> State:
    """The motion of a constant (v, w) over ``dt_s``."""
    if dt_s <= 0:
        return (0.0, 0.0, 0.0)
    ds, dth = v * dt_s, w * dt_s
    chord = ds * (math.sin(dth / 2) / (dth / 2) if abs(dth) > 1e-9 else 1.0)
    return (chord * math.cos(dth / 2), chord * math.sin(dth / 2), dth)

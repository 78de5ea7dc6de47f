"""The control loop: the only writer of commands to robots.

One thread at a fixed rate (default 5 Hz, as the thesis) — or stepped by a
virtual clock for batch runs — that reads the joystick, sends the leader's
``move``, runs the formation controller for each follower, keeps every robot
under its 1 s watchdog, applies the operator's intents, and publishes an
immutable :class:`LoopSnapshot` for the UI and the recorder.

Safety rules, in the order the code applies them:

* Every step sends every reachable robot a command: a fresh ``move`` or ``stop``.
* A follower whose telemetry is older than ``stale_after_s`` (0.5 s), or whose
  link is down, breaks the formation: every robot is stopped and stays
  stopped until the operator picks a formation again (or turns it off).
* After any stop — Space, a failsafe, an error, turn-off — the leader moves
  again only once the joystick has come back to neutral.
* In formation, the governor shapes the leader's command to what the
  followers can hold (:mod:`emir_console.controllers.governor`).
* Last before a command is sent, the guard vetoes what each robot's raw
  rangers say is unsafe, whatever the controller or the estimate believes
  (:mod:`emir_console.controllers.guard`); a follower's readings also guard
  its predecessor's motion toward it.
* Stop, exit and any exception in a step send ``stop`` to every robot.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import statistics
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from emir_console import protocol
from emir_console.calibration import RobotCalibration
from emir_console.controllers.governor import (
    FollowerState,
    Governor,
    GovernorConfig,
    link_rotation_pct,
)
from emir_console.controllers.guard import Guard, GuardConfig, GuardResult, overtake_limit
from emir_console.formation import (
    Controller,
    ControlState,
    ControlTerms,
    FollowerCommand,
    FollowerInputs,
    FormationMode,
    SensorPairs,
    make_controller,
)
from emir_console.intents import (
    Beep,
    Intent,
    SetController,
    SetControllerConfig,
    SetFormation,
    SetTurnLimit,
    StopAll,
    TurnOff,
)
from emir_console.joystick import JoystickReading, JoystickSource, LeaderMapping
from emir_console.link import LinkState, LinkStats
from emir_console.metrics import RunFigures
from emir_console.protocol import Telemetry
from emir_console.snapshot import (
    BATTERY_CRITICAL_V,
    BATTERY_CUTOUT_V,
    BATTERY_WARNING_V,
    STALE_AFTER_S,
    Event,
    LoopSnapshot,
    RobotView,
    battery_band,
    guard_event_message,
)

__all__ = [
    "BATTERY_CRITICAL_V",
    "BATTERY_WARNING_V",
    "Beep",
    "ControlLoop",
    "Event",
    "Intent",
    "LoopConfig",
    "LoopSnapshot",
    "RobotView",
    "SetController",
    "SetControllerConfig",
    "SetFormation",
    "SetTurnLimit",
    "StopAll",
    "TurnOff",
]

NEUTRAL_PCT = 5
"""A stick within this of the centre counts as neutral (for re-arming)."""
GUARD_EVENT_GAP_S = 2.0
"""The guard's activations on one robot are reported as an event at most this often
(every activation is in the snapshot and the log)."""


class Link(Protocol):
    """What the loop needs of a robot link (RobotLink and the simulator's VirtualLink)."""

    name: str

    def send(self, packet: bytes) -> bool: ...

    def latest(self) -> tuple[Telemetry, float] | None: ...

    def stats(self) -> LinkStats: ...

    @property
    def state(self) -> LinkState: ...


# ---------------------------------------------------------------- loop


@dataclass
class LoopConfig:
    rate_hz: float = 5.0
    stale_after_s: float = STALE_AFTER_S
    controller: str = "default"
    formation: FormationMode = FormationMode.OFF
    mapping: LeaderMapping = field(default_factory=LeaderMapping)
    flip_rotation: Sequence[str] = ()
    """Names of robots whose firmware turns the other way (r is negated on send)."""
    start_armed: bool = False
    """True for scripted runs: the script is the operator's explicit action."""
    guard: bool = True
    """The raw-reading guard under every controller (off only to measure a bare controller)."""
    governor: bool = True
    """Shape the leader's command to what the followers can hold (formation on only)."""
    guard_config: GuardConfig = field(default_factory=GuardConfig)
    governor_config: GovernorConfig = field(default_factory=GovernorConfig)
    sensors: SensorPairs = field(default_factory=SensorPairs)
    """Which ranger pair each formation follows with (the guard's blind timers watch it)."""
    calibration: Mapping[str, RobotCalibration] = field(default_factory=dict)
    """Per robot: its rangers' corrections, applied to every status before the
    controllers, the guard and the figures see it (none: the readings as sent)."""


class ControlLoop:
    """The formation control loop for a leader (first link) and its followers."""

    def __init__(
        self,
        links: Sequence[Link],
        joystick: JoystickSource,
        config: LoopConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        controller_configs: dict[str, object] | None = None,
    ) -> None:
        if not links:
            raise ValueError("the control loop needs at least one robot")
        self.links = list(links)
        self.joystick = joystick
        self.config = config or LoopConfig()
        if self.config.rate_hz <= 0:
            raise ValueError(f"rate {self.config.rate_hz} Hz must be above 0")
        self.clock = clock
        self._controller_configs = dict(controller_configs or {})
        self._controller_name = self.config.controller
        self._controllers: list[Controller] = [self._make() for _ in self.links[1:]]
        self._formation = self.config.formation
        self._mapping = self.config.mapping
        self._broken: str | None = None
        self._armed = self.config.start_armed
        self._intents: deque[Intent] = deque()
        self._intent_lock = threading.Lock()
        self._events: deque[Event] = deque(maxlen=50)
        self._event_count = 0
        self._battery_state = {link.name: "ok" for link in self.links}
        self._last_arrival: dict[str, float | None] = {link.name: None for link in self.links}
        self._last_step_s: float | None = None
        self._periods: deque[float] = deque(maxlen=50)
        self._guards = [Guard(self.config.guard_config) for _ in self.links]
        self._guard_was: list[tuple[str, ...]] = [() for _ in self.links]
        self._guard_event_s = [float("-inf") for _ in self.links]
        self._governor = Governor(self.config.governor_config)
        self._follower_states: list[FollowerState] = []
        self._placing: tuple[str, ...] = ()
        """Followers on a planned move to their place after a switch, at the last step."""
        self._leader_unseen = False
        """The leader's telemetry was stale at the last step (its event went out)."""
        self._seq = 0
        self._error: str | None = None
        self._listeners: list[Callable[[LoopSnapshot], None]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._run_lock = threading.Lock()
        self._run_thread: threading.Thread | None = None
        """The thread executing :meth:`run` (its own, or a host's worker thread)."""
        self._finished = threading.Event()
        self._started = False
        self.snapshot: LoopSnapshot | None = None
        """The newest snapshot (replaced atomically each step)."""
        self.guard_steps: dict[str, int] = {link.name: 0 for link in self.links}
        """Per robot: steps in which the guard changed the command it was sent."""
        self.governor_steps: dict[str, int] = {}
        """Per kind of shaping (turn, spin, speed, …): steps in which the governor acted."""
        self.disarm_listeners: list[Callable[[], None]] = []
        """Called on every disarm (a latched keyboard set-point zeroes itself)."""
        self._calibrated = frozenset(
            name for name, c in self.config.calibration.items() if not c.identity
        )
        """Robots whose readings the loop corrects (their panels say so)."""
        self.figures = RunFigures(
            [link.name for link in self.links],
            self.config.calibration,
            self.config.sensors,
            lock=threading.Lock(),
            flip_rotation=self.config.flip_rotation,
        )
        """The measured formation figures, fed every status packet while the formation is on."""
        for link in self.links:
            add_listener = getattr(link, "add_listener", None)
            if add_listener is not None:
                add_listener(self._figures_listener(link.name))

    def _figures_listener(self, name: str) -> Callable[[object, float], None]:
        def listen(frame: object, _t_s: float) -> None:
            # The formation as last published, as a log's reader sees it: a replay of
            # the log gives the same figures.
            snap = self.snapshot
            if isinstance(frame, Telemetry):
                formation = FormationMode.OFF if snap is None else snap.formation
                broken = snap is not None and snap.broken is not None
                moving = snap is not None and any(
                    view.name == name
                    and view.terms is not None
                    and view.terms.state is ControlState.MOVING
                    for view in snap.robots
                )
                self.figures.add_status(name, frame, formation, broken, moving)

        return listen

    # ---------------------------------------------------------------- API

    def post(self, intent: Intent) -> None:
        """Queue an operator intent (thread-safe); applied at the next step."""
        with self._intent_lock:
            self._intents.append(intent)

    def add_listener(self, listener: Callable[[LoopSnapshot], None]) -> None:
        """Called with every snapshot from the loop's thread (keep it quick)."""
        self._listeners.append(listener)

    @property
    def controller_name(self) -> str:
        """The controller in use now."""
        return self._controller_name

    def controller_config(self, name: str) -> object | None:
        """The config given for controller ``name`` (None: its defaults)."""
        config = self._controller_configs.get(name)
        if config is None and name == self._controller_name and self._controllers:
            config = getattr(self._controllers[0], "config", None)
        return config

    @property
    def period_s(self) -> float:
        return 1.0 / self.config.rate_hz

    @property
    def started(self) -> bool:
        """True once :meth:`start` or :meth:`run` was called (a loop runs once)."""
        return self._started

    @property
    def running(self) -> bool:
        """True while :meth:`run` is stepping, in whichever thread runs it."""
        return self._started and not self._finished.is_set()

    def start(self) -> ControlLoop:
        """Run the loop in its own daemon thread, paced by ``clock``.

        A host with its own thread management (the console's Textual worker)
        calls :meth:`run` in a thread of its own instead.
        """
        self._started = True
        self._thread = threading.Thread(target=self.run, name="control-loop", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask :meth:`run` to end after the current step (returns at once)."""
        self._stop.set()

    def stop(self, timeout_s: float = 2.0) -> bool:
        """End the loop and wait for its thread; every robot is sent ``stop``.

        Returns False if the loop's thread did not end within ``timeout_s``
        (the robots are sent stop all the same).
        """
        self._stop.set()
        ended = True
        if self._started and self._run_thread is not threading.current_thread():
            ended = self._finished.wait(timeout=timeout_s)
        self.stop_all_robots()
        return ended

    def run(self) -> None:
        """The loop's body: steps at the configured rate until :meth:`stop`.

        Every robot is sent stop on the way out, however the loop ends (an
        exception escaping here still stops them, then propagates to the host).
        """
        if not self._run_lock.acquire(blocking=False):
            raise RuntimeError("this control loop is already running")
        self._started = True
        self._run_thread = threading.current_thread()
        try:
            next_s = self.clock()
            while not self._stop.is_set():
                self.step_safely(self.clock())
                next_s += self.period_s
                now = self.clock()
                if next_s < now - self.period_s:
                    next_s = now  # fell far behind (machine stalled): do not burst
                self._stop.wait(max(0.0, next_s - now))
        finally:
            self.stop_all_robots()
            self._finished.set()

    def stop_all_robots(self) -> None:
        """Send ``stop`` to every robot (twice: the radio may lose one)."""
        for _ in range(2):
            for link in self.links:
                # One broken link must not keep the others moving.
                with contextlib.suppress(Exception):
                    link.send(protocol.stop())

    def step_safely(self, now_s: float) -> LoopSnapshot | None:
        """One step; an exception stops every robot and latches a halt."""
        try:
            return self.step(now_s)
        except Exception as exc:
            self.stop_all_robots()
            self._error = f"{type(exc).__name__}: {exc}"
            self._broken = f"internal error, robots stopped: {self._error}"
            self._disarm()
            self._event(now_s, "error", self._broken)
            self._event(now_s, "error", traceback.format_exc(limit=3).strip().splitlines()[-1])
            return None

    # ---------------------------------------------------------------- step

    def step(self, now_s: float) -> LoopSnapshot:
        """One control step at time ``now_s``: read, decide, send, publish."""
        if self._last_step_s is not None:
            self._periods.append(now_s - self._last_step_s)
        dt_s = self.period_s if self._last_step_s is None else now_s - self._last_step_s
        self._last_step_s = now_s
        self._apply_intents(now_s)

        reading = self.joystick.read(now_s)
        if not self._armed and _neutral(reading):
            self._armed = True
        stats = [link.stats() for link in self.links]
        latest = [link.latest() for link in self.links]
        telemetry = [
            None if lt is None else self._oriented(i, lt[0]) for i, lt in enumerate(latest)
        ]
        ages = [None if lt is None else max(0.0, now_s - lt[1]) for lt in latest]
        fresh = []
        for link, lt in zip(self.links, latest, strict=True):
            arrival = None if lt is None else lt[1]
            fresh.append(arrival is not None and arrival != self._last_arrival[link.name])
            self._last_arrival[link.name] = arrival
        self._check_batteries(now_s, telemetry)

        formation_on = self._formation is not FormationMode.OFF
        holding = None
        if formation_on and self._broken is None:
            missing = [link.name for link, age in zip(self.links, ages, strict=True) if age is None]
            if missing:
                # Not a fault yet: a robot that never spoke is waited for, not driven.
                holding = f"waiting for the first telemetry from {', '.join(missing)}"
            else:
                problem = self._formation_problem(stats, ages)
                if problem is not None:
                    self._break(now_s, problem)
        halted = self._broken is not None or holding is not None

        # Leader.
        leader_cmd = self._mapping.command(reading)
        leader_age = ages[0]
        leader_ok = (
            stats[0].connected
            and leader_age is not None
            and leader_age <= self.config.stale_after_s
        )
        if not leader_ok:
            # A robot we cannot see is not driven, formation or not.
            name = self.links[0].name
            if not stats[0].connected:
                why = f"{name}'s link is {stats[0].state}"
            elif leader_age is None:
                why = f"waiting for the first telemetry from {name}"
            else:
                why = f"{name}'s telemetry is {leader_age:.1f} s old"
            holding = holding or f"{why}: leader stopped"
            if leader_age is not None and not self._leader_unseen:
                self._event(now_s, "error", f"{why}: leader stopped")  # once an outage
            if self._armed and leader_age is not None and not _neutral(reading):
                self._disarm()  # when it is back, driving resumes only from neutral
        # (At neutral there is nothing to disarm: disarmed there, the next step re-armed
        # it, and the event went out again every other step, the age counting up.)
        self._leader_unseen = not leader_ok and leader_age is not None
        drive = self._armed and not halted and leader_ok
        leader_request = leader_cmd if drive else (0, 0)
        governed = self._governor.step(
            leader_request,
            dt_s,
            self._formation,
            self._follower_states if formation_on else (),
            envelope=self.config.governor,
        )
        if not drive:
            self._governor.reset()
            governed = dataclasses.replace(
                governed, speed_pct=0, rotation_pct=0, notes=(), turn_added_pct=0
            )
        for kind in dict.fromkeys(governed.kinds):
            self.governor_steps[kind] = self.governor_steps.get(kind, 0) + 1
        governed_cmd = (governed.speed_pct, governed.rotation_pct)
        guarded = self._guarded(0, now_s, telemetry, fresh, governed_cmd, None)
        leader_cmd = (guarded.speed_pct, guarded.rotation_pct)
        # The re-centring turn the first follower asked for, as the leader was sent it: a
        # guard that changed the leader's turn took it out, one that only slowed it did not
        # (backing up, the leader's rear ranger slows it for its follower at times).
        turn_added = governed.turn_added_pct if leader_cmd[1] == governed_cmd[1] else 0
        requested: list[tuple[int, int] | None] = [governed_cmd if governed_cmd != (0, 0) else None]
        guard_actions: list[tuple[str, ...]] = [guarded.actions]
        commands: list[tuple[int, int] | None] = [leader_cmd if leader_cmd != (0, 0) else None]
        terms: list[ControlTerms | None] = [None]
        shaped_for: dict[int, str] = {}

        # Followers: robot k follows robot k-1.
        states: list[FollowerState] = []
        pair = None if not formation_on else self.config.sensors.pair(self._formation)
        for k, controller in enumerate(self._controllers, start=1):
            name = self.links[k].name
            if formation_on and not halted:
                predecessor = commands[k - 1] or (0, 0)
                result: FollowerCommand = controller.step(
                    FollowerInputs(
                        now_s=now_s,
                        dt_s=dt_s,
                        mode=self._formation,
                        telemetry=telemetry[k],
                        telemetry_age_s=ages[k] if ages[k] is not None else float("inf"),
                        telemetry_fresh=fresh[k],
                        leader_command=predecessor,
                        leader_telemetry=telemetry[k - 1],
                        joystick_y=predecessor[0],
                        leader_telemetry_age_s=ages[k - 1],
                        head_command=None if k == 1 else (commands[0] or (0, 0)),
                        rangers_calibrated=self.links[k].name in self._calibrated,
                        leader_turn_added_pct=turn_added if k == 1 else 0,
                        successors=len(self.links) - 1 - k,
                    )
                )
                if result.notice:
                    ahead = self.links[k - 1].name
                    level = result.notice_level
                    self._event(now_s, level, f"{name} (on {ahead}): {result.notice}")
                cmd = (result.speed_pct, result.rotation_pct)
                drive_cmd = cmd
                if k + 1 < len(self.links) and self.config.governor:
                    # It leads the next follower: its turn is shaped for that one.
                    rotation, shaped = link_rotation_pct(
                        cmd, self._formation, self._governor.config
                    )
                    if shaped is not None:
                        drive_cmd = (cmd[0], rotation)
                        shaped_for[k] = f"{shaped} for {self.links[k + 1].name}"
                overtake = None
                if self._formation is FormationMode.BEHIND and self.config.guard:
                    bounded, overtake = overtake_limit(
                        drive_cmd[0], predecessor[0], telemetry[k], pair,
                        self.config.guard_config,
                    )  # fmt: skip
                    drive_cmd = (bounded, drive_cmd[1])
                check = self._guarded(
                    k, now_s, telemetry, fresh, drive_cmd, pair,
                    (overtake,) if overtake else (), planned_move=result.moving_to_place,
                )  # fmt: skip
                held = "; ".join(check.actions) if check.holds_formation else None
                states.append(
                    FollowerState(
                        name,
                        result.leader_speed_scale,
                        # Only the first follower's predecessor is the leader, whose turn
                        # the loop can ease; a later follower's predecessor is a follower.
                        result.leader_turn_scale if k == 1 else 1.0,
                        held,
                        turn_add_pct=result.leader_turn_add_pct if k == 1 else 0.0,
                    )
                )
                requested.append(cmd if cmd != (0, 0) else None)
                guarded_cmd = (check.speed_pct, check.rotation_pct)
                commands.append(guarded_cmd if guarded_cmd != (0, 0) else None)
                guard_actions.append(check.actions)
                terms.append(result.terms)
            else:
                controller.reset()
                # Stopped, but its guard keeps reading (a fold-back latch must not be
                # forgotten while the formation is off).
                self._guarded(k, now_s, telemetry, fresh, (0, 0), None)
                requested.append(None)
                commands.append(None)
                guard_actions.append(())
                terms.append(None)
        self._follower_states = states
        self._end_of_move(now_s, terms, reading)
        if shaped_for:
            self.governor_steps["link"] = self.governor_steps.get("link", 0) + 1

        sent = [self._send(i, cmd) for i, cmd in enumerate(commands)]
        robots = tuple(
            RobotView(
                name=link.name,
                role="leader" if i == 0 else f"follower {i}",
                link=stats[i],
                telemetry=telemetry[i],
                telemetry_age_s=ages[i],
                command=commands[i],
                sent=sent[i],
                terms=terms[i],
                battery=self._battery_state[link.name],
                requested=requested[i],
                guard=guard_actions[i],
                shaped=shaped_for.get(i),
                measured=self.figures.view(link.name) if formation_on else None,
                calibrated=link.name in self._calibrated,
            )
            for i, link in enumerate(self.links)
        )
        periods = list(self._periods)
        self._seq += 1
        return self._publish(
            LoopSnapshot(
                t_s=now_s,
                seq=self._seq,
                formation=self._formation,
                controller=self._controller_name,
                broken=self._broken,
                holding=holding,
                armed=self._armed,
                joystick=reading,
                leader_command=leader_cmd,
                robots=robots,
                rate_hz=self.config.rate_hz,
                period_s=statistics.fmean(periods) if periods else None,
                jitter_s=statistics.pstdev(periods) if len(periods) > 1 else None,
                turn_limit_pct=self._mapping.turn_limit_pct,
                leader_request=leader_request,
                governor=tuple(text for _, text in governed.notes),
                events=tuple(self._events),
                error=self._error,
            )
        )

    # ---------------------------------------------------------------- parts

    def _make(self) -> Controller:
        return make_controller(
            self._controller_name, self._controller_configs.get(self._controller_name)
        )

    def _guarded(
        self,
        index: int,
        now_s: float,
        telemetry: list[Telemetry | None],
        fresh: list[bool],
        command: tuple[int, int],
        pair: tuple[int, int] | None,
        prior: tuple[str, ...] = (),
        planned_move: bool = False,
    ) -> GuardResult:
        """``command`` for robot ``index`` after the guard; counts and reports activations
        (``prior``: what the loop's own rules already did to it, e.g. no overtaking;
        ``planned_move``: a follower's move to its place, see Guard.step)."""
        guard = self._guards[index]
        result = guard.step(now_s, telemetry[index], fresh[index], command, pair, planned_move)
        if not self.config.guard:
            return GuardResult(command[0], command[1])
        result = self._successor_veto(index, telemetry, result)
        if prior:
            result = GuardResult(
                result.speed_pct, result.rotation_pct, (*prior, *result.actions),
                result.holds_formation,
            )  # fmt: skip
        name = self.links[index].name
        if result.active:
            self.guard_steps[name] += 1
            # One event when the guard starts acting, not one per step of a flicker.
            quiet = now_s - self._guard_event_s[index] >= GUARD_EVENT_GAP_S
            if not self._guard_was[index] and quiet:
                self._event(now_s, "warning", guard_event_message(name, result.actions))
                self._guard_event_s[index] = now_s
        self._guard_was[index] = result.actions
        return result

    def _successor_veto(
        self, index: int, telemetry: list[Telemetry | None], result: GuardResult
    ) -> GuardResult:
        """No motion of robot ``index`` toward its follower, which reads it too near.

        Behind, a predecessor backing up (or spinning, which swings its rear
        corners) moves into the robot behind it; beside, a left turn swings its
        nose into the follower on its left, where it has no rangers of its own,
        and driving on runs into a follower whose nose is angled across its path.
        """
        if self._formation is FormationMode.OFF or index + 1 >= len(self.links):
            return result
        pair = self.config.sensors.pair(self._formation)
        why = self._guards[index + 1].successor_near(telemetry[index + 1], pair)
        if why is None:
            return result
        speed, rotation = result.speed_pct, result.rotation_pct
        follower = self.links[index + 1].name
        swing = self.config.guard_config.swing_speed_pct
        if self._formation is FormationMode.BEHIND:
            if speed < 0:
                speed = 0
            if rotation and abs(speed) <= swing:
                rotation = 0
        else:
            if rotation > 0:
                rotation = 0
            if speed > 0 and self._nose_across(telemetry[index + 1], pair):
                speed = 0
        if (speed, rotation) == (result.speed_pct, result.rotation_pct):
            return result
        action = f"nothing toward {follower}: its {why}"
        return GuardResult(speed, rotation, (*result.actions, action), result.holds_formation)

    def _nose_across(self, follower: Telemetry | None, pair: tuple[int, int]) -> bool:
        """Beside: the follower's front ranger of the pair reads the leader near, and
        clearly nearer than its rear one. Its nose is angled in, across the leader's
        path (the thesis controller turned followers there), and the leader driving on
        runs into it: its front-left corner ranger, in fold-back there, cannot say so."""
        if follower is None:
            return False
        cfg = self.config.guard_config
        front, rear = (follower.distances_cm[i] for i in pair)
        if not 0 < front <= cfg.fold_cm:
            return False
        return not 0 < rear <= cfg.range_max_cm or rear - front >= cfg.converge_cm

    def _oriented(self, index: int, t: Telemetry) -> Telemetry:
        """A robot's status as the controllers use it: calibrated, and turned back if flipped."""
        calibration = self.config.calibration.get(self.links[index].name)
        if calibration is not None:
            t = calibration.correct(t)
        if self.links[index].name in self.config.flip_rotation:
            # Everything that turns with the robot turns the other way in its reports.
            return dataclasses.replace(
                t,
                rotation_pct=-t.rotation_pct,
                azimuth_deg=(360.0 - t.azimuth_deg) % 360.0,
                angle_deg=None if t.angle_deg is None else -t.angle_deg,
                angle_count=None if t.angle_count is None else -t.angle_count,
            )
        return t

    def _send(self, index: int, cmd: tuple[int, int] | None) -> bool:
        link = self.links[index]
        if cmd is None:
            return link.send(protocol.stop())
        v, r = cmd
        if link.name in self.config.flip_rotation:
            r = -r
        return link.send(protocol.move(max(-100, min(100, v)), max(-100, min(100, r))))

    def _formation_problem(self, stats: list[LinkStats], ages: list[float | None]) -> str | None:
        for i, (s, age) in enumerate(zip(stats, ages, strict=True)):
            name = self.links[i].name
            if not s.connected:
                return f"{name}'s link is {s.state}"
            if age > self.config.stale_after_s:
                return (
                    f"{name}'s telemetry is {age:.1f} s old (limit {self.config.stale_after_s} s)"
                )
        return None

    def _break(self, now_s: float, problem: str) -> None:
        self._broken = f"formation broken: {problem}; robots stopped"
        self._disarm()
        self._event(now_s, "error", self._broken + " — press b/n to retry or o for off")

    def _check_batteries(self, now_s: float, telemetry: list[Telemetry | None]) -> None:
        for link, t in zip(self.links, telemetry, strict=True):
            if t is None:
                continue
            state = battery_band(t.battery_v)
            if state != self._battery_state[link.name] and state != "ok":
                self._event(
                    now_s,
                    "error" if state == "critical" else "warning",
                    f"{link.name}'s battery is {t.battery_v:.1f} V"
                    + (
                        f": it cuts out at {BATTERY_CUTOUT_V:g} V, stop and charge"
                        if state == "critical"
                        else ""
                    ),
                )
            self._battery_state[link.name] = state

    def _apply_intents(self, now_s: float) -> None:
        with self._intent_lock:
            intents = list(self._intents)
            self._intents.clear()
        for intent in intents:
            self._apply(now_s, intent)

    def _apply(self, now_s: float, intent: Intent) -> None:
        if isinstance(intent, SetFormation):
            # Straight from one formation to the other, the controllers were stepped all
            # along: they may keep what still holds (where the robots are).
            direct = (
                self._broken is None
                and FormationMode.OFF not in (self._formation, intent.mode)
                and intent.mode is not self._formation
            )
            if self._broken is not None:
                self._disarm()  # re-arming a broken formation starts from a neutral stick
            self._formation = intent.mode
            self._broken = None
            for controller in self._controllers:
                if direct:
                    controller.switch_formation()
                else:
                    controller.reset()
            self._governor.reset()
            # A formation (re)started holds the leader until each follower has answered
            # in it (the governor steps the leader first, on the last answers).
            self._follower_states = (
                [FollowerState(link.name, speed_scale=0.0) for link in self.links[1:]]
                if intent.mode is not FormationMode.OFF
                else []
            )
            self._event(now_s, "info", f"formation {intent.mode}")
        elif isinstance(intent, SetController):
            make_controller(intent.name)  # validates the name before switching
            self._controller_name = intent.name
            self._controllers = [self._make() for _ in self.links[1:]]
            self._event(now_s, "info", f"controller {intent.name}")
        elif isinstance(intent, SetControllerConfig):
            self._controller_configs[intent.name] = intent.config
            if intent.name == self._controller_name:
                self._controllers = [self._make() for _ in self.links[1:]]
            self._event(now_s, "info", f"new gains for {intent.name}")
        elif isinstance(intent, SetTurnLimit):
            pct = intent.turn_limit_pct
            if not (isinstance(pct, int | float) and math.isfinite(pct) and 0 < pct <= 100):
                self._event(
                    now_s, "error", f"turn limit {pct!r} refused: give 1..100 %; it stays "
                    f"{self._mapping.turn_limit_pct:g} %",
                )  # fmt: skip
                return
            self._mapping = dataclasses.replace(self._mapping, turn_limit_pct=pct)
            self._event(now_s, "info", f"turn limit {pct:g} %")
        elif isinstance(intent, Beep):
            for link in self.links:
                link.send(protocol.beep(intent.duration_ds))
        elif isinstance(intent, StopAll):
            self.stop_all_robots()
            self._formation = FormationMode.OFF
            self._broken = None
            self._disarm()
            self._event(now_s, "warning", f"all robots stopped ({intent.reason}); formation off")
        elif isinstance(intent, TurnOff):
            self.stop_all_robots()
            for link in self.links:
                link.send(protocol.turn_off())
            self._formation = FormationMode.OFF
            self._disarm()
            self._event(now_s, "warning", "turn-off sent to every robot")

    def _end_of_move(
        self, now_s: float, terms: list[ControlTerms | None], reading: JoystickReading | None
    ) -> None:
        """A switch's planned move holds the leader for up to 45 s (about 25 s at 30 %);
        when the last follower's move ends, a leader still asked to drive does not drive
        off on that old request: it waits for the operator to act, as after a stop (the
        stick to neutral; the keys' set-point is zeroed)."""
        placing = tuple(
            self.links[k].name
            for k, t in enumerate(terms)
            if k > 0 and t is not None and t.state is ControlState.MOVING
        )
        was, self._placing = self._placing, placing
        if was and not placing and self._armed and not _neutral(reading):
            self._disarm()
            self._event(
                now_s,
                "warning",
                f"the switch's move is over for {', '.join(was)}: the leader waits for "
                "you (stick to neutral, or a drive key, then drive on)",
            )

    def _disarm(self) -> None:
        """The leader stops until the stick is back at neutral; tell the sources."""
        self._armed = False
        for listener in self.disarm_listeners:
            with contextlib.suppress(Exception):
                listener()

    def _event(self, now_s: float, level: str, message: str) -> None:
        self._event_count += 1
        self._events.append(Event(now_s, level, message, self._event_count))

    def _publish(self, snapshot: LoopSnapshot) -> LoopSnapshot:
        """Make ``snapshot`` the current one and hand it to the listeners."""
        self.snapshot = snapshot
        for listener in self._listeners:
            try:
                listener(snapshot)
            except Exception as exc:  # a recorder's failure is reported, not fatal
                self._event(snapshot.t_s, "error", f"snapshot listener failed: {exc}")
        return snapshot


def _neutral(reading: JoystickReading | None) -> bool:
    return reading is None or (abs(reading.x) <= NEUTRAL_PCT and abs(reading.y) <= NEUTRAL_PCT)

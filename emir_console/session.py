"""One console session: the robots' links, the joystick sources, the control loop.

The UI builds a :class:`Session`, starts it, renders ``session.loop.snapshot``
and posts intents to ``session.loop``; on the way out :meth:`Session.shutdown`
stops every robot. With no ports configured the session serves simulated
robots on loopback TCP and connects to them through the same RobotLink code
as real robots.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from emir_console.bus import BusOptions, BusPublisher
from emir_console.calibration import RobotCalibration, calibrations_record
from emir_console.config import default_config_path
from emir_console.control import NEUTRAL_PCT, ControlLoop, LoopConfig, LoopSnapshot, StopAll
from emir_console.formation import FormationMode
from emir_console.joystick import (
    JoystickReading,
    JoystickSource,
    KeyboardJoystick,
    LeaderMapping,
    PhoneJoystick,
)
from emir_console.link import RobotLink
from emir_console.protocol import Frame
from emir_console.record import Recorder


@dataclass
class SessionOptions:
    """What the console runs on; the command line and config file fill it in."""

    ports: dict[str, str] | None = None
    """Robot name → URL, leader first; None serves simulated robots."""
    sim_robots: tuple[str, ...] = ("red", "blue")
    formation: FormationMode = FormationMode.OFF
    controller: str = "default"
    rate_hz: float = 5.0
    mapping: LeaderMapping = field(default_factory=LeaderMapping)
    joystick_url: str | None = None
    gamepad: bool = True
    seed: int = 0
    verify_checksum: bool = True
    controller_configs: dict[str, object] = field(default_factory=dict)
    log_dir: Path = field(default_factory=lambda: Path.cwd() / "runs")
    config_path: Path = field(default_factory=default_config_path)
    """Where "save gains" writes."""
    sim_world: dict[str, object] = field(default_factory=dict)
    flip_rotation: tuple[str, ...] = ()
    """Robots whose firmware turns the other way: r is negated to and from them."""
    calibration: dict[str, RobotCalibration] = field(default_factory=dict)
    """Per robot: its rangers' corrections (the config file's [calibration.NAME])."""
    bus: BusOptions | None = None
    """Publish the fleet on the Zenoh bus (docs/bus.md); None: no bus (the default)."""


class DriveSources:
    """The leader's stick: a gamepad or the phone while off-centre, else the keyboard.

    When another source takes over, the keyboard's latched set-point is
    zeroed, so letting go of the gamepad stops the robot instead of resuming
    an old keyboard speed.
    """

    name = "drive"

    def __init__(self, keyboard: KeyboardJoystick, others: list[JoystickSource]) -> None:
        self.keyboard = keyboard
        self.others = others
        self.active = keyboard.name

    def read(self, now_s: float) -> JoystickReading | None:
        for source in self.others:
            reading = source.read(now_s)
            if reading is not None and (
                abs(reading.x) > NEUTRAL_PCT or abs(reading.y) > NEUTRAL_PCT
            ):
                if self.keyboard.setpoint != (0, 0):
                    self.keyboard.zero()
                self.active = source.name
                return reading
        self.active = self.keyboard.name
        return self.keyboard.read(now_s)


class Session:
    """Links, sources and loop for one run of the console."""

    def __init__(
        self,
        options: SessionOptions,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.options = options
        self.clock = clock
        self.simulated = options.ports is None
        self.server = None
        self.keyboard = KeyboardJoystick()
        self.gamepad = None
        self.phone: PhoneJoystick | None = None
        self.on_gamepad_button: Callable[[str], None] | None = None
        """Called (from the gamepad thread) with a mapped button's action."""
        self.links: list[RobotLink] = []
        self.loop: ControlLoop | None = None
        self.drive: DriveSources | None = None
        self.recorder: Recorder | None = None
        self.bus: BusPublisher | None = None
        """The fleet's publisher on the bus (None: the bus is off)."""
        self._recorder_lock = threading.Lock()
        self._shut = False
        self.app_runs_loop = False
        """True when :meth:`start` left the loop for the app to run (its thread worker)."""

    @property
    def robot_names(self) -> list[str]:
        return list(self.options.ports or self.options.sim_robots)

    def start(self, *, run_loop: bool = True) -> Session:
        """Serve the simulator (if any), open every link, start the sources and the loop.

        With ``run_loop=False`` the loop is built but not run: the console runs
        it in a Textual thread worker (app.py), so that the app sees its state.
        A port that does not exist, or that this user may not open, raises a
        LinkError here, before any UI opens; nothing is left running.
        """
        try:
            self._start(run_loop)
        except BaseException:
            self.shutdown()
            raise
        return self

    def _start(self, run_loop: bool) -> None:
        opts = self.options
        if self.simulated:
            from emir_console.sim.server import serve_in_background
            from emir_console.sim.world import World, WorldConfig, start_placement

            # The robots start placed for the formation asked for, as ``run`` places them:
            # started beside in a column, the follower could never see the leader's flank.
            world_options = {"formation": start_placement(opts.formation), **opts.sim_world}
            world = World(
                WorldConfig(robots=tuple(opts.sim_robots), seed=opts.seed, **world_options)
            )
            self.server = serve_in_background(world)
            urls = self.server.urls
        else:
            assert opts.ports is not None
            urls = opts.ports
        if opts.bus is not None:
            # Before the links, so that the first packets are on the bus too. A bus
            # that cannot listen (the port is taken) fails here, before any UI opens.
            self.bus = BusPublisher(
                opts.bus, on_estop=self._bus_estop, robots=tuple(self.robot_names)
            ).start()
        for name in self.robot_names:
            link = RobotLink(urls[name], name=name, verify_checksum=opts.verify_checksum)
            link.add_listener(self._record_frame(name))
            if self.bus is not None:
                link.add_listener(self.bus.frame_listener(name))
                link.add_send_listener(self.bus.send_listener(name))
            self.links.append(link)
            link.start()
        others: list[JoystickSource] = []
        if opts.gamepad:
            from emir_console.gamepad import Gamepad

            self.gamepad = Gamepad(on_button=self._gamepad_button).start()
            others.append(self.gamepad)
        if opts.joystick_url:
            self.phone = PhoneJoystick(opts.joystick_url, clock=self.clock).start()
            others.append(self.phone)
        self.drive = DriveSources(self.keyboard, others)
        self.loop = ControlLoop(
            self.links,
            self.drive,
            LoopConfig(
                rate_hz=opts.rate_hz,
                controller=opts.controller,
                formation=opts.formation,
                mapping=opts.mapping,
                flip_rotation=opts.flip_rotation,
                calibration=opts.calibration,
            ),
            clock=self.clock,
            controller_configs=opts.controller_configs,
        )
        self.loop.add_listener(self._record_snapshot)
        if self.bus is not None:
            self.loop.add_listener(self.bus.offer_snapshot)
        # After any stop the keyboard's latched set-point is zeroed: driving
        # resumes only from a fresh key press (a gamepad must be centred).
        self.loop.disarm_listeners.append(self.keyboard.zero)
        if run_loop:
            self.loop.start()
        else:
            self.app_runs_loop = True

    def _bus_estop(self, sender: str) -> None:
        """The fleet e-stop, put on the bus by ``sender``: as Space (from Zenoh's thread)."""
        self.keyboard.zero()
        loop = self.loop
        if loop is not None:
            loop.post(StopAll(f"fleet e-stop from {sender} on the bus"))
            loop.stop_all_robots()

    def _gamepad_button(self, action: str) -> None:
        callback = self.on_gamepad_button
        if callback is not None:
            callback(action)

    # ---------------------------------------------------------------- recording

    def _record_frame(self, name: str) -> Callable[[Frame, float], None]:
        def listen(frame: Frame, t_s: float) -> None:
            recorder = self.recorder
            if recorder is not None:
                recorder.frame_listener(name)(frame, t_s)

        return listen

    def _record_snapshot(self, snapshot: LoopSnapshot) -> None:
        recorder = self.recorder
        if recorder is not None:
            recorder.on_snapshot(snapshot)
            server = self.server
            if server is not None:
                # Simulated robots: their true poses too, for the report's tracks.
                with server.lock:
                    poses = [(name, server.world.pose(name)) for name in self.robot_names]
                for name, pose in poses:
                    recorder.pose(
                        snapshot.t_s, name, pose.x_m * 100, pose.y_m * 100, pose.heading_deg
                    )

    def start_recording(self, path: Path | None = None) -> Path:
        """Begin a log (a new file in ``log_dir`` unless given); returns its path."""
        with self._recorder_lock:
            if self.recorder is not None:
                return self.recorder.path
            if path is None:
                stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
                self.options.log_dir.mkdir(parents=True, exist_ok=True)
                path = self.options.log_dir / f"emir-{stamp}.jsonl"
            snap = None if self.loop is None else self.loop.snapshot
            self.recorder = Recorder(
                path,
                self.robot_names,
                source="simulated" if self.simulated else "serial",
                config={
                    "formation": None if snap is None else str(snap.formation),
                    "controller": None if snap is None else snap.controller,
                    "rate_hz": self.options.rate_hz,
                    "turn_gain": self.options.mapping.turn_gain,
                    "turn_limit_pct": self.options.mapping.turn_limit_pct,
                    # A replay corrects the logged raw packets as the loop did.
                    "calibration": calibrations_record(self.options.calibration),
                    # …and turns back the azimuths of robots that turn the other way.
                    "flip_rotation": list(self.options.flip_rotation),
                },
            )
            return path

    def stop_recording(self) -> Path | None:
        with self._recorder_lock:
            recorder, self.recorder = self.recorder, None
        if recorder is None:
            return None
        recorder.close("recording stopped")
        return recorder.path

    # ---------------------------------------------------------------- shutdown

    def shutdown(self) -> None:
        """Stop every robot, then every thread; safe to call more than once."""
        if self._shut:
            return
        self._shut = True
        if self.loop is not None:
            self.loop.stop()  # sends stop to every robot on the way out
        # Each link's close() sends stop again if it ever carried a motion command.
        for closer in (self.gamepad, self.phone):
            if closer is not None:
                with contextlib.suppress(Exception):
                    closer.close()
        with contextlib.suppress(Exception):
            self.stop_recording()
        # Closing a socket:// port sleeps 0.3 s inside pyserial: close them together.
        closers = [
            threading.Thread(target=_close_quietly, args=(link,), daemon=True)
            for link in self.links
        ]
        for closer in closers:
            closer.start()
        for closer in closers:
            closer.join(timeout=2.0)
        if self.bus is not None:
            # After the links, so that their last stops are published too; on a thread
            # with a deadline, since a dead network must not hang the way out.
            bus_closer = threading.Thread(target=_close_quietly, args=(self.bus,), daemon=True)
            bus_closer.start()
            bus_closer.join(timeout=2.0)
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()


def _close_quietly(closable: RobotLink | BusPublisher) -> None:
    with contextlib.suppress(Exception):
        closable.close()

"""Headless runs: a scripted leader, the formation loop, figures at the end.

Without ports the robots are simulated and the run steps on the virtual
clock (much faster than real time); with ports it runs in real time against
real or served robots through :class:`~emir_console.link.RobotLink`.
Either way the same :class:`~emir_console.control.ControlLoop` drives them.
"""

from __future__ import annotations

import functools
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.bus import BusOptions, BusPublisher
from emir_console.calibration import RobotCalibration, calibrations_record
from emir_console.control import ControlLoop, LoopConfig, LoopSnapshot, StopAll
from emir_console.formation import FormationMode, SensorPairs
from emir_console.joystick import LeaderMapping, ScriptedJoystick, ScriptRow
from emir_console.link import RobotLink, VirtualLink
from emir_console.metrics import LOST_CM, TruthSample
from emir_console.record import Recorder

PHYSICS_STEP_S = 0.01
SETTLE_S = 1.0
"""After the script ends, the simulated run goes on this long with every robot stopped."""


@dataclass
class RunOptions:
    """What a headless run does; the command line fills it in."""

    script: Sequence[ScriptRow]
    robots: Sequence[str] = ("red", "blue")
    formation: FormationMode = FormationMode.BEHIND
    controller: str = "default"
    rate_hz: float = 5.0
    mapping: LeaderMapping = field(default_factory=LeaderMapping)
    duration_s: float | None = None
    log: Path | None = None
    seed: int = 0
    world: dict[str, Any] = field(default_factory=dict)
    """Extra WorldConfig options for simulated runs (start errors, walls, params,
    ``vary_seed`` for varied plants the controllers are not told about)."""
    ports: dict[str, str] | None = None
    """Robot name → URL, leader first; None for simulated robots."""
    controller_configs: dict[str, object] = field(default_factory=dict)
    guard: bool = True
    """The raw-reading guard under the controller (False only to measure a bare one)."""
    governor: bool = True
    """Shape the leader's command to the formation's envelope."""
    calibration: dict[str, RobotCalibration] = field(default_factory=dict)
    """Per robot: ranger corrections (``emir-console calibrate``), used by the
    controllers and the figures alike."""
    bus: BusOptions | None = None
    """Publish the run on the Zenoh bus; a simulated run then goes in real time, so
    that watchers see it live, and a fleet e-stop ends it with every robot stopped."""


def _loop_figures(snap: LoopSnapshot | None, steps: int) -> dict[str, Any]:
    return {
        "steps": steps,
        "period_s": None if snap is None or snap.period_s is None else round(snap.period_s, 4),
        "jitter_s": None if snap is None or snap.jitter_s is None else round(snap.jitter_s, 5),
    }


def run_simulated(options: RunOptions) -> dict[str, Any]:
    """Run on simulated robots on the virtual clock; returns the summary."""
    from emir_console.sim.world import World, WorldConfig, start_placement

    world = World(
        WorldConfig(
            robots=tuple(options.robots),
            formation=start_placement(options.formation),
            seed=options.seed,
            **options.world,
        )
    )
    clock = lambda: world.now_s  # noqa: E731 - the loop's clock is the world's
    links = [
        VirtualLink(
            name, functools.partial(world.write, name), functools.partial(world.read, name), clock
        )
        for name in options.robots
    ]
    bus = _bus(options)
    try:
        return _run_simulated(options, world, links, clock, bus)
    finally:
        if bus is not None:
            bus.close()


def _run_simulated(options: RunOptions, world, links, clock, bus: _RunBus | None) -> dict:
    loop, figures, recorder = _assemble(
        options, links, ScriptedJoystick(options.script), clock, "simulated", bus
    )
    wall_start_s = time.monotonic()
    ended = "end of run"

    duration_s = options.duration_s or options.script[-1].t_s
    leader = options.robots[0]
    pose = world.pose(leader)
    leader_path_m = 0.0
    steps = 0
    next_step_s = 0.0
    period_s = 1.0 / options.rate_hz
    formation_name = str(options.formation)
    pair = SensorPairs().pair(options.formation)
    last_snap: LoopSnapshot | None = None
    while world.now_s < duration_s + SETTLE_S - 1e-9:
        if bus is not None:
            # Live on the bus: no faster than real time, and an e-stop ends the run.
            ahead_s = world.now_s - (time.monotonic() - wall_start_s)
            if ahead_s > 0:
                bus.estop.wait(ahead_s)
            if bus.estop.is_set() and ended == "end of run":
                ended = bus.stop_everything(loop)
                # One more step applies the stop (its event and its step reach the log),
                # then the run settles one second with every robot stopped.
                duration_s = min(duration_s, next_step_s + 2 * PHYSICS_STEP_S)
        if world.now_s >= next_step_s - 1e-9:
            if world.now_s < duration_s - 1e-9:  # the virtual clock sums 0.01 s steps
                snap = loop.step_safely(world.now_s)
            else:
                loop.stop_all_robots()
                snap = None
            steps += 1
            next_step_s += period_s
            if snap is not None:
                last_snap = snap
            else:
                # The settling second after the script: the figures still take the
                # robots' packets (as a replay of the log does), so truth goes on too.
                snap = last_snap
            if recorder is not None:
                for name in options.robots:
                    at = world.pose(name)
                    recorder.pose(world.now_s, name, at.x_m * 100, at.y_m * 100, at.heading_deg)
            if snap is not None and snap.formation is not FormationMode.OFF and not snap.broken:
                for i, name in enumerate(options.robots[1:], start=1):
                    truth = world.formation_error(name, options.robots[i - 1], formation_name)
                    true_cm = world.true_distances_cm(name)
                    visible = any(true_cm[j] <= LOST_CM for j in pair)
                    sample = TruthSample(
                        gap_cm=truth.gap_cm,
                        bearing_deg=truth.bearing_deg,
                        visible=visible,
                        heading_error_deg=truth.heading_error_deg,
                        pair_on_plate=truth.pair_on_plate,
                        axis_gap_cm=truth.axis_gap_cm,
                    )
                    figures.add_truth(name, sample)
                    if recorder is not None:
                        recorder.truth(world.now_s, name, sample)
        world.step(PHYSICS_STEP_S)
        for link in links:
            link.pump()
        new_pose = world.pose(leader)
        leader_path_m += math.hypot(new_pose.x_m - pose.x_m, new_pose.y_m - pose.y_m)
        pose = new_pose
    loop.stop_all_robots()
    if recorder is not None:
        recorder.close(ended)
    snap = loop.snapshot
    return {
        "source": "simulated",
        "controller": options.controller,
        "formation": str(options.formation),
        "robots": list(options.robots),
        "duration_s": round(duration_s, 3),
        "seed": options.seed,
        "vary": world.config.vary_seed,
        "radio_latency_ms": round(world.config.radio_latency_s * 1000, 3),
        "followers": figures.summary(),
        "collisions": world.collisions,
        "leader_path_m": round(leader_path_m, 3),
        "guard_steps": dict(loop.guard_steps),
        "governor_steps": dict(loop.governor_steps),
        "broken": None if snap is None else snap.broken,
        "ended": ended,
        "loop": _loop_figures(snap, steps),
        "log": None if options.log is None else str(options.log),
    }


def run_real_time(options: RunOptions) -> dict[str, Any]:
    """Run against robots on serial URLs in real time; returns the summary."""
    assert options.ports is not None
    links = [RobotLink(url, name=name) for name, url in options.ports.items()]
    started: list[RobotLink] = []
    bus: _RunBus | None = None
    try:
        for link in links:
            started.append(link.start())
        bus = _bus(options)
        joystick = ScriptedJoystick(options.script, start_s=time.monotonic())
        loop, figures, recorder = _assemble(options, links, joystick, time.monotonic, "serial", bus)
        duration_s = options.duration_s or options.script[-1].t_s
        ended = "end of run"
        loop.start()
        try:
            if bus is None:
                time.sleep(duration_s)
            elif bus.estop.wait(duration_s):
                ended = bus.stop_everything(loop)
                time.sleep(2.0 / options.rate_hz)  # the stop and its event reach the log
        finally:
            loop.stop()
            if recorder is not None:
                recorder.close(ended)
        snap = loop.snapshot
        steps = 0 if snap is None else snap.seq
    finally:
        for link in started:
            link.close()
        if bus is not None:
            bus.close()
    return {
        "source": "serial",
        "controller": options.controller,
        "formation": str(options.formation),
        "robots": list(options.ports),
        "duration_s": round(duration_s, 3),
        "followers": figures.summary(),
        "broken": None if snap is None else snap.broken,
        "ended": ended,
        "loop": _loop_figures(snap, steps),
        "log": None if options.log is None else str(options.log),
    }


class _RunBus:
    """A headless run's publisher, and the e-stop that ends the run."""

    def __init__(self, options: BusOptions, robots: list[str]) -> None:
        self.estop = threading.Event()
        self.sender = ""
        self.publisher = BusPublisher(options, on_estop=self._estop, robots=tuple(robots))

    def _estop(self, sender: str) -> None:
        if not self.estop.is_set():
            self.sender = sender
            self.estop.set()

    def stop_everything(self, loop: ControlLoop) -> str:
        """The e-stop arrived: every robot stops now; returns why the run ends."""
        why = f"fleet e-stop from {self.sender}"
        loop.post(StopAll(why + " on the bus"))
        loop.stop_all_robots()
        return why

    def close(self) -> None:
        # A run shorter than the first check is checked once now.
        if self.publisher.joined_checks:
            problem = self.publisher.stats.not_joined
        else:
            problem = self.publisher.check_joined()
        rivals = self.publisher.other_drivers
        self.publisher.close()
        # The run's figures are on stdout; these are warnings.
        if problem is not None:
            print(f"emir-console run: the bus: {problem}", file=sys.stderr)
        if rivals:
            print(
                f"emir-console run: another console drove fleet {self.publisher.keys.fleet}"
                f" on this bus ({', '.join(rivals)}): watchers saw both",
                file=sys.stderr,
            )


def _bus(options: RunOptions) -> _RunBus | None:
    if options.bus is None:
        return None
    robots = list(options.ports) if options.ports else list(options.robots)
    bus = _RunBus(options.bus, robots)
    bus.publisher.start()
    return bus


def _assemble(options: RunOptions, links, joystick, clock, source: str, bus=None):
    """The loop, the figures and the recorder of a run, wired to its links."""
    loop = ControlLoop(
        links,
        joystick,
        LoopConfig(
            rate_hz=options.rate_hz,
            controller=options.controller,
            formation=options.formation,
            mapping=options.mapping,
            start_armed=True,  # the script is the operator's explicit action
            guard=options.guard,
            governor=options.governor,
            calibration=options.calibration,
        ),
        clock=clock,
        controller_configs=options.controller_configs,
    )
    figures = loop.figures  # fed by the loop itself, exactly as in the console
    recorder = _recorder(options, source)
    for link in links:
        if recorder is not None:
            link.add_listener(recorder.frame_listener(link.name))
    if recorder is not None:
        loop.add_listener(recorder.on_snapshot)
    if bus is not None:
        for link in links:
            link.add_listener(bus.publisher.frame_listener(link.name))
            link.add_send_listener(bus.publisher.send_listener(link.name))
        loop.add_listener(bus.publisher.offer_snapshot)
    return loop, figures, recorder


def _recorder(options: RunOptions, source: str) -> Recorder | None:
    if options.log is None:
        return None
    robots = list(options.ports) if options.ports else list(options.robots)
    config: dict[str, Any] = {
        "formation": str(options.formation),
        "controller": options.controller,
        "rate_hz": options.rate_hz,
        "turn_gain": options.mapping.turn_gain,
        "turn_limit_pct": options.mapping.turn_limit_pct,
        "seed": options.seed,
    }
    if options.calibration:
        config["calibration"] = calibrations_record(options.calibration)
    vary = options.world.get("vary_seed")
    if not options.ports and vary is not None:  # nominal logs stay as they were
        config["vary"] = vary
    latency_s = options.world.get("radio_latency_s")
    if not options.ports and latency_s:
        config["radio_latency_ms"] = round(latency_s * 1000, 3)
    return Recorder(options.log, robots, source=source, config=config)

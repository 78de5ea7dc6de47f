"""``emir-console calibrate``: measure each follower's formation rangers at known gaps.

The robots stand in formation, still, each follower square to its predecessor
at the reference gap (and optionally at a second gap). Each follower's pair
(bb/cc behind, dd/ee beside) is read for a number of status packets per gap,
and :func:`~emir_console.calibration.fit_ranger` turns the readings into a
correction per ranger. On real robots the operator places them and presses
Enter; on simulated ones the world is built at each gap (the robots' plants,
varied or not, are the ones a run with the same seeds gets).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from emir_console import protocol
from emir_console.calibration import (
    RANGER_NAMES,
    CalibrationError,
    RangerFit,
    RangerReadings,
    RobotCalibration,
    fit_robot,
)
from emir_console.formation import REFERENCE_GAP_CM, FormationMode, SensorPairs
from emir_console.protocol import Telemetry

DEFAULT_SAMPLES = 50
"""Status packets per ranger per gap (5 s at the robots' 10 Hz)."""
SIM_STEP_S = 0.01


@dataclass(frozen=True)
class Plan:
    """What to calibrate: the robots (leader first), the pair, the gaps, how long."""

    robots: Sequence[str]
    formation: FormationMode = FormationMode.BEHIND
    distances_cm: Sequence[float] = (REFERENCE_GAP_CM,)
    samples: int = DEFAULT_SAMPLES

    def __post_init__(self) -> None:
        if len(self.robots) < 2:
            raise CalibrationError(
                "calibrate needs a leader and at least one follower: the followers' rangers"
                " are measured against the robot ahead of them (e.g. --robots red,blue)"
            )
        if self.formation is FormationMode.OFF:
            raise CalibrationError("calibrate --formation must be behind or beside")
        if not 1 <= len(self.distances_cm) <= 2:
            raise CalibrationError("calibrate takes one gap, or two (--second)")
        for d in self.distances_cm:
            if not protocol.IR_MIN_CM + 2 <= d <= 40:
                raise CalibrationError(
                    f"calibration gap {d:g} cm is outside 12–40 cm, where the Sharp reads"
                    " well; use e.g. 17 and 30"
                )
        if self.samples < 10:
            raise CalibrationError(f"--samples {self.samples}: use at least 10 (50 is 5 s)")

    @property
    def followers(self) -> list[str]:
        return list(self.robots[1:])

    @property
    def rangers(self) -> tuple[str, str]:
        i1, i2 = SensorPairs().pair(self.formation)
        return RANGER_NAMES[i1], RANGER_NAMES[i2]


class ReadingCollector:
    """Collects each follower's pair readings from its status packets."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.indices = SensorPairs().pair(plan.formation)
        self.readings: dict[str, tuple[list[float], list[float]]] = {
            name: ([], []) for name in plan.followers
        }

    def listener(self, name: str) -> Callable[[object, float], None]:
        def listen(frame: object, _t_s: float) -> None:
            if isinstance(frame, Telemetry) and name in self.readings:
                first, second = self.readings[name]
                if len(first) < self.plan.samples:
                    first.append(frame.distances_cm[self.indices[0]])
                    second.append(frame.distances_cm[self.indices[1]])

        return listen

    def done(self) -> bool:
        return all(len(r[0]) >= self.plan.samples for r in self.readings.values())

    def missing(self) -> list[str]:
        return [
            f"{name} ({len(r[0])} of {self.plan.samples} packets)"
            for name, r in self.readings.items()
            if len(r[0]) < self.plan.samples
        ]

    def stage(self, true_cm: float) -> dict[str, dict[str, RangerReadings]]:
        a, b = self.plan.rangers
        return {
            name: {
                a: RangerReadings(a, true_cm, tuple(first)),
                b: RangerReadings(b, true_cm, tuple(second)),
            }
            for name, (first, second) in self.readings.items()
        }


Stage = dict[str, dict[str, RangerReadings]]
"""One gap's readings: robot → ranger → readings."""


def fit(
    plan: Plan, stages: Sequence[dict[str, dict[str, RangerReadings]]]
) -> dict[str, dict[str, RangerFit]]:
    """Each follower's fitted rangers; CalibrationError names the robot and the ranger."""
    fits: dict[str, dict[str, RangerFit]] = {}
    for name in plan.followers:
        try:
            fits[name] = fit_robot([stage[name] for stage in stages])
        except CalibrationError as exc:
            raise CalibrationError(f"{name}: {exc}") from None
    return fits


def calibrations(fits: dict[str, dict[str, RangerFit]]) -> dict[str, RobotCalibration]:
    return {
        name: RobotCalibration({r: f.correction for r, f in rangers.items()})
        for name, rangers in fits.items()
    }


def describe(plan: Plan, fits: dict[str, dict[str, RangerFit]]) -> list[str]:
    """What was measured and fitted, a line per ranger."""
    lines = []
    for name, rangers in fits.items():
        for ranger, f in rangers.items():
            seen = ", ".join(f"{m:.2f} cm at {t:g}" for t, m in f.means_cm)
            c = f.correction
            lines.append(
                f"{name} {ranger}: read {seen}; spread ±{f.spread_cm:.2f} cm,"
                f" {f.dropped} of {f.used + f.dropped} dropped →"
                f" reading × {c.scale:.4f} {c.offset_cm:+.2f} cm"
            )
    return lines


# ---------------------------------------------------------------- simulated


def measure_simulated(plan: Plan, *, seed: int = 0, vary_seed: int | None = None) -> list[Stage]:
    """The readings of simulated robots standing at each of the plan's gaps."""
    from emir_console.link import VirtualLink
    from emir_console.sim.world import World, WorldConfig

    stages = []
    for distance in plan.distances_cm:
        world = World(
            WorldConfig(
                robots=tuple(plan.robots),
                formation=str(plan.formation),
                gap_cm=distance,
                seed=seed,
                vary_seed=vary_seed,
            )
        )
        clock = lambda w=world: w.now_s  # noqa: E731
        collector = ReadingCollector(plan)
        links = []
        for name in plan.robots:
            link = VirtualLink(
                name,
                functools.partial(world.write, name),
                functools.partial(world.read, name),
                clock,
                on_connect=(protocol.sensors(True), protocol.telemetry(True)),
            )
            link.add_listener(collector.listener(name))
            links.append(link)
        limit_s = 3 * plan.samples / world.config.status_rate_hz + 5
        while not collector.done():
            if world.now_s > limit_s:
                raise CalibrationError(
                    f"no status from {', '.join(collector.missing())} in {limit_s:.0f} s"
                )
            world.step(SIM_STEP_S)
            for link in links:
                link.pump()
        for link in links:
            link.send(protocol.telemetry(False))
        stages.append(collector.stage(distance))
    return stages


# ---------------------------------------------------------------- real robots


def measure_real(
    plan: Plan,
    links: Sequence,
    prompt: Callable[[str], None],
    *,
    timeout_s: float | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> list[Stage]:
    """The readings of real robots, placed by the operator at each gap.

    ``links`` are started links, leader first; ``prompt`` shows an instruction and
    returns once the operator has placed the robots (Enter). Every robot is sent
    stop before and after: nothing moves while someone is placing robots.
    """
    for link in links:
        link.send(protocol.stop())
        link.send(protocol.sensors(True))
    stages = []
    side = "behind" if plan.formation is FormationMode.BEHIND else "beside (on its left)"
    for distance in plan.distances_cm:
        pairs = ", ".join(
            f"{f} {distance:g} cm {side} {lead}"
            for lead, f in zip(plan.robots, plan.robots[1:], strict=False)
        )
        prompt(
            f"Place {pairs}, square to it, face to plate; keep hands out of the beams."
            " Press Enter to measure"
        )
        collector = ReadingCollector(plan)
        for link in links:
            link.add_listener(collector.listener(link.name))
        limit_s = timeout_s if timeout_s is not None else 3 * plan.samples / 10 + 5
        waited = 0.0
        while not collector.done():
            if waited > limit_s:
                raise CalibrationError(
                    f"no status from {', '.join(collector.missing())} in {limit_s:.0f} s:"
                    " are the robots on and connected?"
                )
            for link in links:
                link.send(protocol.stop())  # also feeds the firmware's watchdog
            sleep(0.1)
            waited += 0.1
        stages.append(collector.stage(distance))
    for link in links:
        link.send(protocol.stop())
    return stages


def simulated_calibration(
    robots: Sequence[str],
    formation: FormationMode,
    *,
    seed: int = 0,
    vary_seed: int | None = None,
    distances_cm: Sequence[float] = (REFERENCE_GAP_CM,),
) -> dict[str, RobotCalibration]:
    """Calibrate simulated robots as an operator would before a run (``run --calibrate``):
    at the reference gap, the offsets (measured: a second gap at 30 cm fits a scale
    too but, on the validation benchmark, its noise at 30 cm cost more than it gained)."""
    plan = Plan(tuple(robots), formation, tuple(distances_cm))
    return calibrations(fit(plan, measure_simulated(plan, seed=seed, vary_seed=vary_seed)))

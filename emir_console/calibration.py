"""Ranger calibration: per robot, per ranger, a correction of the Sharp's reading.

Pure: fitted from readings taken with the target at known distances, applied
to every status packet before the controllers, the guard and the measured
figures see it. ``emir-console calibrate`` measures and saves it; the config
file's ``[calibration.NAME]`` tables hold it::

    [calibration.blue]
    bb = { scale = 1.0, offset_cm = -0.84 }
    cc = { scale = 1.0, offset_cm = 1.12 }

A corrected reading is ``scale × reading + offset_cm``. One distance (the
reference gap) fits the offset only, with scale 1; a second distance fits
both. Readings outside the rangers' useful range (10–80 cm: nothing seen, or
closer than the curve's fold) are left as they are, and a corrected reading
stays inside that range, so "nothing seen" and "too close" keep their meaning.

Why it matters: each Sharp carries its own gain and mounting errors, a few cm
at 17 cm (emir-robot.md: "readings oscillate by a few cm"). A follower whose
left ranger reads 1.5 cm long and right one 1.5 cm short sees its leader's
plate turned 12° that is not, and steers to it.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from emir_console.protocol import IR_MAX_CM, IR_MIN_CM, Telemetry

RANGER_NAMES = ("aa", "bb", "cc", "dd", "ee", "ff")
"""The six rangers in status order (``Telemetry.distances_cm``)."""

MIN_SAMPLES = 10
"""A ranger needs this many in-range readings at a distance to be fitted."""
OUTLIER_CM = 3.0
"""Readings further than this from a ranger's median at one distance are spikes, dropped."""
MAX_OFFSET_CM = 6.0
"""A fitted offset beyond ±this means the target was not where the operator said."""
SCALE_LIMITS = (0.75, 1.25)
"""A fitted scale outside these means the same."""
SECOND_DISTANCE_MIN_CM = 5.0
"""Two calibration distances must be at least this far apart for a scale fit."""


class CalibrationError(ValueError):
    """Readings that cannot give a calibration; the message names the ranger and the fix."""


@dataclass(frozen=True)
class RangerCorrection:
    """``scale × reading + offset_cm`` for one ranger."""

    scale: float = 1.0
    offset_cm: float = 0.0

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset_cm == 0.0

    def apply(self, reading_cm: float) -> float:
        if not IR_MIN_CM <= reading_cm <= IR_MAX_CM or self.identity:
            return reading_cm
        corrected = self.scale * reading_cm + self.offset_cm
        return min(float(IR_MAX_CM), max(float(IR_MIN_CM), corrected))


IDENTITY = RangerCorrection()


@dataclass(frozen=True)
class RobotCalibration:
    """One robot's six corrections (identity where not calibrated)."""

    corrections: Mapping[str, RangerCorrection] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in self.corrections:
            if name not in RANGER_NAMES:
                raise CalibrationError(
                    f"unknown ranger {name!r}; the rangers are {', '.join(RANGER_NAMES)}"
                )

    def correction(self, ranger: str) -> RangerCorrection:
        return self.corrections.get(ranger, IDENTITY)

    @property
    def identity(self) -> bool:
        return all(c.identity for c in self.corrections.values())

    def correct(self, telemetry: Telemetry) -> Telemetry:
        """A status packet with its six readings corrected (itself if nothing to correct)."""
        if self.identity:
            return telemetry
        return dataclasses.replace(telemetry, distances_cm=self.apply(telemetry.distances_cm))

    def apply(self, distances_cm: Sequence[float]) -> tuple[float, ...]:
        """The six readings corrected."""
        pairs = zip(RANGER_NAMES, distances_cm, strict=True)
        return tuple(self.correction(name).apply(d) for name, d in pairs)

    def merged(self, newer: RobotCalibration) -> RobotCalibration:
        """This calibration with ``newer``'s rangers replacing its own."""
        return RobotCalibration({**self.corrections, **newer.corrections})

    def as_dict(self) -> dict[str, dict[str, float]]:
        """Exactly the values in use (a log's header must let replay correct as live did)."""
        return {
            name: {"scale": c.scale, "offset_cm": c.offset_cm}
            for name, c in sorted(self.corrections.items())
        }

    def to_toml(self, robot: str, comment: str = "") -> str:
        """The ``[calibration.ROBOT]`` table for the config file."""
        lines = [f"[calibration.{robot}]" + (f"  # {comment}" if comment else "")]
        for name, values in self.as_dict().items():
            scale, offset = values["scale"], values["offset_cm"]
            lines.append(f"{name} = {{ scale = {scale}, offset_cm = {offset} }}")
        return "\n".join(lines) + "\n"


def calibrations_record(
    calibrations: Mapping[str, RobotCalibration],
) -> dict[str, dict[str, dict[str, float]]]:
    """The calibrations a log header records (robots with no correction left out)."""
    return {name: c.as_dict() for name, c in calibrations.items() if not c.identity}


def calibration_from_table(table: object, where: str) -> RobotCalibration:
    """A ``[calibration.NAME]`` table (``{ranger: {scale, offset_cm}}``), validated.

    ``where`` names the table in messages (``config.toml: [calibration.blue]``).
    """
    if not isinstance(table, Mapping):
        raise CalibrationError(
            f"{where} must be a table of rangers, e.g. bb = {{ scale = 1.0, offset_cm = -0.8 }}"
        )
    corrections: dict[str, RangerCorrection] = {}
    for ranger, entry in table.items():
        if ranger not in RANGER_NAMES:
            raise CalibrationError(
                f"{where} {ranger}: unknown ranger; the rangers are {', '.join(RANGER_NAMES)}"
            )
        if not isinstance(entry, Mapping) or set(entry) - {"scale", "offset_cm"}:
            raise CalibrationError(
                f"{where} {ranger} = {entry!r}: expected {{ scale = 1.0, offset_cm = -0.8 }}"
            )
        scale = entry.get("scale", 1.0)
        offset = entry.get("offset_cm", 0.0)
        for key, value in (("scale", scale), ("offset_cm", offset)):
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
            ):
                raise CalibrationError(f"{where} {ranger}.{key} = {value!r} must be a number")
        if not SCALE_LIMITS[0] <= scale <= SCALE_LIMITS[1]:
            raise CalibrationError(
                f"{where} {ranger}.scale = {scale} is outside {SCALE_LIMITS[0]}–"
                f"{SCALE_LIMITS[1]}; recalibrate with emir-console calibrate"
            )
        if abs(offset) > MAX_OFFSET_CM:
            raise CalibrationError(
                f"{where} {ranger}.offset_cm = {offset} is beyond ±{MAX_OFFSET_CM:g} cm;"
                " recalibrate with emir-console calibrate"
            )
        corrections[ranger] = RangerCorrection(float(scale), float(offset))
    return RobotCalibration(corrections)


# ---------------------------------------------------------------- fitting


@dataclass(frozen=True)
class RangerReadings:
    """One ranger's readings with the target at ``true_cm``: what a fit is made of."""

    ranger: str
    true_cm: float
    readings_cm: tuple[float, ...]


@dataclass(frozen=True)
class RangerFit:
    """One ranger's fitted correction and the evidence for it."""

    ranger: str
    correction: RangerCorrection
    means_cm: tuple[tuple[float, float], ...]
    """(true distance, robust mean reading) per calibration distance."""
    used: int
    """Readings used (in range, not spikes)."""
    dropped: int
    """Readings dropped as out of range or spikes."""
    spread_cm: float
    """Standard deviation of the used readings about their distance's mean."""


def robust_mean(readings_cm: Iterable[float]) -> tuple[float, int, int, float]:
    """(mean, used, dropped, spread) of in-range readings within OUTLIER_CM of their median.

    The robot reports whole centimetres; the Sharp's own noise dithers them, so
    the mean of many readings resolves a fraction of a centimetre where a median
    could not.
    """
    values = list(readings_cm)
    in_range = [r for r in values if IR_MIN_CM <= r <= IR_MAX_CM]
    if not in_range:
        return math.nan, 0, len(values), math.nan
    median = statistics.median(in_range)
    used = [r for r in in_range if abs(r - median) <= OUTLIER_CM]
    spread = statistics.pstdev(used) if len(used) > 1 else 0.0
    return statistics.fmean(used), len(used), len(values) - len(used), spread


def fit_ranger(stages: Sequence[RangerReadings]) -> RangerFit:
    """Fit one ranger from its readings at one or two known distances."""
    if not stages:
        raise CalibrationError("no readings to calibrate from")
    ranger = stages[0].ranger
    means: list[tuple[float, float]] = []
    used_total = dropped_total = 0
    spreads: list[float] = []
    for stage in stages:
        mean, used, dropped, spread = robust_mean(stage.readings_cm)
        if used < MIN_SAMPLES:
            raise CalibrationError(
                f"{ranger} gave {used} usable readings at {stage.true_cm:g} cm (need"
                f" {MIN_SAMPLES}): is the target {stage.true_cm:g} cm in front of it, in"
                f" range, and are the sensors on?"
            )
        means.append((stage.true_cm, mean))
        used_total += used
        dropped_total += dropped
        spreads.append(spread)
    if len(means) == 1:
        ((true_cm, mean),) = means
        correction = RangerCorrection(1.0, round(true_cm - mean, 3))
    else:
        (t1, m1), (t2, m2) = means[0], means[-1]
        if abs(t2 - t1) < SECOND_DISTANCE_MIN_CM:
            raise CalibrationError(
                f"calibration distances {t1:g} and {t2:g} cm are too close for a scale;"
                f" use two at least {SECOND_DISTANCE_MIN_CM:g} cm apart"
            )
        if abs(m2 - m1) < 1e-6:
            raise CalibrationError(
                f"{ranger} read {m1:.1f} cm at both {t1:g} and {t2:g} cm: the target"
                " did not move in front of it"
            )
        scale = round((t2 - t1) / (m2 - m1), 4)
        # A ten-thousandth of scale, a hundredth of a millimetre of offset: finer than
        # any Sharp can tell, and the same numbers in the config, the log and the loop.
        correction = RangerCorrection(scale, round(t1 - scale * m1, 3))
    _check_fit(ranger, correction, means)
    return RangerFit(
        ranger, correction, tuple(means), used_total, dropped_total, max(spreads, default=0.0)
    )


def _check_fit(
    ranger: str, correction: RangerCorrection, means: Sequence[tuple[float, float]]
) -> None:
    seen = ", ".join(f"{m:.1f} cm at {t:g} cm" for t, m in means)
    if not SCALE_LIMITS[0] <= correction.scale <= SCALE_LIMITS[1]:
        raise CalibrationError(
            f"{ranger} read {seen}: a scale of {correction.scale:.2f} is outside"
            f" {SCALE_LIMITS[0]}–{SCALE_LIMITS[1]}; check the target distances and retry"
        )
    for true_cm, mean in means:
        error = correction.apply(mean) - mean
        if abs(error) > MAX_OFFSET_CM:
            raise CalibrationError(
                f"{ranger} read {seen}: {abs(true_cm - mean):.1f} cm off is beyond"
                f" ±{MAX_OFFSET_CM:g} cm; is the target really at {true_cm:g} cm?"
            )


def fit_robot(stages: Sequence[Mapping[str, RangerReadings]]) -> dict[str, RangerFit]:
    """Fit every ranger present in each stage (one stage per calibration distance)."""
    rangers = [r for r in RANGER_NAMES if all(r in stage for stage in stages)]
    return {r: fit_ranger([stage[r] for stage in stages]) for r in rangers}

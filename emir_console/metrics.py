"""Formation figures from a run: gap and bearing errors, time in formation, losses.

Pure. Fed per follower with its telemetry (what the robots reported) and,
on the simulator, with ground truth; the same code summarises a live run,
a headless run and a replayed log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from emir_console.formation import REFERENCE_GAP_CM, FormationMode, SensorPairs
from emir_console.protocol import IR_MAX_CM, IR_MIN_CM, Telemetry

IN_FORMATION_GAP_CM = 3.0
"""A follower is "in formation" while its gap is within this of the reference…"""
IN_FORMATION_BEARING_DEG = 10.0
"""…and its bearing within this."""
LOST_CM = 65.0
"""A reading beyond this (the thesis's rule) does not see the leader."""
LOSS_MIN_SAMPLES = 2
"""A loss must last this many status packets in a row (one noise spike is not a loss)."""


@dataclass
class ErrorStats:
    """Running RMS and largest magnitude of an error signal."""

    n: int = 0
    sum_sq: float = 0.0
    max_abs: float = 0.0

    def add(self, error: float) -> None:
        self.n += 1
        self.sum_sq += error * error
        self.max_abs = max(self.max_abs, abs(error))

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_sq / self.n) if self.n else None

    def as_dict(self) -> dict[str, float | None]:
        rms = self.rms
        return {
            "rms": None if rms is None else round(rms, 3),
            "max": round(self.max_abs, 3) if self.n else None,
        }


DEFAULT_PAIRS = SensorPairs()


def pair_measurement(
    t: Telemetry, mode: FormationMode, pairs: SensorPairs = DEFAULT_PAIRS
) -> tuple[float, float] | None:
    """(gap_cm, bearing_deg) from the formation's ranger pair, or None if out of range."""
    i1, i2 = pairs.pair(mode)
    s1, s2 = t.distances_cm[i1], t.distances_cm[i2]
    if not (IR_MIN_CM <= s1 <= IR_MAX_CM and IR_MIN_CM <= s2 <= IR_MAX_CM):
        return None
    ratio = max(-1.0, min(1.0, (s2 - s1) / pairs.spacing_cm))
    return ((s1 + s2) / 2.0, math.degrees(math.asin(ratio)))


@dataclass
class FollowerMetrics:
    """One follower's figures over the time its formation was on."""

    name: str
    reference_gap_cm: float = REFERENCE_GAP_CM
    pairs: SensorPairs = field(default_factory=SensorPairs)
    gap: ErrorStats = field(default_factory=ErrorStats)
    bearing: ErrorStats = field(default_factory=ErrorStats)
    samples: int = 0
    in_formation: int = 0
    loss_events: int = 0
    _loss_run: int = 0
    truth_gap: ErrorStats = field(default_factory=ErrorStats)
    truth_bearing: ErrorStats = field(default_factory=ErrorStats)
    truth_samples: int = 0
    truth_in_formation: int = 0
    truth_loss_events: int = 0
    _truth_lost: bool = False

    def add_telemetry(self, t: Telemetry, mode: FormationMode) -> None:
        """One status packet received while the formation ``mode`` was on."""
        self.samples += 1
        i1, i2 = self.pairs.pair(mode)
        s1, s2 = t.distances_cm[i1], t.distances_cm[i2]
        # Lost = neither ranger of the pair sees the leader (one ray off the plate
        # while the other holds it is still tracking).
        losing = (s1 > LOST_CM or s1 < IR_MIN_CM) and (s2 > LOST_CM or s2 < IR_MIN_CM)
        self._loss_run = self._loss_run + 1 if losing else 0
        if self._loss_run == LOSS_MIN_SAMPLES:
            self.loss_events += 1
        measured = pair_measurement(t, mode, self.pairs)
        if measured is None:
            return
        gap_cm, bearing_deg = measured
        self.gap.add(gap_cm - self.reference_gap_cm)
        self.bearing.add(bearing_deg)
        if (
            abs(gap_cm - self.reference_gap_cm) <= IN_FORMATION_GAP_CM
            and abs(bearing_deg) <= IN_FORMATION_BEARING_DEG
        ):
            self.in_formation += 1

    def add_truth(self, gap_cm: float, bearing_deg: float, visible: bool) -> None:
        """Ground truth at one control step (simulator only)."""
        self.truth_samples += 1
        self.truth_gap.add(gap_cm - self.reference_gap_cm)
        self.truth_bearing.add(bearing_deg)
        if (
            abs(gap_cm - self.reference_gap_cm) <= IN_FORMATION_GAP_CM
            and abs(bearing_deg) <= IN_FORMATION_BEARING_DEG
        ):
            self.truth_in_formation += 1
        lost = not visible
        if lost and not self._truth_lost:
            self.truth_loss_events += 1
        self._truth_lost = lost

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {
            "gap_error_cm": self.gap.as_dict(),
            "bearing_error_deg": self.bearing.as_dict(),
            "in_formation_pct": _pct(self.in_formation, self.samples),
            "loss_events": self.loss_events,
            "status_packets": self.samples,
        }
        if self.truth_samples:
            out["truth"] = {
                "gap_error_cm": self.truth_gap.as_dict(),
                "bearing_error_deg": self.truth_bearing.as_dict(),
                "in_formation_pct": _pct(self.truth_in_formation, self.truth_samples),
                "loss_events": self.truth_loss_events,
            }
        return out


def _pct(part: int, whole: int) -> float | None:
    return round(100.0 * part / whole, 1) if whole else None

"""Formation figures measured from the rangers: gap, plate angle, time in formation, losses.

Pure. The same :class:`RunFigures` summarises a live run (the control loop
feeds it every status packet), a headless run and a replayed log, so the three
give the same figures for the same packets. On the simulator it is also fed
ground truth, and reports both side by side.

What the rangers can and cannot measure (docs/log-format.md has the
definitions):

* **gap** — the mean of the formation pair's two readings (bb/cc behind,
  dd/ee beside): the distance from the follower's face to the leader's plate
  along the follower's axis.
* **plate angle** — ``atan((s2 − s1) / L)``: how far the leader's plate is
  turned relative to the follower's face. On a straight course it is the
  relative heading error; on a curve the follower trails its leader round the
  arc and the plate is turned by design (≈ 30° on the tightest curve behind),
  so it is not an error.
* **bearing** to the centre of the leader's plate — *not measurable*: two
  parallel rays on a flat plate give the plate's line but not where along it
  the plate's centre is. The figures say so rather than print a number; the
  simulator's truth has it.

The readings are filtered before any figure is taken: a ranger's value is the
median of its last three in-range readings, and a sample is valid only when
both rangers of the pair are in range, have enough recent readings, and the
newest reading is within a gate of the ranger's 5-reading median (a Sharp
spike is not averaged in; it is counted as rejected).

One beam past the plate's corner reads the leader's side, and its reading can
be what the plate would give (a follower 7 cm to one side on a curve read a
plausible gap at the plate angle of the wrong sign). The pair alone cannot
tell; the two robots' own headings can (:class:`HeadingCheck`): the change of
the plate angle must agree with the change of the leader's azimuth relative to
the follower's. Where both azimuths move, a sample that disagrees by more than
``HEADING_GATE_DEG`` is off the plate, and a steeply turned plate that agrees is
accepted up to ``MAX_PLATE_ANGLE_CHECKED_DEG``.

The RMS figures are corrected for the rangers' own noise (:class:`NoiseCorrectedRms`):
a Sharp's readings at 17 cm wander by a few cm, and squared noise adds to the
squared error, so a plain RMS reports the rangers' noise as the controller's
error (a straight run truly at 0.8° of plate angle measured 3.0°).

A follower on a planned move to its place after a switch (its controller's state
``moving to place``) is not yet in the formation it moves to: its packets there
count toward nothing (no loss while its new pair has yet to see the leader, no
time out of formation), and its figures resume with the first packet after the
move. :func:`moving_robots` reads that state from a log's step record.
"""

from __future__ import annotations

import contextlib
import math
import statistics
from collections import deque
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field

from emir_console.calibration import RobotCalibration
from emir_console.formation import REFERENCE_GAP_CM, ControlState, FormationMode, SensorPairs
from emir_console.protocol import IR_MAX_CM, IR_MIN_CM, Telemetry

IN_FORMATION_GAP_CM = 3.0
"""A follower is "in formation" while its gap is within this of the reference…"""
IN_FORMATION_BEARING_DEG = 10.0
"""…and, in logs from before truth recorded whether both rays were on the plate, its
bearing within this."""
LOST_CM = 65.0
"""A reading beyond this (the thesis's rule) does not see the leader."""
LOSS_MIN_SAMPLES = 2
"""A loss must last this many status packets in a row (one noise spike is not a loss)."""
FILTER_WINDOW = 5
"""Readings per ranger the spike gate looks back over."""
MEDIAN_OF = 3
"""A ranger's value is the median of its last this many in-range readings."""
MIN_IN_WINDOW = 3
"""In-range readings a ranger needs in its window for a valid sample."""
SPIKE_GATE_CM = 3.0
"""A reading further than this (plus SPIKE_GATE_REL of the median) from its ranger's
5-reading median is a spike."""
SPIKE_GATE_REL = 0.10
MAX_PLATE_ANGLE_DEG = 30.0
"""Two readings further apart than L·tan(this) cannot both be on the leader's plate:
one ray has passed its edge. The governor's tightest turn behind (R ≈ 1.67 m; 1.14 m
when this was set) holds the plate at 16° (24°) in formation; at 35° a follower backing
up with a beam on the leader's side read the plate 31° the wrong way, and its measured
gap erred 1.2 cm against truth (measurement.py, reverse behind, vary 207)."""
MAX_PLATE_ANGLE_CHECKED_DEG = 45.0
"""The plate-angle limit where the robots' headings confirm the angle (a follower
backing up behind sat in formation with its leader's plate turned 34°)."""
HEADING_GATE_DEG = 10.0
"""A plate angle further than this from the one the two robots' azimuths imply (after
the tracked offset) is not the plate's: one beam reads the leader's side. The azimuth's
2° steps and the filtered plate angle's noise (a few degrees at 1 cm steps) stay inside
it; a beam on the side read 17–21° off."""
HEADING_OFFSET_GAIN = 0.3
"""Per agreeing sample, the share of its disagreement the offset between plate angle and
azimuth difference takes up…"""
HEADING_OFFSET_SLEW_DEG = 1.0
"""…but at most this many degrees per sample (10°/s at 10 Hz). The azimuths drift apart
by up to 4–5°/s at speed (an unseen wheel mismatch of 4 %: the encoders' heading is not
the ground's), which the offset follows; a beam sliding onto the leader's side moves the
plate angle at 25°/s, which it does not."""
HEADING_INIT_SAMPLES = 5
"""Valid samples whose median residual starts the offset (one noisy sample does not)."""
HEADING_REINIT_SAMPLES = 20
"""Disagreeing samples in a row after which the offset is taken afresh (a bad start,
or an azimuth zeroed mid-run, is 2 s of samples called off the plate, not a run)."""
AZIMUTH_LIVE_DEG = 4.0
"""A robot's azimuth is used once it has moved this far from its first reading: a
firmware that leaves the field at 0 (the manual's table calls it reserved) never is."""
UNTRUSTED = ("spike", "settling")
"""Samples that say nothing about the formation: left out of the gap and plate angle,
and counted in time in formation in the state the next trusted sample shows. The other invalid ones
(``out of range``, ``off the plate``) say the follower is out of place."""
BEARING_NOT_MEASURED = (
    "not measurable from the rangers: two parallel rays on a flat plate give its"
    " line, not where its centre is (the simulator's truth has it)"
)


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


NOISE_MIN_TRIPLES = 10
"""Runs of three consecutive valid samples needed before the noise is estimated (fewer:
the figure is the uncorrected RMS, and says so with ``noise_rms`` None)."""


class NoiseCorrectedRms:
    """RMS of a signal seen through additive noise, with the noise's share taken out.

    Fed each valid sample's value from the packet's own readings (spike-gated, not
    median-filtered: the median's output is correlated from one sample to the next,
    and the correction needs independent noise). For a slowly varying signal with
    independent noise of any distribution, the second difference
    ``x[k+1] − 2·x[k] + x[k−1]`` removes the signal (to first order) and has
    variance 6σ², so ``σ² ≈ mean(second difference²) / 6``, and the signal's mean
    square is the samples' mean square minus σ². Only runs of consecutive valid
    samples give second differences: an invalid sample breaks the run.
    """

    def __init__(self) -> None:
        self.n = 0
        self.sum_sq = 0.0
        self.triples = 0
        self.sum_d2_sq = 0.0
        self._run: deque[float] = deque(maxlen=3)

    def add(self, value: float) -> None:
        self.n += 1
        self.sum_sq += value * value
        self._run.append(value)
        if len(self._run) == 3:
            a, b, c = self._run
            self.triples += 1
            self.sum_d2_sq += (c - 2 * b + a) ** 2

    def break_run(self) -> None:
        """An invalid sample: the next value starts a new run."""
        self._run.clear()

    @property
    def noise_var(self) -> float | None:
        if self.triples < NOISE_MIN_TRIPLES:
            return None
        return self.sum_d2_sq / self.triples / 6.0

    @property
    def raw_rms(self) -> float | None:
        return math.sqrt(self.sum_sq / self.n) if self.n else None

    @property
    def rms(self) -> float | None:
        """Noise-corrected where the noise could be estimated, else the raw RMS."""
        if not self.n:
            return None
        noise = self.noise_var
        mean_sq = self.sum_sq / self.n
        return math.sqrt(max(0.0, mean_sq - (noise or 0.0)))

    def as_dict(self, filtered: ErrorStats) -> dict[str, float | None]:
        """``rms`` corrected; ``max`` of the filtered values; the parts it came from."""
        noise, raw = self.noise_var, self.raw_rms
        rms = self.rms
        return {
            "rms": None if rms is None else round(rms, 3),
            "max": filtered.as_dict()["max"],
            "rms_uncorrected": None if raw is None else round(raw, 3),
            "noise_rms": None if noise is None else round(math.sqrt(noise), 3),
        }


DEFAULT_PAIRS = SensorPairs()


def pair_measurement(
    t: Telemetry, mode: FormationMode, pairs: SensorPairs = DEFAULT_PAIRS
) -> tuple[float, float] | None:
    """(gap_cm, plate_angle_deg) from one packet's pair, unfiltered; None if out of range."""
    i1, i2 = pairs.pair(mode)
    return _gap_and_angle(t.distances_cm[i1], t.distances_cm[i2], pairs.spacing_cm)


def _gap_and_angle(s1: float, s2: float, spacing_cm: float) -> tuple[float, float] | None:
    if not (IR_MIN_CM <= s1 <= IR_MAX_CM and IR_MIN_CM <= s2 <= IR_MAX_CM):
        return None
    # Two parallel rays L apart meet a plate turned by θ at ranges differing by L·tan θ.
    return ((s1 + s2) / 2.0, math.degrees(math.atan2(s2 - s1, spacing_cm)))


@dataclass(frozen=True)
class TruthSample:
    """Ground truth of one follower at one control step (the simulator's; logged as a
    ``truth`` record, docs/log-format.md)."""

    gap_cm: float
    """To the centre of the leader's plate."""
    bearing_deg: float
    """Of that centre."""
    visible: bool
    """A ranger of the pair truly sees the leader within 65 cm."""
    heading_error_deg: float | None = None
    """The leader's heading relative to the follower's: the true plate angle."""
    pair_on_plate: bool | None = None
    """Both beams of the pair read the leader's plate."""
    axis_gap_cm: float | None = None
    """The gap on the follower's centre line: what the pair's mean measures."""

    def record(self) -> dict[str, object]:
        """The fields of a ``truth`` log record (the optional ones when known)."""
        out: dict[str, object] = {
            # Unrounded: replay must give the live run's figures to the last digit.
            "gap_cm": self.gap_cm,
            "bearing_deg": self.bearing_deg,
            "visible": self.visible,
        }
        for key, value in (
            ("heading_error_deg", self.heading_error_deg),
            ("on_plate", self.pair_on_plate),
            ("axis_gap_cm", self.axis_gap_cm),
        ):
            if value is not None:
                out[key] = value
        return out


@dataclass(frozen=True)
class PairSample:
    """One status packet's measurement, filtered; the figures average only valid ones."""

    gap_cm: float | None
    plate_angle_deg: float | None
    valid: bool
    why: str = ""
    """Why not valid: ``spike``, ``settling``, ``off the plate`` or ``out of range``."""
    raw: tuple[float, float] | None = None
    """A valid sample's (gap_cm, plate_angle_deg) from this packet's readings alone
    (they passed the spike gate): what the noise-corrected RMS is taken from."""


class _RangerWindow:
    def __init__(self) -> None:
        self.readings: deque[float | None] = deque(maxlen=FILTER_WINDOW)

    def add(self, reading_cm: float) -> tuple[float | None, str]:
        """(filtered value, '' or why it is not trustworthy)."""
        in_range = IR_MIN_CM <= reading_cm <= IR_MAX_CM
        self.readings.append(reading_cm if in_range else None)
        if not in_range:
            # One reading out of range between in-range ones is a spike as well: the
            # ranger is out of range once it has stayed there two readings.
            if len(self.readings) >= 2 and self.readings[-2] is not None:
                return None, "spike"
            return None, "out of range"
        recent = [r for r in self.readings if r is not None]
        if len(recent) < MIN_IN_WINDOW:
            return None, "settling"
        median5 = statistics.median(recent)
        if abs(reading_cm - median5) > SPIKE_GATE_CM + SPIKE_GATE_REL * median5:
            return None, "spike"
        return statistics.median(recent[-MEDIAN_OF:]), ""


def _wrap_deg(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0


class HeadingCheck:
    """Does a plate angle agree with the robots' own headings?

    The plate angle is the leader's heading relative to the follower's, seen by the
    rangers; the difference of the two robots' azimuths is the same angle from their
    encoders, off by a start offset and a slow drift (a wheel mismatch the encoders
    do not see). The offset is tracked from the samples that agree, so only the
    fast disagreement is judged: a beam that slid off the plate's corner onto the
    leader's side moves the plate angle by 15–20° in half a second while the
    headings say the robots did not turn.
    """

    def __init__(self) -> None:
        self.offset_deg: float | None = None
        self._recent: deque[float] = deque(maxlen=HEADING_INIT_SAMPLES)
        self._misfits = 0

    def verdict(self, plate_angle_deg: float, relative_heading_deg: float | None) -> bool | None:
        """True: agrees; False: does not (off the plate); None: cannot say yet."""
        if relative_heading_deg is None:
            return None
        residual = _wrap_deg(plate_angle_deg - relative_heading_deg)
        if self.offset_deg is None:
            if abs(plate_angle_deg) <= MAX_PLATE_ANGLE_DEG:
                self._recent.append(residual)
                if len(self._recent) == HEADING_INIT_SAMPLES:
                    self.offset_deg = statistics.median(self._recent)
            return None
        self._recent.append(residual)
        error = _wrap_deg(residual - self.offset_deg)
        if abs(error) <= HEADING_GATE_DEG:
            step = HEADING_OFFSET_GAIN * error
            step = max(-HEADING_OFFSET_SLEW_DEG, min(HEADING_OFFSET_SLEW_DEG, step))
            self.offset_deg = _wrap_deg(self.offset_deg + step)
            self._misfits = 0
            return True
        self._misfits += 1
        if self._misfits >= HEADING_REINIT_SAMPLES:
            # Disagreeing this long is a wrong offset, not a beam on the leader's side.
            self.offset_deg = statistics.median(self._recent)
            self._misfits = 0
        return False


class PairFilter:
    """Filters one follower's formation pair, packet by packet."""

    def __init__(self, spacing_cm: float) -> None:
        self.spacing_cm = spacing_cm
        self._windows = (_RangerWindow(), _RangerWindow())
        self.heading = HeadingCheck()

    def add(self, s1: float, s2: float, relative_heading_deg: float | None = None) -> PairSample:
        """One packet's pair; ``relative_heading_deg`` is the leader's azimuth less the
        follower's, where both are known to move (None: the plate angle is unchecked)."""
        (v1, why1), (v2, why2) = self._windows[0].add(s1), self._windows[1].add(s2)
        if v1 is None or v2 is None:
            # The worst reason names the sample: a spike beats settling beats out of range.
            reasons = {why1, why2}
            why = next(w for w in ("spike", "settling", "out of range") if w in reasons)
            return PairSample(None, None, False, why)
        plate_angle_deg = math.degrees(math.atan2(v2 - v1, self.spacing_cm))
        agrees = self.heading.verdict(plate_angle_deg, relative_heading_deg)
        limit_deg = MAX_PLATE_ANGLE_CHECKED_DEG if agrees else MAX_PLATE_ANGLE_DEG
        if agrees is False or abs(plate_angle_deg) > limit_deg:
            return PairSample(None, None, False, "off the plate")
        measured = _gap_and_angle(v1, v2, self.spacing_cm)
        raw = _gap_and_angle(s1, s2, self.spacing_cm)
        assert measured is not None and raw is not None  # in range, both
        return PairSample(measured[0], measured[1], True, raw=raw)


@dataclass
class FollowerMetrics:
    """One follower's figures over the time its formation was on."""

    name: str
    reference_gap_cm: float = REFERENCE_GAP_CM
    pairs: SensorPairs = field(default_factory=SensorPairs)
    gap: ErrorStats = field(default_factory=ErrorStats)
    """Of the filtered values (their ``max`` is the figure's)."""
    plate_angle: ErrorStats = field(default_factory=ErrorStats)
    gap_rms: NoiseCorrectedRms = field(default_factory=NoiseCorrectedRms)
    """The gap's RMS figure, corrected for the rangers' noise."""
    plate_angle_rms: NoiseCorrectedRms = field(default_factory=NoiseCorrectedRms)
    samples: int = 0
    valid: int = 0
    placed: int = 0
    """Packets since the first that placed the follower (the denominator of time in
    formation)."""
    _in_place: bool | None = None
    _untrusted_run: int = 0
    """Untrusted packets since the last trusted one, once placed: not yet counted."""
    rejected: dict[str, int] = field(
        default_factory=lambda: {"spike": 0, "settling": 0, "off the plate": 0, "out of range": 0}
    )
    in_formation: int = 0
    loss_events: int = 0
    latest: PairSample | None = None
    _loss_run: int = 0
    _mode: FormationMode = FormationMode.OFF
    _filter: PairFilter | None = None
    truth_gap: ErrorStats = field(default_factory=ErrorStats)
    truth_bearing: ErrorStats = field(default_factory=ErrorStats)
    truth_plate_angle: ErrorStats = field(default_factory=ErrorStats)
    truth_axis_gap: ErrorStats = field(default_factory=ErrorStats)
    truth_samples: int = 0
    truth_in_formation: int = 0
    truth_loss_events: int = 0
    _truth_lost: bool = False

    def add_telemetry(
        self, t: Telemetry, mode: FormationMode, relative_heading_deg: float | None = None
    ) -> PairSample:
        """One status packet (calibrated, if the robot is) received while ``mode`` was on;
        ``relative_heading_deg``: the predecessor's azimuth less this robot's, where both
        move (see :class:`HeadingCheck`)."""
        if mode is not self._mode or self._filter is None:
            # A new formation uses another pair: its filter starts afresh.
            self._flush_untrusted()
            self._mode = mode
            self._filter = PairFilter(self.pairs.spacing_cm)
            self._in_place = None
            self._break_runs()
        self.samples += 1
        i1, i2 = self.pairs.pair(mode)
        s1, s2 = t.distances_cm[i1], t.distances_cm[i2]
        # Lost = neither ranger of the pair sees the leader (one ray off the plate
        # while the other holds it is still tracking).
        losing = (s1 > LOST_CM or s1 < IR_MIN_CM) and (s2 > LOST_CM or s2 < IR_MIN_CM)
        self._loss_run = self._loss_run + 1 if losing else 0
        if self._loss_run == LOSS_MIN_SAMPLES:
            self.loss_events += 1
        sample = self._filter.add(s1, s2, relative_heading_deg)
        self.latest = sample
        if sample.why not in UNTRUSTED:
            # This packet says where the follower is.
            self._in_place = sample.valid and (
                abs(sample.gap_cm - self.reference_gap_cm) <= IN_FORMATION_GAP_CM
            )
            if self._untrusted_run:
                # The packets that could not be trusted since the last one that could
                # take the state the follower turned out to be in. A ranger's reading
                # that jumps because its beam left the plate first looks like a spike
                # (held as the old state, it counted a follower already out of place
                # as in formation: +7.8 points on a sharp turn); an isolated spike has
                # the same state on both sides, so it is counted the same either way.
                self.placed += self._untrusted_run
                self.in_formation += self._in_place * self._untrusted_run
                self._untrusted_run = 0
            self.placed += 1
            self.in_formation += self._in_place
        elif self._in_place is not None:
            self._untrusted_run += 1  # counted when the next trusted packet says how
        if not sample.valid:
            self.rejected[sample.why] += 1
            self._break_runs()
            return sample
        assert sample.gap_cm is not None and sample.plate_angle_deg is not None
        assert sample.raw is not None
        self.valid += 1
        self.gap.add(sample.gap_cm - self.reference_gap_cm)
        self.plate_angle.add(sample.plate_angle_deg)
        self.gap_rms.add(sample.raw[0] - self.reference_gap_cm)
        self.plate_angle_rms.add(sample.raw[1])
        return sample

    def _break_runs(self) -> None:
        """No valid sample here: the noise estimate's runs of three start afresh."""
        self.gap_rms.break_run()
        self.plate_angle_rms.break_run()

    def _flush_untrusted(self) -> None:
        """Untrusted packets with no trusted one after them keep the last state."""
        if self._untrusted_run and self._in_place is not None:
            self.placed += self._untrusted_run
            self.in_formation += self._in_place * self._untrusted_run
        self._untrusted_run = 0

    @property
    def in_formation_pct(self) -> float | None:
        """Time in formation so far (untrusted packets still open keep the last state)."""
        pending = self._untrusted_run if self._in_place is not None else 0
        return _pct(self.in_formation + pending * bool(self._in_place), self.placed + pending)

    def formation_off(self) -> None:
        """The formation was switched off or broke: the next packet starts a new filter."""
        self._flush_untrusted()
        self._filter = None
        self._break_runs()
        self._loss_run = 0
        self._in_place = None

    def planned_move(self) -> None:
        """A packet on the planned move to a new formation's place: counted as if the
        formation were off, and no sample of the pair the follower is leaving is shown."""
        self.formation_off()
        self.latest = None

    def add_truth(self, truth: TruthSample) -> None:
        """Ground truth at one control step (simulator only).

        In formation, as the rangers define it: the gap along the follower's centre
        line (``axis_gap_cm``) within ±3 cm and both beams of the pair on the leader's
        plate. A truth record without them (an older log) falls back to the gap to
        the plate's centre and the bearing within ±10°.
        """
        gap_cm, bearing_deg, visible = truth.gap_cm, truth.bearing_deg, truth.visible
        heading_error_deg, axis_gap_cm = truth.heading_error_deg, truth.axis_gap_cm
        pair_on_plate = truth.pair_on_plate
        self.truth_samples += 1
        self.truth_gap.add(gap_cm - self.reference_gap_cm)
        self.truth_bearing.add(bearing_deg)
        if heading_error_deg is not None and pair_on_plate is not False:
            # The plate angle is what both rays see: truth's counterpart is taken
            # where both are on the plate, as the measured one is.
            self.truth_plate_angle.add(heading_error_deg)
        if axis_gap_cm is not None and pair_on_plate is not False:
            self.truth_axis_gap.add(axis_gap_cm - self.reference_gap_cm)
        placed = (
            abs(bearing_deg) <= IN_FORMATION_BEARING_DEG if pair_on_plate is None else pair_on_plate
        )
        # The gap the rangers measure, where truth has it (older logs: the centre's).
        gap_for_formation = gap_cm if axis_gap_cm is None else axis_gap_cm
        if abs(gap_for_formation - self.reference_gap_cm) <= IN_FORMATION_GAP_CM and placed:
            self.truth_in_formation += 1
        lost = not visible
        if lost and not self._truth_lost:
            self.truth_loss_events += 1
        self._truth_lost = lost

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {
            "gap_error_cm": self.gap_rms.as_dict(self.gap),
            "plate_angle_deg": self.plate_angle_rms.as_dict(self.plate_angle),
            "bearing_error_deg": None,
            "not_measured": {"bearing_error_deg": BEARING_NOT_MEASURED},
            "in_formation_pct": self.in_formation_pct,
            "loss_events": self.loss_events,
            "status_packets": self.samples,
            "valid_pct": _pct(self.valid, self.samples),
            "rejected": dict(self.rejected),
        }
        if self.truth_samples:
            out["truth"] = {
                "gap_error_cm": self.truth_gap.as_dict(),
                "bearing_error_deg": self.truth_bearing.as_dict(),
                "plate_angle_deg": self.truth_plate_angle.as_dict(),
                "axis_gap_error_cm": self.truth_axis_gap.as_dict(),
                "in_formation_pct": _pct(self.truth_in_formation, self.truth_samples),
                "loss_events": self.truth_loss_events,
            }
        return out


class RunFigures:
    """Every follower's figures, fed status packets as they arrive.

    ``calibration`` corrects the packets first, exactly as the control loop
    corrects what its controllers see; ``flip_rotation`` names the robots whose
    azimuth turns the other way (as the loop turns them back). Follower k's
    predecessor is robot k − 1: its latest azimuth, less the follower's, checks
    the follower's plate angle. ``lock`` guards every call when packets
    come from reader threads while a UI reads the figures (the control loop
    passes a ``threading.Lock``; this module stays free of threads).
    """

    def __init__(
        self,
        robots: Sequence[str],
        calibration: Mapping[str, RobotCalibration] | None = None,
        pairs: SensorPairs | None = None,
        lock: contextlib.AbstractContextManager[object] | None = None,
        flip_rotation: Collection[str] = (),
    ) -> None:
        self.robots = list(robots)
        self.calibration = dict(calibration or {})
        self.flip_rotation = frozenset(flip_rotation)
        self._azimuth_deg: dict[str, float] = {}
        self._azimuth_first_deg: dict[str, float] = {}
        self._azimuth_live: set[str] = set()
        self._predecessor = dict(zip(self.robots[1:], self.robots, strict=False))
        """Follower k → robot k − 1 (looked up on every packet)."""
        pairs = pairs or SensorPairs()
        self.followers = {name: FollowerMetrics(name, pairs=pairs) for name in self.robots[1:]}
        self._lock = lock if lock is not None else contextlib.nullcontext()

    def add_status(
        self,
        robot: str,
        t: Telemetry,
        formation: FormationMode,
        broken: bool = False,
        moving: bool = False,
    ) -> PairSample | None:
        """A status packet from ``robot`` (as sent) while ``formation`` was on, or not;
        ``moving``: the robot is on a planned move to its place (nothing is counted)."""
        with self._lock:
            self._note_azimuth(robot, t.azimuth_deg)
            metrics = self.followers.get(robot)
            if metrics is None:
                return None
            if formation is FormationMode.OFF or broken:
                metrics.formation_off()
                return None
            if moving:
                metrics.planned_move()
                return None
            calibration = self.calibration.get(robot)
            if calibration is not None:
                t = calibration.correct(t)
            return metrics.add_telemetry(t, formation, self._relative_heading(robot))

    def _note_azimuth(self, robot: str, azimuth_deg: float) -> None:
        if robot in self.flip_rotation:
            azimuth_deg = (360.0 - azimuth_deg) % 360.0
        self._azimuth_deg[robot] = azimuth_deg
        first = self._azimuth_first_deg.setdefault(robot, azimuth_deg)
        if abs(_wrap_deg(azimuth_deg - first)) >= AZIMUTH_LIVE_DEG:
            self._azimuth_live.add(robot)

    def _relative_heading(self, follower: str) -> float | None:
        """The predecessor's azimuth less the follower's, once both have moved."""
        predecessor = self._predecessor[follower]
        if not {follower, predecessor} <= self._azimuth_live:
            return None
        return _wrap_deg(self._azimuth_deg[predecessor] - self._azimuth_deg[follower])

    def add_truth(self, robot: str, truth: TruthSample) -> None:
        metrics = self.followers.get(robot)
        if metrics is not None:
            with self._lock:
                metrics.add_truth(truth)

    def view(self, robot: str) -> MeasuredView | None:
        """The follower's latest sample and running figures, for a panel."""
        metrics = self.followers.get(robot)
        if metrics is None:
            return None
        with self._lock:
            return MeasuredView(
                latest=metrics.latest,
                gap_rms_cm=metrics.gap_rms.rms,
                in_formation_pct=metrics.in_formation_pct,
                valid_pct=_pct(metrics.valid, metrics.samples),
                loss_events=metrics.loss_events,
            )

    def summary(self) -> dict[str, dict[str, object]]:
        with self._lock:
            return {name: m.summary() for name, m in self.followers.items()}


@dataclass(frozen=True)
class MeasuredView:
    """A follower's measured figures so far, as a panel shows them."""

    latest: PairSample | None
    gap_rms_cm: float | None
    in_formation_pct: float | None
    valid_pct: float | None
    loss_events: int


def _pct(part: int, whole: int) -> float | None:
    return round(100.0 * part / whole, 1) if whole else None


def moving_robots(step: Mapping[str, object]) -> frozenset[str]:
    """The robots a log's step record has on a planned move to their place (their
    terms' state is ``moving to place``), as the live loop passes them."""
    terms = step.get("terms")
    if not isinstance(terms, Mapping):
        return frozenset()
    return frozenset(
        str(name)
        for name, robot_terms in terms.items()
        if isinstance(robot_terms, Mapping)
        and robot_terms.get("state") == ControlState.MOVING.value
    )

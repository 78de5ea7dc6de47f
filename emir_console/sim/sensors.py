"""Sharp GP2Y0A21YK0F infrared rangers: layout, ray casting and the noisy reading.

Pure: randomness only from the :class:`numpy.random.Generator` handed in, no
clock, no I/O. The model works the way the real part does, so a controller
cannot be tuned against a flattering plant:

1. *Geometry*: each ranger looks along a narrow cone; several rays are cast
   against other robots' bodies (oriented rectangles) and walls (segments)
   and the nearest hit counts. Surfaces seen at a grazing angle return no
   light (``max_incidence_deg``).
2. *Optics*: the true distance becomes the sensor's output voltage through its
   ~1/d characteristic, ``V = k / (d + d0) + v0`` (fitted to the datasheet's
   typical curve: 3.0 V at 7 cm, 2.3 V at 10 cm, 0.92 V at 30 cm, 0.42 V at
   80 cm). Below the curve's peak (~7 cm) the voltage falls again: the
   *fold-back*, so a very close object reads as a farther one.
3. *Electronics*: Gaussian noise on the voltage (so noise in centimetres grows
   ~d², ≈0.4 cm σ at 17 cm, ≈4 cm σ at 60 cm), a per-sensor gain error,
   occasional spikes, and a 10-bit ADC. (A per-sensor mounting offset, if
   given, is added to the true distance before step 2.)
4. *Firmware*: the robot inverts the nominal curve and rounds to whole
   centimetres; a voltage that means more than 80 cm is reported as
   :data:`OUT_OF_RANGE_CM`.

The ranger refreshes its output every ~38 ms (~26 Hz); between refreshes the
reading is held (the world schedules the samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emir_console.protocol import IR_MAX_CM

OUT_OF_RANGE_CM = 255
"""**Decision:** what the simulated firmware reports when nothing is seen within
80 cm (and for every ranger while the sensors are switched off): 0xFF, clearly
above :data:`emir_console.protocol.IR_MAX_CM`."""


@dataclass(frozen=True, slots=True)
class SensorSpec:
    """One ranger: its status field name and its pose on the body (robot frame).

    Robot frame: origin at the body centre, x forward, y to the left, angles
    counter-clockwise from forward.
    """

    name: str
    x_m: float
    y_m: float
    angle_deg: float


DEFAULT_SENSORS: tuple[SensorSpec, ...] = (
    SensorSpec("aa", 0.150, 0.125, 45.0),  # front-left corner, 45° left
    SensorSpec("bb", 0.150, 0.070, 0.0),  # front-left, forward (14 cm from cc)
    SensorSpec("cc", 0.150, -0.070, 0.0),  # front-right, forward
    SensorSpec("dd", 0.070, -0.125, -90.0),  # right side front, facing right
    SensorSpec("ee", -0.070, -0.125, -90.0),  # right side rear (14 cm from dd)
    SensorSpec("ff", -0.150, 0.0, 180.0),  # rear centre, facing back
)
"""The doc's default layout for a 300 × 250 mm body; faces on the body edge."""


@dataclass(frozen=True, slots=True)
class SensorLayout:
    """The six rangers in status-field order (aa … ff)."""

    sensors: tuple[SensorSpec, ...] = DEFAULT_SENSORS

    def __post_init__(self) -> None:
        if len(self.sensors) != 6:
            raise ValueError(f"a layout has 6 rangers (aa..ff), got {len(self.sensors)}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    def front_indices(self, half_angle_deg: float = 30.0) -> tuple[int, ...]:
        """Rangers looking forward (within ``half_angle_deg``): the obstacle stop's eyes."""
        return tuple(i for i, s in enumerate(self.sensors) if abs(s.angle_deg) < half_angle_deg)


@dataclass(frozen=True, slots=True)
class SharpParams:
    """Constants of the GP2Y0A21YK0F model (see the module docstring)."""

    curve_k_vcm: float = 26.82
    """Characteristic V = k / (d + d0) + v0: k in volt·centimetres."""
    curve_d0_cm: float = 2.15
    """Offset d0 of the characteristic, cm."""
    curve_v0_v: float = 0.09
    """Asymptotic voltage v0 far away, volts."""
    peak_cm: float = 7.0
    """Distance of the curve's maximum; closer objects fold back (read farther)."""
    contact_v: float = 0.6
    """Output voltage with the object touching the lens (fold-back end point), volts."""
    noise_v: float = 0.029
    """σ of the output noise, volts (≈0.4 cm at 17 cm, ≈4 cm at 60 cm)."""
    gain_sigma: float = 0.01
    """σ of a sensor's relative gain error, drawn once per sensor."""
    gain_limit: float = 0.015
    """Gain errors are clipped to ±this."""
    gains: tuple[float, ...] | None = None
    """Explicit relative gain of each ranger (1 = ideal), aa … ff; None draws small
    random ones (``gain_sigma``, ``gain_limit``) per robot from the world's seed."""
    offsets_cm: tuple[float, ...] | None = None
    """Mounting offset of each ranger, aa … ff, cm: added to the true distance before
    the voltage curve (+ = the ranger sits behind the body face and reads farther).
    None = no offsets."""
    spike_probability: float = 0.005
    """Chance per refresh that a reading is a spike (voltage uniform in 0..3.1 V)."""
    adc_step_v: float = 5.0 / 1024
    """ADC resolution: 10 bits over 5 V."""
    max_reading_cm: int = IR_MAX_CM
    """Readings beyond this are reported as ``out_of_range_cm``."""
    out_of_range_cm: int = OUT_OF_RANGE_CM
    """The value reported for "nothing seen" (and while the sensors are off)."""
    cone_half_angle_deg: float = 4.0
    """Half-angle of the beam; rays are spread evenly over ±this."""
    rays_per_cone: int = 5
    """Rays cast per ranger; the nearest hit counts."""
    max_range_m: float = 1.5
    """Rays stop here; nothing nearer leaves the sensor looking at the far background."""
    max_incidence_deg: float = 75.0
    """Surfaces hit more obliquely than this return no light."""
    period_s: float = 1 / 26
    """Output refresh period (~38 ms)."""

    def voltage(self, distance_cm: np.ndarray) -> np.ndarray:
        """The noiseless output voltage for true distances (inf → far background)."""
        d = np.asarray(distance_cm, dtype=float)
        far = np.minimum(d, self.max_range_m * 100.0)
        v = self.curve_k_vcm / (far + self.curve_d0_cm) + self.curve_v0_v
        v_peak = self.curve_k_vcm / (self.peak_cm + self.curve_d0_cm) + self.curve_v0_v
        close = d < self.peak_cm
        if np.any(close):
            frac = np.clip(d[close] / self.peak_cm, 0.0, 1.0)
            v = np.array(v, copy=True)
            v[close] = self.contact_v + (v_peak - self.contact_v) * frac
        return v

    def reading_cm(self, voltage_v: np.ndarray) -> np.ndarray:
        """What the firmware reports for voltages: nominal curve inverted, whole cm."""
        v = np.asarray(voltage_v, dtype=float)
        excess = v - self.curve_v0_v
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(excess > 0, self.curve_k_vcm / excess - self.curve_d0_cm, np.inf)
        d = np.maximum(d, 0.0)
        out = np.full(d.shape, self.out_of_range_cm, dtype=np.int64)
        seen = d < self.max_reading_cm + 0.5
        out[seen] = np.rint(d[seen]).astype(np.int64)
        return out


class SensorBank:
    """The six rangers of one robot: fixed gain errors and offsets plus per-refresh noise."""

    def __init__(self, params: SharpParams, rng: np.random.Generator, count: int = 6) -> None:
        self.params = params
        self._rng = rng
        # Drawn even when the gains are explicit, so the noise that follows is the
        # same stream for the same seed whatever the gains.
        drawn = rng.normal(0.0, params.gain_sigma, count)
        if params.gains is None:
            self.gains = 1.0 + np.clip(drawn, -params.gain_limit, params.gain_limit)
        else:
            self.gains = _per_sensor("gains", params.gains, count)
        """Per-sensor relative gain (1 = ideal)."""
        self.offsets_cm = (
            None
            if params.offsets_cm is None
            else _per_sensor("offsets_cm", params.offsets_cm, count)
        )
        """Per-sensor mounting offset added to the true distance, cm (None = none)."""

    def sample(self, true_cm: np.ndarray) -> np.ndarray:
        """One refresh of all rangers: true distances (cm, inf = nothing) → readings."""
        p = self.params
        rng = self._rng
        n = len(self.gains)
        if self.offsets_cm is not None:
            true_cm = np.asarray(true_cm, dtype=float) + self.offsets_cm
        v = p.voltage(true_cm) * self.gains + rng.normal(0.0, p.noise_v, n)
        spikes = rng.random(n) < p.spike_probability
        spike_v = rng.uniform(0.0, 3.1, n)
        v = np.where(spikes, spike_v, v)
        v = np.round(v / p.adc_step_v) * p.adc_step_v
        return p.reading_cm(v)


def _per_sensor(name: str, values: tuple[float, ...], count: int) -> np.ndarray:
    out = np.array(values, dtype=float)
    if out.shape != (count,) or not np.all(np.isfinite(out)):
        raise ValueError(f"SharpParams.{name} needs {count} finite numbers, got {values!r}")
    return out


@dataclass(frozen=True, slots=True)
class RayBundle:
    """Rays in the world frame: unit directions, origins and their owners."""

    origins: np.ndarray
    """(N, 2) metres."""
    directions: np.ndarray
    """(N, 2) unit vectors."""
    owner: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(N,) index of the robot carrying each ray (its own body is never hit)."""


def cone_offsets_rad(params: SharpParams) -> np.ndarray:
    """Angular offsets of the rays within one beam, radians."""
    n = max(1, params.rays_per_cone)
    if n == 1:
        return np.zeros(1)
    return np.radians(np.linspace(-params.cone_half_angle_deg, params.cone_half_angle_deg, n))


def cast_rays(
    rays: RayBundle,
    seg_a: np.ndarray,
    seg_b: np.ndarray,
    seg_owner: np.ndarray,
    max_range_m: float,
    max_incidence_deg: float,
) -> np.ndarray:
    """Length (m) along each ray to the nearest segment it can see; inf if none.

    Vectorised over rays × segments. A segment is skipped if it belongs to the
    ray's own robot, or is hit at more than ``max_incidence_deg`` from its normal.
    """
    n = len(rays.origins)
    if n == 0 or len(seg_a) == 0:
        return np.full(n, np.inf)
    o = rays.origins[:, None, :]
    d = rays.directions[:, None, :]
    e = (seg_b - seg_a)[None, :, :]
    ao = seg_a[None, :, :] - o
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[..., 0] * e[..., 1] - ao[..., 1] * e[..., 0]) / denom
        u = (ao[..., 0] * d[..., 1] - ao[..., 1] * d[..., 0]) / denom
    seg_len = np.hypot(e[..., 0], e[..., 1])
    cos_incidence = np.abs(denom) / seg_len
    ok = (
        (t > 1e-9)
        & (t <= max_range_m)
        & (u >= 0.0)
        & (u <= 1.0)
        & (cos_incidence >= math.cos(math.radians(max_incidence_deg)))
        & (seg_owner[None, :] != rays.owner[:, None])
    )
    return np.where(ok, t, np.inf).min(axis=1)

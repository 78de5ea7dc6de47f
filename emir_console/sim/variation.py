"""Seeded plant variation: each simulated robot a slightly different machine.

Pure: no clock, no I/O; the only randomness is a :class:`numpy.random.Generator`
made from ``(seed, robot index)``. The same seed gives the same robots, and a
robot's plant depends only on the seed and its place in the list (not on its
name, nor on how many robots follow it). The draws use their own seed stream,
apart from the world's sensor-noise seed, so ``--seed`` and ``--vary`` are
independent.

What varies, each drawn uniformly per robot (:data:`RANGES`):

=================  ====================================  ===========================
what               range                                 :class:`RobotParams` field
=================  ====================================  ===========================
wheel lag          0.15 … 0.40 s                         ``motor_time_constant_s``
stiction           3 … 10 % PWM                          ``dead_zone_pct``
top speed          base × (1 ± 10 %)                     ``full_speed_mps``
wheel mismatch     ±4 % (left ×(1 + m), right ×(1 − m))  ``wheel_mismatch``
path counter       × (1 ± 4 %)                           ``path_counter_scale``
angle counter      × (1 ± 5 %)                           ``angle_counter_scale``
IR gain            1 ± 8 %, per ranger                   ``sharp.gains``
IR offset          ±1.5 cm, per ranger                   ``sharp.offsets_cm``
IR spikes          0.5 … 3 % of readings                 ``sharp.spike_probability``
=================  ====================================  ===========================

**Wheel lag → ``motor_time_constant_s``.** The firmware's timing (100 ms
set-point tick, 260 ms measurement window, the PI's gains) is the same
program on every robot, so it does not vary; what differs from one robot to
the next is the mechanics behind the PWM: motor, gearbox friction, load.
That is the first-order lag of wheel speed behind PWM. Its default (0.15 s)
is the bottom of the range, so a varied robot is as quick as the nominal
one or slower. Measured on a step to 50 % (over the loop's phases): half
speed 0.15–0.36 s after the command at 0.15 s, 0.22–0.43 s at 0.40 s; the
peak falls from ~82 % to ~61 % as the lag grows, and the loop settles
within ±1 % over the whole range.

**Wheel mismatch** is a ground-speed mismatch the encoders do not see (unequal
tyres): the wheel-speed loop cannot correct it, so a straight command drives
a gentle arc and the odometry does not notice (see ``RobotParams.wheel_mismatch``).

**Counter scales** make the reported ``pp``/``ss`` counters differ from the
doc's approximate 1.03 cm and 2.14° per unit; the azimuth and the
translate/rotate jobs are unaffected.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from emir_console.sim.model import RobotParams

_STREAM = 0x564152
"""Mixed into the seed ("VAR"), so vary seed 3 and noise seed 3 are unrelated streams."""


@dataclass(frozen=True, slots=True)
class VariationRanges:
    """The uniform ranges plant variation draws from (one table, as the doc asks)."""

    lag_s: tuple[float, float] = (0.15, 0.40)
    """``motor_time_constant_s``, s (absolute)."""
    dead_zone_pct: tuple[float, float] = (3.0, 10.0)
    """``dead_zone_pct``, % PWM (absolute)."""
    top_speed_rel: float = 0.10
    """``full_speed_mps`` = base × (1 ± this)."""
    wheel_mismatch: float = 0.04
    """``wheel_mismatch`` in ±this."""
    path_counter_rel: float = 0.04
    """``path_counter_scale`` = 1 ± this."""
    angle_counter_rel: float = 0.05
    """``angle_counter_scale`` = 1 ± this."""
    ir_gain_rel: float = 0.08
    """Each ranger's gain = 1 ± this."""
    ir_offset_cm: float = 1.5
    """Each ranger's mounting offset in ±this, cm."""
    spike_probability: tuple[float, float] = (0.005, 0.03)
    """``spike_probability`` (absolute)."""


RANGES = VariationRanges()


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([_STREAM, seed, index]))


def vary_one(
    seed: int, index: int, base: RobotParams | None = None, ranges: VariationRanges = RANGES
) -> RobotParams:
    """The varied plant of robot number ``index`` (0 = the leader) for ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"a vary seed is a whole number >= 0, got {seed!r}")
    base = base or RobotParams()
    r = ranges
    g = _rng(int(seed), index)
    n = len(base.sensor_layout.sensors)
    # The order of the draws is part of the contract: same seed, same robots.
    lag = g.uniform(*r.lag_s)
    dead_zone = g.uniform(*r.dead_zone_pct)
    top = g.uniform(-r.top_speed_rel, r.top_speed_rel)
    mismatch = g.uniform(-r.wheel_mismatch, r.wheel_mismatch)
    path_scale = g.uniform(-r.path_counter_rel, r.path_counter_rel)
    angle_scale = g.uniform(-r.angle_counter_rel, r.angle_counter_rel)
    spikes = g.uniform(*r.spike_probability)
    gains = g.uniform(-r.ir_gain_rel, r.ir_gain_rel, n)
    offsets = g.uniform(-r.ir_offset_cm, r.ir_offset_cm, n)
    sharp = dataclasses.replace(
        base.sharp,
        gains=tuple(float(1.0 + x) for x in gains),
        offsets_cm=tuple(float(x) for x in offsets),
        spike_probability=float(spikes),
    )
    return dataclasses.replace(
        base,
        motor_time_constant_s=float(lag),
        dead_zone_pct=float(dead_zone),
        full_speed_mps=float(base.full_speed_mps * (1.0 + top)),
        wheel_mismatch=float(mismatch),
        path_counter_scale=float(1.0 + path_scale),
        angle_counter_scale=float(1.0 + angle_scale),
        sharp=sharp,
    )


def vary_params(
    seed: int, robots: Sequence[str], base: RobotParams | None = None
) -> dict[str, RobotParams]:
    """A varied plant per robot, ``{name: params}``, deterministic in (seed, robot index).

    ``base`` (default :class:`RobotParams`) supplies everything that does not
    vary, and the nominal top speed the ±10 % applies to.
    """
    return {name: vary_one(seed, i, base) for i, name in enumerate(robots)}


def describe_variation(params: RobotParams) -> str:
    """One line naming a plant's varied values, for benchmark output and logs."""
    sharp = params.sharp
    gains = "nominal" if sharp.gains is None else f"{min(sharp.gains):.3f}..{max(sharp.gains):.3f}"
    offsets = (
        "0"
        if sharp.offsets_cm is None
        else f"{min(sharp.offsets_cm):+.1f}..{max(sharp.offsets_cm):+.1f} cm"
    )
    return (
        f"lag {params.motor_time_constant_s:.2f} s, stiction {params.dead_zone_pct:.1f} %,"
        f" top {params.full_speed_mps:.3f} m/s, mismatch {params.wheel_mismatch * 100:+.1f} %,"
        f" path x{params.path_counter_scale:.3f}, angle x{params.angle_counter_scale:.3f},"
        f" IR gain {gains}, IR offset {offsets}, spikes {sharp.spike_probability * 100:.1f} %"
    )

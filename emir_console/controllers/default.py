"""The default formation controller: an estimated leader pose, feed-forward, PI.

Pure: no I/O, no clock. Re-exported by :mod:`emir_console.formation`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

from emir_console.controllers import reversing
from emir_console.controllers.estimation import (
    FilterNoise,
    LeaderPoseFilter,
    PairGeometry,
    State,
    associate,
    behind_geometry,
    beside_geometry,
    max_pair_difference_cm,
    rays_read_face,
    side_pair_on_rear_geometry,
    turn_to_face,
)
from emir_console.controllers.guard import GuardConfig
from emir_console.controllers.odometry import (
    OdometryConfig,
    RobotOdometry,
    between,
    compose,
    inverse,
)
from emir_console.controllers.reversing import (
    ReverseGains,
    reverse_heading_reference,
    reverse_rotation,
)
from emir_console.controllers.transition import Move, MoveConfig, plan_move
from emir_console.controllers.types import (
    REFERENCE_GAP_CM,
    ROBOT_LENGTH_CM,
    ROBOT_WIDTH_CM,
    TRACK_M,
    WHEEL_SPEED_MPS_AT_100,
    ControlState,
    ControlTerms,
    FollowerCommand,
    FollowerInputs,
    FormationMode,
    PidGains,
    PidTerms,
    SensorPairs,
    clamp,
    spin_rate_per_pct,
    stopped,
)
from emir_console.protocol import Telemetry

_GUARD = GuardConfig()
_BESIDE_ODOMETRY_SIGMA_CM_PER_SQRT_S = 1.0
"""Beside, every follower's odometry position noise: a third of behind's (the reason and
the sweep: ``DefaultConfig.beside_noise``)."""
"""The guard's defaults: the search keeps clear of what the guard would veto."""


@dataclass(frozen=True)
class DefaultConfig:
    """Every constant of the default controller, with units in the names."""

    sensors: SensorPairs = field(default_factory=SensorPairs)
    reference_gap_cm: float = REFERENCE_GAP_CM
    robot_length_cm: float = ROBOT_LENGTH_CM
    robot_width_cm: float = ROBOT_WIDTH_CM  # the leader's rear plate is its full width
    wheel_speed_mps_at_100: float = WHEEL_SPEED_MPS_AT_100
    track_m: float = TRACK_M
    command_lag_s: float = 0.3  # first-order lag of the robots' own wheel loop
    motion_source: str = "odometry"
    """"odometry": both robots' reported motion (counters, azimuth, rates, validated;
    the lagged command where they fail); "command": the lagged commands only."""
    leader_packet_age_s: float = 0.05
    """Assumed age of a new leader packet when the loop does not say (0…1 period)."""
    range_min_cm: int = 10
    range_max_cm: int = 80
    noise: FilterNoise = field(default_factory=FilterNoise)
    """Behind, rangers calibrated (``FollowerInputs.rangers_calibrated``): after the
    calibration the pair's differential bias at the reference gap is whole-cm rounding
    and what the fit left, 0.5 cm (2° of false tilt)."""
    uncalibrated_noise: FilterNoise = FilterNoise(  # noqa: RUF009 - frozen
        pair_bias_sigma_cm=2.0, pair_offset_sigma_cm=0.85, back_bias_sigma_cm=1.2
    )
    """Behind, rangers not calibrated: two Sharps' own gain (±8 %) and offset (±1.5 cm)
    errors read up to 3 cm apart at 17 cm (σ ≈ 1.7 cm, 7° of false tilt). With the
    calibrated prior the filter took such a tilt for the heading and backed up on it
    (robustness sweep, world plants, behind: worst RMS gap 4.79 → 2.88 cm, runs over
    3 cm 4 → 0; the nominal courses' behind gap and bearing better on five of six
    rows over six seeds; see benchmarks/formation_notes.md).

    The same spread (σ ≈ 1.17 cm per Sharp at 17 cm) gives the pair's common offset a
    σ of 0.85 cm (the mean of two) and the leader's ff 1.2 cm: two independent reads
    of one gap, which the filter weighs against each other (on the sweep's world
    plants the pair's common offset was 83 % of the variance of each behind run's
    steady gap error, slope −1.0)."""
    beside_noise: FilterNoise = FilterNoise(  # noqa: RUF009 - frozen
        pair_bias_sigma_cm=1.0,
        odometry_position_sigma_cm_per_sqrt_s=_BESIDE_ODOMETRY_SIGMA_CM_PER_SQRT_S,
    )
    """Beside, the flank pair's tilt bias is estimated with a small prior (1 cm ≈ 4°):
    two Sharps' gain and offset errors can read 2.5–3.5 cm apart (10–14° of false tilt,
    more than the 10° heading bound), and the follower then steered into the leader.
    The gap's drift while moving tells a real heading from it. (A wider prior, 2 cm,
    let the bias soak up the edges' along-track corrections.)

    That drift is only read as a heading if the motion model does not explain it as
    noise: beside, the side gap lies across both robots' tracks, and wheels on a
    counter do not slide sideways, so what moves it is a heading (the pose and the
    curvature states), not white noise. The odometry's position noise beside is a
    third of behind's (1 cm/√s, 0.3 with counters, against 3): on the world sweep's
    324 beside draws the median RMS gap 1.566 → 1.502 cm, runs over 3 cm 4 → 2, worst
    3.79 → 3.32, better in 212; on the sweep drawn with seed 1, 1.643 → 1.590, over 3 cm
    9 → 4, worst 5.00 → 3.68. Behind it is worse (world 1.148 → 1.203, calibrated
    0.982 → 1.051; the lateral axis alone, calibrated 1.005): there the gap lies along
    the tracks, where the robots' speeds differ. 0.5 was better on seed 0 (1.490) and
    worse on seed 1 (over 3 cm 6, one path 42 %); 0.25 lost a leader once. Seen
    to cost: `formation.py`'s 30-digit status form beside, worst 0.94 → 2.05 cm. (Holding
    the old noise for tracks off counters left that row as it was, the odometry's
    noise scale counting its azimuth with the counters, and moved the sweep's tail the
    wrong way: 40b7cbf, reverted.)"""
    calibrated_beside_noise: FilterNoise = FilterNoise(  # noqa: RUF009 - frozen
        pair_bias_sigma_cm=0.5,
        unseen_curvature_prior_deg_per_m=20.0,
        odometry_position_sigma_cm_per_sqrt_s=_BESIDE_ODOMETRY_SIGMA_CM_PER_SQRT_S,
    )
    """Beside, the flank pair calibrated: the calibration fits that pair as it fits the
    behind pair, and what is left is the same whole-cm rounding (0.5 cm ≈ 2°). Against
    the uncalibrated prior (1 cm), on the calibrated sweep's 324 beside draws: median
    RMS gap 1.133 → 1.113 cm, better in 178, worst 2.69 → 2.88 cm (with the 0.15 s
    look-ahead 1.110 and 2.67; benchmarks/formation_notes.md, session 19).

    With a tilt the rays read truly, the curvature states get a prior as wide as the
    plants' tyres (±4 %: up to 21°/m, σ ≈ 12°/m), not the nominal 8°/m. Side by side
    only the difference of the two robots' drifts shows, and with the narrow prior a
    pair drifting 15°/m and −13°/m (draw 325, straight) had learned two thirds of it
    after 8 s, while the follower held a heading 3–5° wrong and its side gap opened to
    2.7 cm; with 20°/m it has it in 4 s (RMS gap 1.10 → 0.75 cm). With the side-gap
    integral as it was, the sweep (324 beside draws): prior 12, 16, 20, 28: median
    1.071, 1.036, 1.030, 1.041 cm (from 1.110; 28: one run over 3 cm). Uncalibrated,
    a start tilt the pair reads falsely is taken for curvature: at 16°/m world draw
    235 learned +22 and −25°/m where its tyres curve 8 and 10°/m the same way, yawed
    45° unseen and held its leader (path 17 %).

    The odometry's position noise is the uncalibrated beside's (1 cm/√s, see
    ``beside_noise``): calibrated sweep, 324 beside draws, median 0.993 → 0.948 cm,
    worst 2.25 → 2.03."""
    chain_beside_noise: FilterNoise = FilterNoise(  # noqa: RUF009 - frozen
        pair_bias_sigma_cm=1.0,
        curvature_states=False,
        odometry_position_sigma_cm_per_sqrt_s=_BESIDE_ODOMETRY_SIGMA_CM_PER_SQRT_S,
    )
    """Beside, a follower whose predecessor is a follower: the same, without the curvature
    states. Its predecessor's corrections (heading in, surges along the track) are
    transients the motion model's lag does not follow; as curvature they compounded
    down the chain (a chain of 10 beside, nominal plants, `benchmarks/chain.py --seeds 5`:
    with them in every follower no course within 3 cm, worst 6.08 cm, the head's path
    down to 31 %; without them past the first, 4 of 6, worst 3.92). The first keeps them:
    on the varied plants of the two-robot sweep they are worth the beside worst run
    5.27 → 4.10 cm (seed 1: 6.11 → 4.49).

    The odometry's position noise is the first follower's (1 cm/√s, ``beside_noise``):
    with the first follower's alone lowered, the chain's beside reverse row went 1.24 →
    2.88 cm (follower 9, its head's path 90 → 82 % of the pair's); with every follower's,
    `chain.py --formation beside`: every row 0.75–0.96 cm (0.89–1.76 before), reverse
    0.88, the head's path 89–96 %."""
    speed: PidGains = PidGains(kp=3.0, ki=0.6, kd=0.0, out_limit=100.0)  # noqa: RUF009 - frozen
    """Speed channel: % per cm of gap error (behind) or along-track slip (beside)."""
    integral_limit_pct: float = 15.0
    lateral_gain_per_s: float = 1.0
    """Behind: how fast the leader's line-of-sight offset is steered away."""
    heading_gain_per_s: float = 1.5
    chain_heading_gain_per_s: float = 1.0
    """Beside, the heading gain of a follower whose predecessor is a follower. Each link
    of a chain passes on its predecessor's yaw through a loop with lag; at 1.5 the
    overshoot compounded link by link (a chain of 10 beside: worst follower 7.2 cm over
    three seeds, 2 collisions; 1.0: 3.0 cm, none; benchmarks/chain.py)."""
    beside_own_turn_share: float = 0.5
    """Beside, the share of the follower's own heading correction (its turn beyond the
    leader's) that the speed feed-forward answers at the lateral arm, times the
    direction-of-travel blend (none standing still). A follower of a follower answers
    none of it. Measured, the pair beside (robustness sweep's half, world plants, 108
    draws; then 120 runs of the standard courses on other plants, ``--vary`` 1000–1019):
    1 (the whole correction, at any speed): 4 runs over 3 cm, worst 4.08 cm, 1 short of
    path; 8 over, worst 30.97 cm. **0.5: 0 over, worst 2.88 cm, 0 short; 2 over, worst
    4.34 cm.** 0.6: 1 over, 3.09; 4 over, 5.26. 0: 3 over, worst 4.63 cm, 3 short; 1
    over, 3.09. Calibrated, 0.5 raised the worst run 2.73 → 3.00 cm (draw 121, circle)."""
    chain_head_speed_share: float = 0.35
    """Beside, the share of a follower of a follower's speed feed-forward taken from the
    chain's head rather than from its predecessor's command. Fed its predecessor's
    command alone, each link passes on the swing it was given plus its own correction
    (a neutral string at best: speed swings grew from 37→23 % at the first follower to
    +76→−99 % at the seventh, chain of 10 beside, stop and go). Any share damps the
    swing link by link; too large a share leaves a follower blind to its predecessor's
    own manoeuvres. ``chain.py`` beside, 20 seeds × 6 courses (120 runs, the worst
    follower's RMS gap; with the turn feed-forward of ``_track``): 0.2: 2 runs over 3 cm
    (worst 5.24); **0.35: none (worst 2.38 cm, p50 0.85)**; 0.5: 2 over (backing up,
    13.9 cm). 0 (10 seeds): 4 over, worst 4.95 cm; 0 without that fix, as before, 20
    seeds: every course failed, 8 collisions. These were measured before the first
    follower's own-turn share (``beside_own_turn_share``); with it, 0.35 leaves 3 runs
    over 3 cm, all backing up (worst 7.72 cm, 4 loss events; p50 1.02)."""
    side_gap_gain_per_s: float = 0.8
    """Beside: the rate the side-gap error is closed at by heading in (the heading asked
    is this × error / speed), with the three settings below. The heading loop under it
    runs at 1.5/s (``heading_gain_per_s``), and this outer loop has to stay well below
    that: s² + 1.5 s + 1.5·g is damped 0.79 at 0.6, 0.68 at 0.8 and 0.61 at 1.0, before
    the wheels' lag and the loop's period take their share. Measured on the world
    sweep's 324 beside draws (median RMS gap, runs over 3 cm, worst): 0.6 (before)
    1.502 cm, 2, 3.32; 0.8 alone 1.372, 3, 3.44; 1.0 alone 1.353, 3, 3.94; **0.8 with the
    14° bound, the start prior and the 10 cm/s floor: 1.367, 0, 2.80**; 1.0 with them
    1.322, 1, 3.38 (and a loss event). On the sweep drawn with seed 1 (324 other
    beside draws): 1.590 → 1.445, over 3 cm 4 → 0, worst 3.68 → 2.99, none short of
    80 % path (1 before). Calibrated: 0.948 → 0.923, worst 2.03 → 1.94 (seed 1: 1.030
    → 0.983). Fresh plants (``plants.py``, 120 runs): p50 1.13 → 1.02, worst 2.78 →
    2.24; calibrated 0.45 → 0.41, worst 1.18 → 1.02.
    Why not 1.0: ``formation.py``'s stiffer wheel loop (speed_kp 1.5) beside went
    0.55 → 3.31 cm worst and 4 of 6 rows at 1.0 (0.64, 6 of 6 at 0.8), and the fast
    wheels 0.51 → 1.20: the sweep's plants are only as quick as the nominal one or
    slower, and a real robot's loop may be quicker."""
    side_gap_speed_floor_cm_s: float = 10.0
    """…and the least speed that heading is worked out for (the formation's speed
    below it). At a crawl the side gap closes too slowly to need a heading, but the
    heading asked grows as 1/speed: at 5 cm/s world draw 357 (a flank pair reading
    4.4 cm apart, the leader setting off at 12 %) was asked the whole 14° for a 2.4 cm
    error, turned to +30° by the time the leader was at 25 %, and swung the side gap
    −7 / +5 cm (3.00 cm RMS; 2.74 at 10 cm/s). 15 cm/s: median 1.434 (world sweep)."""
    heading_max_deg: float = 14.0
    """Beside: the largest heading the side-gap P term asks for (10° before). With the
    other three settings of ``side_gap_gain_per_s``, on the world sweep's beside draws:
    10°, median 1.386 cm and 2 runs over 3 cm (worst 3.42); 14°, 1.367 and none. 18°
    (measured with a gain of 1.0 and a 5 cm/s floor): 2 over, 2 short of 80 % path."""
    side_gap_ki_per_s2: float = 0.15
    """Beside: integral gain on the side gap (rate per cm·s), against a steady bias."""
    calibrated_side_gap_ki_per_s2: float = 0.04
    """Beside, the flank pair calibrated (and the curvature states on, not a follower of
    a follower): the integral's gain. What it answers is mostly gone there: the pair
    reads no false tilt to speak of, and the filter learns each robot's unseen curvature
    quickly (``calibrated_beside_noise``); what it still did was overshoot, wound up
    while the curvature was being learned. Measured on the calibrated sweep's 324
    beside draws (with that prior): 0.15 → 0.04, median RMS gap 1.030 → 0.997 cm, mean
    1.093 → 1.040, worst 2.35 → 2.22, better in 219; 0.08: 1.013, 0.02: 0.998, none:
    1.038. Uncalibrated the full gain stays: 0.08 there took the world sweep's beside
    median 1.566 → 1.599 cm."""
    calibrated_side_gap_integral_band_cm: float | None = 2.0
    """…and, calibrated, the integral runs only while the side-gap error is within
    this: a larger one is a swing, not a bias, and the small gain took long to unwind
    what a swing wound up (sweep seed 1, draw 451: a start 13° yawed swung the side
    gap out to +11 cm, and the wound-up integral then held it 3–3.5 cm short for 10 s,
    5.34 cm RMS; banded, 1.71). Uncalibrated there is no band: a false tilt can hold
    the error past any such band, and the integral is what closes it. Measured (324
    beside draws each): sweep seed 0, median 0.997 → 0.993 cm, mean 1.040 → 1.035,
    worst 2.22 → 2.25; seed 1, mean 1.067 → 1.047, worst 5.34 → 2.17 (runs over 3 cm
    1 → 0); a 3 cm band: seed 1 worst 4.86."""
    side_bias_max_deg: float = 10.0
    """Beside: the most heading the integral may add past ``heading_max_deg``. A tilt
    the flank rays read falsely (two Sharps' unequal gains) shifts the estimated heading
    by as much as 10°; with the integral inside the heading bound, a follower so biased
    held a 5 cm side-gap error for a whole run."""
    swing_detune: bool = True
    """Beside: a heading loop that swings has its gains (heading and side gap) cut by
    ``swing_cut``, down to ``swing_floor``, and they grow back to 1 over
    ``swing_recover_s`` once it has stopped. A swing is the heading error changing sign
    after a peak past ``swing_deg``; ``swing_count`` of them within ``swing_window_s``
    cut the gains. The loop (1.5/s) sits near its margin, and a slow radio or wheels
    slower than the law assumes put it past: at 100 ms each way, robustness seed 0 draw
    505 (straight beside, wheels lagging 0.34 s) swung ±20–25° every 2 s and held the
    leader to 76 % of its path (3.51 cm RMS). Fixed softer gains cost more without
    latency than they save with it (benchmarks/formation_notes.md, session 23): this
    acts only on a loop that is swinging. The world sweep's beside draws (seed 0), with
    the radio delayed on every 5th draw (``benchmarks/latency.py``'s 65; median / worst
    RMS gap, runs over 3 cm, lowest path):

    ============== ============== ======================== =========================
    detune         0 ms (324)     60 ms                    100 ms
    ============== ============== ======================== =========================
    off            1.367 / 2.80   1.584 / 2.64, 0, 80.1 %  1.644 / 3.51, 2, 76.5 %
    12°, 6 in 8 s  1.367 / 2.80   1.550 / 2.57, 0, 84.6 %  1.636 / 3.04, 1, 79.9 %
    ============== ============== ======================== =========================

    With no latency it acted on 12 of the 324 draws (4 better; mean 1.430 → 1.432 cm),
    and the random operators' beside runs are as without it. Four swings within 5 s
    (and no driving-forward condition) did more at 100 ms (0 short, lowest 81.9 %)
    but also cut the gains on the swing a reverse leaves: a random operator's draw 87
    went 2.32 → 4.75 cm RMS, its side gap drifting to 27 cm while detuned."""
    swing_deg: float = 12.0
    swing_count: int = 6
    swing_window_s: float = 8.0
    swing_cut: float = 0.7
    swing_floor: float = 0.5
    swing_recover_s: float = 10.0
    lead_s: float = 0.15
    """Control acts on the estimate this far ahead (the wheels' lag). The look-ahead
    relaxes both robots' last reported rates toward their last commands through the
    nominal lag, not each plant's own, and beside the heading loop sits close to its
    limit: a heading gain of 2.0/s, or a look-ahead of 0.3 s, each took the calibrated
    beside median past 1.4 cm, with the follower yawing back and forth. Measured on the
    calibrated sweep (324 draws each formation, with ``calibrated_beside_noise``):
    0.2 → 0.15 s, median RMS gap behind 1.015 → 0.982 cm, beside 1.133 → 1.110, worst
    2.69 → 2.67, lowest leader path 85 → 89 %. At 0.1 s (without that prior) beside
    1.105, but one run at 3.45 cm and 76 % of its path (benchmarks/formation_notes.md,
    session 19)."""
    centre_gap: bool = True
    """Behind, the gap held is the plate's centre's, along the follower's heading (the
    formation's place, and what the speed feed-forward already predicts), not the
    pair's mean range, which is the plate's range on the follower's axis: the two
    differ by the lateral offset × tan ψ on every turn. Measured (robustness sweep,
    324 behind draws each): calibrated median RMS gap 1.145 → 1.117 cm, better in 207;
    world plants 1.256 → 1.267 cm, mean 1.385 → 1.372, better in 192; the nominal
    courses behind better on all six (formation.py: sharp turn 0.34 → 0.25 cm). Its
    cost: at 25–30° of tilt the centre's gap carries the lateral estimate's jumps ×
    tan ψ (robustness draw 444, circle: 1.97 → 2.31 cm). Shrinking the term by the
    lateral σ, or holding the near ray off the guard's slow zone, measured worse."""
    reverse_blend_cm_s: float = 3.0
    reverse: ReverseGains = ReverseGains()  # noqa: RUF009 - frozen
    max_speed_pct: int = 100
    max_rotation_pct: int = 60
    tracking_band_cm: float = 2.0
    tracking_band_deg: float = 5.0
    stale_after_s: float = 0.5
    lost_after_s: float = 0.6  # no usable reading this long, or sigma past the limits: lost
    lost_gap_sigma_cm: float = 8.0
    lost_heading_sigma_deg: float = 25.0
    reacquire_steps: int = 2
    init_readings: int = 3
    """The estimate starts only from this many consecutive valid pairs that agree…"""
    init_spread_cm: float = 3.0
    """…within this, in both their mean and their difference (one spike never starts it)…"""
    init_outliers: int = 1
    """…and among the last ``init_readings`` + this many, this many may disagree: one
    spike no longer holds a re-acquisition back for three steps, with the leader held."""
    escape_speed_pct: int = 12
    """Not locked on and nearer than 10 cm: back away (behind) or creep on (beside)…"""
    escape_rotation_pct: int = 8
    """…beside, turning away from the leader at this rate."""
    nose_near_cm: float = GuardConfig.side_stop_cm
    """Beside a standing leader, the front ranger this near (where the guard stops a
    side closing at the nose)…"""
    escape_converge_cm: float = GuardConfig.converge_cm
    """…and this much nearer than the rear one (the guard's test for "closing")…"""
    tail_near_cm: float = GuardConfig.fold_cm
    """…with the rear one this near (the guard's latch: no turn swinging the tail in):
    back out (``_nose_in_standing``) while the rear stays this near…"""
    nose_clear_cm: float = GuardConfig.slow_cm
    """…the front within this and the nearer…"""
    nose_backing_max_s: float = 4.0
    """…for at most this long (the leader waits meanwhile)."""
    nose_fold_cm: float = GuardConfig.fold_cm
    """Beside a standing leader, the front ranger this near (the guard's fold-back
    latch: the leader's guard holds the leader for it, this follower's vetoes a turn
    toward it) and ``escape_converge_cm`` nearer than the rear, the rear farther than
    ``tail_near_cm`` (and on the leader)…"""
    nose_square_after_s: float = 1.0
    """…this long, locked on and the law not turning the nose out by
    ``nose_law_turning_pct`` or more (it squares up in about 1 s when its estimate has
    the heading right): turn the nose out on the spot (``_nose_in_fold``)…"""
    nose_law_turning_pct: int = 8
    """(The law's own turn out, from this: a few % is under the wheels' stiction.)"""
    nose_square_pct: int = 15
    """…at this rotation, until the front reads beyond ``nose_clear_cm`` or no nearer
    than the rear, for at most ``nose_backing_max_s``…"""
    nose_wait_s: float = 1.0
    """…then stand until the leader moves, for at most this long."""
    one_ray_lost_s: float = 1.5
    """Locked on, with one ray on the leader this long: lost, search toward that ray."""
    single_ray_search: bool = True
    """Not yet locked, with one ray on the leader: turn toward that ray's side."""
    search_rotation_pct: int = 15
    search_time_s: float = 4.0
    switch_aim_deg: float = 3.0
    """After a switch of formation, turning toward the leader stops this near the middle
    of the turns that show the new pair its face."""
    switch_fit_cm: float = 10.0
    """After a switch, a start pair must read within this of what the carried leader
    would give each ray (odometry over a switch errs by a few cm; a wall does not fit)…"""
    switch_move_fit_cm: float = 15.0
    """…and on a move's last leg or after it (a metre of dead reckoning), within this."""
    switch_tilt_fit_cm: float = 6.0
    """…and the two rays' difference within this of the carried leader's (≈ 23° of tilt
    at the pair's 14 cm): a ray just past the flank's rear end read 34 cm beside its
    partner's 20, each within the fit, and the follower locked on at 56° of tilt and
    drove off the face (``switch.py --seed 1``, draw 21)."""
    switch_move_near_cm: float = 45.0
    """After a move, one ray reading within this (and its partner nothing) is taken as
    the leader's face with the other ray just off it: the follower turns toward it."""
    start_in_other_place: bool = True
    """A fresh start (the formation started from off, or again after a stop) whose pair
    reads nothing at its first status while the other formation's pair reads a pair:
    the follower stands in the other formation's place (the robots are placed behind
    at launch; a stop ends a formation where it was). It locks on there, holding still
    and the leader held, and then switches to the formation asked, as the operator's
    switch would (``switch_formation``: the planned move). One that may not move (a
    chain, or ``move_after_switch`` off) holds there, the leader held, and says where
    to place it. Off, or not locked within ``start_in_other_place_s``: it starts in
    the formation asked and searches, as before (at launch, ``n`` had the follower
    turn on the spot looking for its leader, "leader lost" counted 4–6 times, and the
    leader held for over 40 s; operator check, session 29)."""
    start_in_other_place_s: float = 2.0
    move_after_switch: bool = True
    """After a switch that no turn on the spot can answer (behind ↔ beside), drive the
    follower to the new formation's place on both tracks, the leader held
    (``transition.py``); off: hold still and tell the operator where to place it.
    A pair only: in a chain of three or more each follower holds and tells. Moving
    one follower after the other (session 24, since removed), dead reckoning through
    two moves erred by 10–20 cm, a second follower drove into the first, and a first
    drove out sideways into a second left standing by an earlier switch: the plan
    knows only the predecessor, and the left side has no ranger."""
    move: MoveConfig = field(default_factory=MoveConfig)
    move_guided: bool = True
    """Run the move on a filter of its own (the guide, ``_guide_step``): seeded at the
    switch with the old formation's estimate, its covariance and both robots' learned
    curvatures, carried through the move and corrected on the first leg by what the
    right-side pair sees: to beside, the leader's rear plate as the follower drives out
    past it (its distance, tilt and left end); to behind, the flank it backs along (its
    rear end). Off, the move is dead reckoning on both tracks from the switch.

    On ``switch.py`` (80 draws, seeds 0 and 1, pairs), locked on 75 + 73 of 160
    switches to beside and 70 + 69 to behind without it; with it (and the tilt fit and
    heading prior) 80 + 79 and 80 + 80, none on a wrong face, no contact. To beside
    the move ended 3.0 cm / 6.6 cm / 8.2° off (along, across, heading; the median of
    40 draws) without it, worst 12.8 / 17.4 / 22.5; with it 1.6 / 2.6 / 4.0, worst
    5.9 / 7.9 / 12.0."""
    move_heading_prior_min_deg: float | None = 2.0
    """At the lock after a switch, the guide's relative heading is a prior on the new
    filter's (its own σ, at least this; None: none). The flank pair, uncalibrated,
    reads up to 15° of false tilt at the 25 cm a move leaves it: locked on that, a
    follower turned 40° into its leader closing the gap (draw 58, on a version without
    this prior: 3.1 cm from it). On ``switch.py``'s 80 draws, the four least body gaps
    to beside 4.9, 5.5, 6.6, 7.2 cm → 5.0, 7.3, 8.2, 8.4 cm. (Gated, as "placed
    parallel" is: a pair that reads a clear tilt overrules it.)"""
    search_clear_rangers: tuple[int, ...] = _GUARD.front
    """Behind, the front rangers (aa, bb, cc: the guard's ``front``) that must read clear
    of the leader before the search turns: turning, the front corners swing…"""
    search_clear_cm: float = _GUARD.slow_cm
    """…and nearer than this (the guard's slow zone; its corner veto is at 11 cm) the
    follower first backs straight off, rather than wait on a veto."""
    slow_start_cm: float = 3.0
    """Leader slow-down (moderate by design: a leader that crawls "wins" by standing
    still). It starts once the follower lags by more than this (behind, the gap error;
    beside, the along-track slip), above the rangers' noise…"""
    slow_span_cm: float = 10.0
    """…and reaches ``min_leader_scale`` this much further."""
    slow_heading_start_deg: float = 30.0
    slow_heading_span_deg: float = 30.0
    slow_edge_margin_cm: float = 1.0
    """Slow down when a ray's hit is estimated within this of the plate's edge."""
    min_leader_scale: float = 0.7
    curvature_feedforward: bool = True
    """Steer by the filter's estimate of each robot's unseen curvature (a tyre mismatch
    the counters miss): the follower's own is taken off its rotation command, the
    leader's added to the leader's turn rate (``steering_curvatures_per_cm``). Without
    it the lateral law's P term alone answered a constant drift, and the follower rode
    off the plate's centre; backing up the drift made the worst runs (calibrated sweep,
    216 draws: worst RMS gap 3.55 → 2.73 cm, runs over 3 cm 3 → 0; see
    benchmarks/formation_notes.md)."""
    beside_speed_margin_pct: float | None = 25.0
    """Beside: the most the follower's speed may differ from what the leader's motion
    alone asks of it on its concentric circle (None: unbounded). The rest, its own turn
    fed forward at the 42 cm arm and the slip's PI, is a correction, and 25 points is
    7 cm/s of it. Unbounded, calibrated draw 511 was sent 83 % beside a leader at 36 %
    and stood 18 s nosed into the leader's corner (path 37 %; bounded 96 %). The speed
    integrator does not wind up while the band holds the output."""
    back_ranger: bool = True
    """Behind: the leader's rear ranger (ff) reading this follower's front is fused as a
    third range (``LeaderPoseFilter.back_update``); False: not used. The pair
    sees the plate's range and tilt, not where along it the rays hit: on a sustained
    turn the follower rode 4–5 cm off the plate's centre unseen, the plate 25° turned,
    and the plate's centre was 2.3 cm further than the pair's mean range held at 17."""
    start_aligned_sigma_deg: float | None = 1.5
    """Behind: the followers are placed in formation, parallel to their predecessor within
    this (None: no such assumption); see ``LeaderPoseFilter.initialize``."""
    beside_start_aligned_sigma_deg: float | None = 8.0
    """Beside, the same prior, wider: the robots are placed side by side and roughly
    parallel (the sweeps start within ±15° yaw, σ 8.7°). An uncalibrated flank pair's
    tilt is the heading plus the pair's bias, and at the first lock nothing else tells
    the two apart; with this prior a part of a large tilt is taken as bias from the
    start, before the side gap's drift has confirmed it (gated at 2.5 σ, 20°). It
    matters with the stiffer side-gap loop: alone, on the world sweep, 1.502 → 1.504
    cm, runs over 3 cm 2 → 3; without it but with the other three, 1.378 and 2 over
    (worst 3.16; with it 1.367, none). Measured with a gain of 1.0 and a 5 cm/s floor,
    4° against 8°: on that sweep none over against none, on the seed-1 sweep 5 over and
    3 short of path against 1 and 1."""
    speed_gains: bool = True
    """The speed feed-forward takes each robot's own speed per %, learned from its path
    counter (``RobotOdometry.speed_gain``): the leader's speed is its command times its
    gain, and the follower is sent that speed over its own. At the nominal scale a
    follower 8 % slow behind a leader 7 % fast was sent the leader's %, and its speed
    integrator took most of the run to make up the difference (the straight course,
    nominal otherwise: 0.93 → 0.48 cm RMS; stop and go 1.37 → 0.87). Measured on the
    robustness sweep's 324 behind draws: calibrated median 1.117 → 1.034 cm, better on
    all nine courses; world plants 1.267 → 1.215. Behind only: beside the side gap is
    held by heading, and speed moves only the along-track slip; there it measured no
    gain (calibrated median 1.152 → 1.171, world 1.606 → 1.627, 151–160 of 324 runs
    better) and moved two runs each past a target (calibrated draws 121 and 511 to
    3.15 and 3.02 cm; world draw 309 to a stand-off at a stop, path 50 %). Turn rates
    keep the nominal scale: scaled too, and in the tracks' extrapolation, behind
    measured worse (median 1.057)."""

    def odometry(self) -> OdometryConfig:
        """The odometry settings both robots' tracks use."""
        return OdometryConfig(
            cm_s_per_pct=self.cm_s_per_pct,
            rad_s_per_pct=self.rad_s_per_pct,
            command_lag_s=self.command_lag_s,
            learn_speed_gain=self.speed_gains,
        )

    @property
    def cm_s_per_pct(self) -> float:
        """Wheel speed per % of speed command."""
        return self.wheel_speed_mps_at_100

    @property
    def rad_s_per_pct(self) -> float:
        """Spin rate per % of rotation command (r = 100 % ≈ 156 °/s by default)."""
        return spin_rate_per_pct(self.wheel_speed_mps_at_100, self.track_m)

    def filter_noise(
        self, mode: FormationMode, *, calibrated: bool, follows_a_follower: bool
    ) -> FilterNoise:
        """The estimator's noise for a formation, by the rangers' calibration; beside, a
        follower of a follower's without the curvature states."""
        if mode is FormationMode.BEHIND:
            return self.noise if calibrated else self.uncalibrated_noise
        if mode is FormationMode.BESIDE and follows_a_follower:
            return self.chain_beside_noise
        return self.calibrated_beside_noise if calibrated else self.beside_noise

    def start_aligned_sigma(self, mode: FormationMode) -> float | None:
        """The "placed parallel" prior at a follower's first lock, by formation (°)."""
        if mode is FormationMode.BEHIND:
            return self.start_aligned_sigma_deg
        return self.beside_start_aligned_sigma_deg

    def side_gap_integral(
        self, calibrated: bool, follows_a_follower: bool
    ) -> tuple[float, float | None]:
        """Beside: the side-gap integral's gain and the error band it runs in (None: any
        error), by the flank pair's calibration. A follower of a follower has no
        curvature states, and keeps the full integral."""
        if calibrated and not follows_a_follower:
            return self.calibrated_side_gap_ki_per_s2, self.calibrated_side_gap_integral_band_cm
        return self.side_gap_ki_per_s2, None

    def geometry(self, mode: FormationMode) -> PairGeometry:
        """The sensing geometry of ``mode``."""
        build = behind_geometry if mode is FormationMode.BEHIND else beside_geometry
        args = (self.robot_length_cm, self.robot_width_cm, self.sensors.spacing_cm)
        return build(*args, self.reference_gap_cm)


BACK_RANGER = 5
"""ff, the rear-centre ranger (status field order aa … ff; the spec's default layout)."""


def _carried(state: State, d_own: State, d_lead: State) -> State:
    """The leader's pose relative to the follower after each robot moved by its increment."""
    return compose(compose(inverse(d_own), state), d_lead)


def _without_estimate(
    speed: int, rotation: int, state: ControlState, reason: str
) -> FollowerCommand:
    """A command no estimate stands behind (opening the gap, searching): its terms carry
    only the outputs, and the leader waits."""
    terms = ControlTerms(
        None, None, PidTerms(output=speed), PidTerms(output=rotation), state, reason
    )
    return FollowerCommand(speed, rotation, terms, leader_speed_scale=0.0)


def _seen_cm(reading_cm: int, range_max_cm: int) -> float:
    """A ranger's reading as a distance to compare two by: "nothing" (0, or past the
    range) is infinitely far; under 10 cm it stays as read (near, or nearer)."""
    return float(reading_cm) if 0 < reading_cm <= range_max_cm else math.inf


def _held(reason: str, told: bool) -> FollowerCommand:
    """Still, the leader held, at a switch's dead end: ``reason`` is also said to the
    operator as a warning unless it was already (``told``)."""
    notice = None if told else f"{reason} (the leader is held)"
    return replace(_without_estimate(0, 0, ControlState.LEADER_LOST, reason), notice=notice)


class DefaultController:
    """Simultaneous speed and rotation from an estimated leader pose, with feed-forward.

    Each step: advance a lag model of both robots' commands, predict the
    leader's relative pose (EKF) with that motion, correct it with the two
    rangers (range gate, spike gate, edge pseudo-measurements), then compute
    speed = leader feed-forward + gap PI and rotation = a look-ahead law (behind;
    backing up, the reversing law) or a heading cascade (beside). Lost: stop, rotate
    toward its last bearing for a bounded time; never drive without a fix.
    """

    name = "default"

    def __init__(self, config: DefaultConfig | None = None) -> None:
        self.config = config or DefaultConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the leader, integrators and both robots' tracks.

        Reset in the middle of a move to the new place (the operator selected the
        formation again, or re-armed it after a break), the follower stands where no
        formation holds it, its pairs pointed at whatever face of the leader the
        move left them: started afresh there, it locked on the rear plate as if it
        were the flank and drove on it at 65 % (review, session 24). It holds, the
        leader held, and says so, until the formation is selected again once the
        operator has been told (a stale status mid-move, too: the tracks may have
        missed motion)."""
        was_unplaced = getattr(self, "_unplaced", False)
        untold = was_unplaced and not getattr(self, "_unplaced_told", False)
        interrupted = getattr(self, "_move", None) is not None or untold
        self._mode: FormationMode | None = None
        self._filter: LeaderPoseFilter | None = None
        self._own = RobotOdometry(self.config.odometry())
        self._leader = RobotOdometry(self.config.odometry())
        self._leader_packet: Telemetry | None = None
        self._back_reading: tuple[int, float] | None = None
        """The leader's rear ranger's newest reading not yet fused, and when it was read."""
        self._anchor_s: float | None = None
        """Time of the follower packet the filter's estimate refers to."""
        self._anchor_poses = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        """Both tracks' poses at the anchor *as used then*: later increments start from
        them, so an extrapolation the next packet corrects is corrected in the estimate."""
        self._integral = 0.0
        self._side_integral = 0.0
        """Beside: the side-gap error integrated over time while moving (cm·s)."""
        self._detune = 1.0
        """Beside: the heading loop's gain factor (1: as configured; see ``swing_detune``)."""
        self._swing_peak = 0.0
        """The signed peak of the heading error's current excursion (deg)."""
        self._swings: list[float] = []
        """When the heading error changed sign after a peak past ``swing_deg`` (since
        the last cut, within ``swing_window_s``)."""
        self._last_swing_s: float | None = None
        self._prev_error: float | None = None
        self._last_seen_s: float | None = None
        self._lost_since_s: float | None = None
        self._search_sign = 0.0
        self._valid_pairs = 0
        self._ever_locked = False
        """Locked on since the formation started (the first lock may assume the robots
        were placed in formation; a re-acquisition may not)."""
        self._turned = False
        """The follower was commanded to turn before its first lock (a search): it is no
        longer as it was placed, so "placed parallel" no longer holds. (Backing straight
        off a near reading keeps its heading.)"""
        self._recent_pairs: list[tuple[int, int]] = []
        """The last consecutive valid pairs, for a consistent initialisation."""
        self._both_seen_s: float | None = None
        """When both rays last read the leader (a valid pair)."""
        self._one_ray_side = 0.0
        """+1: only the left/front ray sees the leader now; −1: only the right/rear."""
        self._near_steps = 0
        """Steps in a row with a ray of the formation's pair under 10 cm (``_too_near``)."""
        self._backing_out_s: float | None = None
        """Since when it backs out, its nose on a standing leader (``_nose_in_standing``)."""
        self._nose_in_steps = 0
        """Steps in a row that read the nose so, before it backs out…"""
        self._backing_spent = False
        """…unless it backed out for ``nose_backing_max_s`` since they last read otherwise."""
        self._squaring_s: float | None = None
        """Since when it turns its nose out, standing beside (``_nose_in_fold``)…"""
        self._fold_since_s: float | None = None
        """…since when the readings have said so…"""
        self._squaring_spent = False
        """…unless it turned for ``nose_backing_max_s`` since they last said otherwise…"""
        self._squared_s: float | None = None
        """…and when the turn cleared the nose (it then waits for the leader to move)."""
        self._turn = reversing.LeaderTurnScale()
        self._trusted = False
        """At the last step the estimate was locked on and not declared lost: then it,
        with both tracks' poses at its anchor, is what a switch of formation carries."""
        self._switch_fix: tuple[State, State, State] | None = None
        """Switched from the other formation: its last fix, which both tracks carry to
        now, until the first lock in this one (None: not switched)."""
        self._switch_told = False
        """The operator was told where to place the follower after the switch."""
        self._found_after_told = False
        """…and then it locked on after all: the next command says so, once."""
        self._switched = False
        """This formation began with a switch from the other (not placed in it)."""
        self._switch_refused: tuple[float, float] | None = None
        """After a switch, a start pair that did not fit where the leader is (s1, s2)."""
        self._switch_waiting_since_s: float | None = None
        """After a switch, since when the rays should see the leader but do not."""
        self._move: Move | None = None
        """After a switch: the move to the new formation's place, under way."""
        self._moved = False
        """After a switch, the move was made (or given up): it is not planned again."""
        self._move_refused = False
        """After a switch, the move's path would not have kept the bodies clear."""
        self._unplaced = interrupted
        """Reset (or a stale status) mid-move: hold and tell; the first reset after the
        operator was told starts afresh."""
        self._unplaced_told = False
        self._in_pair = True
        """The formation is this follower and its leader alone (only a pair moves)."""
        self._rangers_calibrated = False
        """The follower's rangers were calibrated (the last step's inputs)."""
        self._guide: LeaderPoseFilter | None = None
        """After a switch, until the lock: the move's own filter on the leader (the
        right-side pair's), seeded with the last fix (``move_guided``)."""
        self._placed_for: tuple[FormationMode, float] | None = None
        """Started where the other formation's pair reads the leader: the formation asked
        and when the start was found so (``start_in_other_place``)."""
        self._start_checked = was_unplaced or interrupted
        """The first status of a fresh start was looked at for that (never after a move
        was interrupted: the pairs point at whatever face of the leader it left them)."""
        self._placed_told = 0
        """0: nothing said yet; 1: the lock-on said; 2: where to place it said."""

    def switch_formation(self) -> None:
        """The operator switched formation with the robots stepped all along: start the
        new formation afresh, but keep both robots' tracks and the last fix on the leader.

        From them the follower knows where its leader is: it turns toward it if a turn
        on the spot would show the new pair the leader's face, and otherwise holds
        still and says where the leader is. Afresh, a follower behind its leader
        switched to beside saw nothing on its flank; a stray flank reading sent the
        beside search turning it away, and back behind it could not find its leader
        again, with the leader held (operator check, session 22)."""
        flt, old_mode = self._filter, self._mode
        fix = self._switch_fix
        # The estimate a new guide starts from: the formation's, locked on; else (a switch
        # mid-move, before the lock) the guide of the move under way, if any.
        source = self._guide
        if self._trusted and flt is not None and flt.initialized:
            fix = (flt.state, *self._anchor_poses)
            source = flt
        guided = self.config.move_guided and self._may_move() and self._anchor_s is not None
        guide = None
        if guided and source is not None and old_mode is not None:
            guide = self._seeded_guide(
                source, same_pair=source is not flt or old_mode is FormationMode.BESIDE
            )
        kept = (self._own, self._leader, self._leader_packet, self._anchor_s, self._anchor_poses)
        calibrated = self._rangers_calibrated
        self.reset()
        self._unplaced = False  # a switch mid-move plans afresh from where it is
        self._own, self._leader, self._leader_packet = kept[:3]
        # Both tracks at the last packet, as used then: the guide is carried from there.
        self._anchor_s, self._anchor_poses = kept[3:]
        self._rangers_calibrated = calibrated
        self._switch_fix = fix
        self._switched = True
        self._guide = guide

    def _seeded_guide(self, source: LeaderPoseFilter, same_pair: bool) -> LeaderPoseFilter:
        """The guide of the move a switch to ``self._mode``'s other is about to start (the
        mode is still the old one): a filter on the right-side pair, on the face it will
        see first (to beside: the rear plate, the follower turned out past it; to behind:
        the flank), seeded with ``source``'s estimate, its covariance, and both robots'
        curvatures as it has learned them (a tyre mismatch is the robot's own: an unseen
        9° over a 45 cm leg was what left the move 15 cm off); with its ranger offsets
        too if ``source`` read the same pair (the beside filter, or a guide)."""
        cfg = self.config
        geometry = cfg.geometry(FormationMode.BESIDE)
        if self._mode is FormationMode.BEHIND:
            args = (cfg.robot_length_cm, cfg.robot_width_cm, cfg.sensors.spacing_cm)
            geometry = side_pair_on_rear_geometry(*args, cfg.reference_gap_cm)
        noise = cfg.filter_noise(
            FormationMode.BESIDE, calibrated=self._rangers_calibrated, follows_a_follower=False
        )
        # A run of "spikes" is never believed: on a move, nothing else should be there.
        guide = LeaderPoseFilter(geometry, replace(noise, spike_accept_after=1_000_000))
        guide.seed(source, sensors=same_pair)
        return guide

    def _guide_step(self, tel: Telemetry) -> None:
        """The guide, already carried to this follower packet (the anchor), gives the
        move its fix; on the move's first leg it is corrected with the right-side pair
        first. It lives until the lock (or a reset, or a stale status).

        After the first leg the pair sees only the face the new formation locks on
        (to beside, the flank), and the lock's fit is the check that it is the leader:
        the guide is not corrected there, only carried (its curvatures applied). Nor
        once its readings stop agreeing with it (``divergent``): then it is carried."""
        guide = self._guide
        assert guide is not None
        if self._correcting_guide():
            readings = self._readings(tel, FormationMode.BESIDE)
            seen = [r is not None for r in readings]
            ray = guide.geometry.rays[0 if seen[0] else 1]
            # One ray alone: taken only where the guide has it on the face (its partner
            # then just past the edge). Elsewhere it is a spike or something else: the
            # guide is not the formation's filter, and does not come to believe it.
            lone_off_face = not all(seen) and (
                associate(ray, guide.geometry, guide.state) is not guide.geometry.surface
            )
            if any(seen) and not lone_off_face:
                guide.update(readings)
        self._switch_fix = (guide.state, *self._anchor_poses)

    def _correcting_guide(self) -> bool:
        """The move drives its first leg, and the guide still explains what it reads.
        Not under way yet, or turning on the spot: only carried. Turning, the pair sweeps
        the plate at a steep angle, where one ray at 21 cm (its partner blank) tilted
        the estimate 11° and the turn stopped 15° short."""
        move, guide = self._move, self._guide
        assert guide is not None
        on_leg = move is not None and move.on_first_leg and not move.turning
        return on_leg and not guide.divergent()

    # -- motion -------------------------------------------------------------

    def _observe(self, odo: RobotOdometry, tel: Telemetry, t_s: float) -> None:
        if self.config.motion_source == "command":
            odo.coast(t_s)
            return
        odo.observe(
            tel.speed_pct,
            tel.rotation_pct,
            t_s,
            azimuth_deg=tel.azimuth_deg,
            path_count=tel.path_count,
            angle_count=tel.angle_count,
        )

    def _track_robots(self, inputs: FollowerInputs) -> float | None:
        """Feed both tracks; returns the time of a new follower packet (None: none)."""
        now = inputs.now_s
        lead = inputs.leader_telemetry
        if lead is None:
            self._leader.coast(now)
        elif lead != self._leader_packet:
            age = getattr(inputs, "leader_telemetry_age_s", None)
            if age is None:
                age = min(self.config.leader_packet_age_s, max(inputs.dt_s, 0.0) / 2)
            self._observe(self._leader, lead, now - age)
            self._leader_packet = lead
            if self.config.back_ranger:
                self._back_reading = (lead.distances_cm[BACK_RANGER], now - age)
        tel = inputs.telemetry
        if tel is None or not inputs.telemetry_fresh:
            return None
        t_f = now - max(inputs.telemetry_age_s, 0.0)
        self._observe(self._own, tel, t_f)
        return t_f

    def _since_anchor(self, t_s: float, hold_after_s: float | None = None):
        """Both robots' motion (own frames) from the estimate's anchor packet to ``t_s``."""
        d_own = between(self._anchor_poses[0], self._own.pose_at(t_s, hold_after_s))
        d_lead = between(self._anchor_poses[1], self._leader.pose_at(t_s, hold_after_s))
        return d_own, d_lead

    def _relative_at(self, t_s: float, hold_after_s: float | None = None):
        """The filter's estimate moved from its anchor time to ``t_s`` by both tracks."""
        flt = self._filter
        assert flt is not None and self._anchor_s is not None
        return _carried(flt.state, *self._since_anchor(t_s, hold_after_s))

    def _noise_scale(self) -> float:
        """Process noise by the quality of both tracks (counters ≪ rates < commands)."""
        worst = 0.3
        for odo in (self._own, self._leader):
            if "counter" in odo.sources or "azimuth" in odo.sources:
                q = 0.3
            elif odo.rates_alive and "reported" in odo.sources:
                q = 0.6
            else:
                q = 1.0
            worst = max(worst, q)
        return worst

    # -- step ---------------------------------------------------------------

    def _readings(self, tel: Telemetry, mode: FormationMode) -> tuple[int | None, int | None]:
        cfg = self.config
        i1, i2 = cfg.sensors.pair(mode)
        raw = (tel.distances_cm[i1], tel.distances_cm[i2])
        # Nearer than the Sharp's 10 cm is not a distance, but it is not "nothing"
        # either: the leader is at most that far. Read as the range's near end.
        near = [0 < r < cfg.range_min_cm for r in raw]
        raw = tuple(cfg.range_min_cm if n else r for n, r in zip(near, raw, strict=True))
        ok = [cfg.range_min_cm <= r <= cfg.range_max_cm for r in raw]
        return (raw[0] if ok[0] else None, raw[1] if ok[1] else None)

    def _acquirable(self, readings: tuple[int | None, int | None]) -> tuple[int | None, int | None]:
        """Readings to acquire the leader from: a pair further apart than the face allows
        cannot both be on it, so the nearer ray sees it and the other its side wall or
        what lies past it. Taken as a pair, (12, 46) — started 12 cm behind and 5 cm to
        the side — once started the estimate at 67° of tilt, and the follower drove on
        it, 10 cm off the plate, for 18 s (robustness draw 130). Locked on, the filter
        reads such a ray as past the edge (``LeaderPoseFilter.update``), which is
        information; counting it as no reading there lost the leader needlessly."""
        if readings[0] is None or readings[1] is None:
            return readings
        assert self._filter is not None
        if abs(readings[0] - readings[1]) <= max_pair_difference_cm(self._filter.geometry):
            return readings
        return (None, readings[1]) if readings[0] > readings[1] else (readings[0], None)

    def step(self, inputs: FollowerInputs) -> FollowerCommand:
        cfg = self.config
        inputs = self._placed_mode(inputs)
        if inputs.mode is not self._mode:
            if self._mode is not None:
                self.switch_formation()
            self._mode = inputs.mode
            noise = cfg.filter_noise(
                inputs.mode,
                calibrated=inputs.rangers_calibrated,
                follows_a_follower=inputs.follows_a_follower,
            )
            self._filter = LeaderPoseFilter(cfg.geometry(inputs.mode), noise)
        flt = self._filter
        assert flt is not None
        if self._unplaced:
            return self._emit(self._hold_unplaced(), inputs.now_s)
        self._leader.command(inputs.leader_command, inputs.now_s)
        self._in_pair = not inputs.follows_a_follower and inputs.successors == 0
        self._rangers_calibrated = inputs.rangers_calibrated
        t_f = self._track_robots(inputs)
        tel = inputs.telemetry
        if tel is None:
            return self._emit(stopped("no status from the follower yet"), inputs.now_s)
        if inputs.telemetry_age_s > cfg.stale_after_s:
            flt.reset()
            self._trusted, self._switch_fix = False, None  # the tracks may have missed motion
            self._guide = None
            if self._move is not None:  # mid-move: no longer where the move thinks it is
                self._move, self._unplaced = None, True
            reason = f"follower status is {inputs.telemetry_age_s:.1f} s old"
            return self._emit(stopped(reason, leader_speed_scale=0.0), inputs.now_s)
        if t_f is not None:
            if self._anchor_s is not None:
                d_own, d_lead = self._since_anchor(t_f)
                for moved in (flt, self._guide):
                    if moved is not None and moved.initialized:
                        moved.predict_motion(
                            d_own, d_lead, t_f - self._anchor_s, self._noise_scale()
                        )
            self._anchor_s = t_f
            self._anchor_poses = (self._own.pose_at(t_f), self._leader.pose_at(t_f))
            if self._guide is not None:
                self._guide_step(tel)
            readings = self._readings(tel, inputs.mode)
            if not flt.initialized:
                readings = self._acquirable(readings)
            both = readings[0] is not None and readings[1] is not None
            self._valid_pairs = self._valid_pairs + 1 if both else 0
            if both or self._both_seen_s is None:
                self._both_seen_s = inputs.now_s
            if both:
                window = cfg.init_readings + cfg.init_outliers
                self._recent_pairs = [*self._recent_pairs, readings][-window:]  # type: ignore[list-item]
            else:
                self._recent_pairs = []
                self._switch_refused = None  # what it read is gone
            one = [r is not None for r in readings]
            self._one_ray_side = 0.0 if one[0] == one[1] else (1.0 if one[0] else -1.0)
            if flt.initialized:
                if any(flt.update(readings).used):
                    self._last_seen_s = inputs.now_s
                self._fuse_back_reading(t_f)
            elif self._consistent_start() and (
                self._lost_since_s is None or self._valid_pairs >= cfg.reacquire_steps
            ):
                s1, s2 = self._start_pair()
                if self._switch_fix is not None and not self._fits_switch_fix(s1, s2, t_f):
                    # Just switched: the pair reads something that is not where both
                    # tracks carry the leader (a wall, another robot). Not a start.
                    self._switch_refused = (s1, s2)
                else:
                    # Placed in formation: not after a search turned it, nor after a switch.
                    first = not self._ever_locked and not self._turned and not self._switched
                    aligned = cfg.start_aligned_sigma(inputs.mode) if first else None
                    flt.initialize(s1, s2, aligned)
                    if self._guide is not None:
                        floor_deg = cfg.move_heading_prior_min_deg
                        if floor_deg is not None:  # what the move's tracks say of the tilt
                            sigma_deg = max(self._guide.std()[2], floor_deg)
                            flt.heading_prior(self._guide.state[2], sigma_deg)
                        self._guide = None  # locked on: the formation's filter takes over
                    self._ever_locked = True
                    self._last_seen_s = inputs.now_s
                    self._lost_since_s = None
                    self._switch_fix = None
                    # Told to place it, and it found the leader after all: say so, once
                    # (the switch is over: a later loss is a loss like any other).
                    self._found_after_told = self._switch_told
                    self._switch_told = False
                    if self._move is not None:  # locked on: the move has done its work
                        self._move, self._moved = None, True
        lost_reason = self._lost_reason(inputs.now_s)
        self._trusted = flt.initialized and lost_reason is None and self._anchor_s is not None
        if self._placed_for is not None:
            return self._emit(self._hold_placed(lost_reason), inputs.now_s)
        too_near = self._too_near(tel, inputs.mode)
        # Beside a standing leader, the nose on it: from the raw readings, locked on or
        # not (the estimate, if any, goes on).
        flank = self._standing_flank(inputs, tel) if self._move is None else None
        if self._move is None and self._nose_in_standing(inputs.now_s, flank):
            reason = "nose on the leader, standing beside: backing out"
            held = _without_estimate(-cfg.escape_speed_pct, 0, ControlState.CORRECTING, reason)
            return self._emit(held, inputs.now_s)
        out = self._nose_in_fold(inputs.now_s, flank) if self._move is None else None
        if out is not None:
            return self._emit(out, inputs.now_s)
        if too_near is not None and (lost_reason is not None or not flt.initialized):
            return self._emit(too_near, inputs.now_s)
        if lost_reason is not None:
            return self._emit(self._search(inputs.now_s, lost_reason, tel), inputs.now_s)
        return self._emit(self._track(inputs), inputs.now_s)

    def _placed_mode(self, inputs: FollowerInputs) -> FollowerInputs:
        """The formation this step runs in: the one asked, or, at a fresh start found in
        the other formation's place, that one until it has locked on there
        (``start_in_other_place``)."""
        placed = self._placed_for
        if placed is not None:
            asked, since_s = placed
            if inputs.mode is not asked or (self._trusted and self._may_move()):
                # Locked on in the place it stands (or the operator asked again):
                # the formation asked from here is a switch.
                self._placed_for = None
                return inputs
            assert self._mode is not None
            if self._ever_locked and not self._may_move():
                # A chain does not move, and a switch's turn on the spot, on an estimate
                # three readings old, put a follower's flank pair on its leader's rear
                # plate in 2 of 6 tries (operator check, session 30): it holds and tells.
                return replace(inputs, mode=self._mode)
            if inputs.now_s - since_s > self.config.start_in_other_place_s:
                self.reset()  # not locked on there either: start as asked, and search
                self._start_checked = True
                return inputs
            return replace(inputs, mode=self._mode)
        tel = inputs.telemetry
        if self._start_checked or tel is None:
            return inputs
        self._start_checked = True
        if not self.config.start_in_other_place or self._switched or self._ever_locked:
            return inputs
        other = (
            FormationMode.BEHIND if inputs.mode is FormationMode.BESIDE else FormationMode.BESIDE
        )
        asked_pair = self._readings(tel, inputs.mode)
        other_pair = self._readings(tel, other)
        limit = max_pair_difference_cm(self.config.geometry(other))
        if (
            asked_pair == (None, None)
            and None not in other_pair
            and abs(other_pair[0] - other_pair[1]) <= limit  # type: ignore[operator]
        ):
            self._placed_for = (inputs.mode, inputs.now_s)
            return replace(inputs, mode=other)
        return inputs

    def _hold_placed(self, lost_reason: str | None) -> FollowerCommand:
        """Found in the other formation's place: still, the leader held, while it locks on
        there (and, locked on, where it may not move: a chain, or the move off)."""
        assert self._placed_for is not None and self._mode is not None
        asked = self._placed_for[0]
        placed = f"placed {self._mode} its leader, not {asked}"
        if self._ever_locked and not self._may_move():
            where = self._placement(asked)
            why_not = "the move there is off" if self._in_pair else "a chain does not move"
            reason = (
                f"{placed}, and {why_not}: place this follower {where}, then"
                f" select {asked} again (or select {self._mode})"
            )
            held = stopped(reason, ControlState.MOVING, leader_speed_scale=0.0)
            if self._placed_told == 2:
                return held
            self._placed_told = 2
            return replace(held, notice=reason + " (the leader is held)")
        why = f"; {lost_reason}" if lost_reason is not None else ""
        then = ", then moving" if self._may_move() else ""
        reason = f"{placed}: locking on there{then}{why}"
        held = stopped(reason, ControlState.MOVING, leader_speed_scale=0.0)
        if self._placed_told:
            return held
        self._placed_told = 1
        return replace(held, notice=reason.split(";")[0], notice_level="info")

    def _fuse_back_reading(self, t_f: float) -> None:
        """Behind: fold the leader's rear-ranger reading into the estimate, moved from
        this follower packet's time to the leader packet's by both tracks."""
        pending, self._back_reading = self._back_reading, None
        flt = self._filter
        if pending is None or flt is None or self._mode is not FormationMode.BEHIND:
            return
        value, t_l = pending
        cfg = self.config
        if not cfg.range_min_cm <= value <= cfg.range_max_cm or abs(t_l - t_f) > cfg.stale_after_s:
            return
        d_own, d_lead = self._since_anchor(t_l)
        flt.back_update(value, lambda state: _carried(state, d_own, d_lead))

    def _standing_flank(self, inputs: FollowerInputs, tel: Telemetry) -> tuple[float, float] | None:
        """Beside a leader (and head) sent no motion at all: the flank pair's (front,
        rear) readings as distances (``_seen_cm``); else None."""
        standing = (
            inputs.mode is FormationMode.BESIDE
            and inputs.leader_command == (0, 0)
            and inputs.head_command in (None, (0, 0))
        )
        if not standing:
            return None
        cfg = self.config
        i1, i2 = cfg.sensors.pair(FormationMode.BESIDE)
        return (
            _seen_cm(tel.distances_cm[i1], cfg.range_max_cm),
            _seen_cm(tel.distances_cm[i2], cfg.range_max_cm),
        )

    def _nose_in_standing(self, now_s: float, flank: tuple[float, float] | None) -> bool:
        """Beside a leader (and head) sent no motion at all, the nose on the leader and
        the tail too near to square up: back out straight.

        The side-gap law opens a side gap only by driving (heading out as the leader
        moves); standing, it squares up by turning. With the tail near that turn is what
        the guard vetoes (it swings the tail in), and forward with the nose nearer:
        locked on at 10.6 cm, nose 20° in (dd 9, ee 11), a follower asked for both while
        the leader's guard held the leader for its nose at 7 cm, and both stood 10 s
        (robustness seed 3, draw 225: path 50 %). Backing out is what the guard leaves
        free (its ff, behind, sees nothing): from the front within ``nose_near_cm`` and
        ``escape_converge_cm`` nearer than the rear, the rear within ``tail_near_cm``
        (two steps running), for as long as the rear stays within it (squaring up
        vetoed), the front within ``nose_clear_cm`` and the nearer; at most
        ``nose_backing_max_s``, and not again until the readings have said otherwise.
        The rear farther, the law squares up as before (a start 4.7 cm short, nose 15°
        in: backing out slid it 5 s along its leader, and squaring up takes 1 s)."""
        cfg = self.config
        if flank is None:  # not standing beside (``_standing_flank``)
            self._backing_out_s, self._nose_in_steps, self._backing_spent = None, 0, False
            return False
        front, rear = flank
        if self._backing_out_s is not None:
            clear = rear > cfg.tail_near_cm or front > cfg.nose_clear_cm or front >= rear
            if clear:
                self._backing_out_s = None
            elif now_s - self._backing_out_s > cfg.nose_backing_max_s:
                # Bounded (with its ff on something behind, the guard holds it, and it
                # the leader), and not again until the readings say otherwise: the
                # leader is no longer held for it, and a leader that moves lets the law
                # head out.
                self._backing_out_s, self._backing_spent = None, True
        else:
            near = front <= cfg.nose_near_cm and rear <= cfg.tail_near_cm
            nose_in = near and rear - front >= cfg.escape_converge_cm
            self._nose_in_steps = self._nose_in_steps + 1 if nose_in else 0
            self._backing_spent = self._backing_spent and nose_in
            # One such reading is as likely a spike (dd 11, 8, 11: it backed out 2 steps).
            if self._nose_in_steps >= 2 and not self._backing_spent:
                self._backing_out_s, self._nose_in_steps = now_s, 0
        return self._backing_out_s is not None

    def _nose_in_fold(
        self, now_s: float, flank: tuple[float, float] | None
    ) -> FollowerCommand | None:
        """Beside a leader (and head) sent no motion, the nose in the guard's fold-back
        zone and nearer than the tail, the tail clear: turn the nose out on the spot, if
        the law has not squared up within ``nose_square_after_s``.

        With the nose there the leader's guard holds the leader (its left flank would
        close on the nose), and this follower's guard vetoes a turn toward the nose;
        squaring up is the turn it leaves free, and the law makes it when its estimate
        has the heading right. An uncalibrated pair's false tilt can tell the estimate
        the nose is square or out: the law then asked for a crawl under the wheels'
        stiction, and both robots stood 3–7 s (fresh sweeps, seed 8 draws 469, 535,
        563, seed 4 draw 509: dd 11–12 cm, ee 14–17). The law is given its time locked
        on (timed from the start, it was taken over while it had just begun: seed 0,
        draw 359), and one already turning the nose out is left to finish (taken over,
        one was turned past the flank's end: seed 8, draw 149). From the raw readings,
        as the guard's zones are: until the front reads beyond ``nose_clear_cm`` (the
        guard lets the leader go) or no nearer than the rear, at most
        ``nose_backing_max_s``, and not again until the readings have said otherwise.
        Cleared, it stands until the leader moves, for at most ``nose_wait_s``:
        standing, the law squares up to its estimate, and on a false tilt that turned
        the nose straight back in (seed 8, draw 535, with the rule timed from the
        start), where moving, it heads out of a side gap too short."""
        cfg = self.config
        if flank is None:  # not standing beside (``_standing_flank``)
            self._squaring_s = self._fold_since_s = self._squared_s = None
            self._squaring_spent = False
            return None
        front, rear = flank
        if self._squaring_s is not None:
            if front > cfg.nose_clear_cm or front >= rear:
                self._squaring_s, self._squared_s = None, now_s
            elif now_s - self._squaring_s > cfg.nose_backing_max_s:
                self._squaring_s, self._squaring_spent = None, True
        elif self._squared_s is None:
            fold = front <= cfg.nose_fold_cm and cfg.tail_near_cm < rear < math.inf
            fold = fold and rear - front >= cfg.escape_converge_cm
            if not fold:
                self._fold_since_s, self._squaring_spent = None, False
                return None
            law = self._filter is not None and self._filter.initialized
            if not law or self._own.last_command[1] >= cfg.nose_law_turning_pct:
                self._fold_since_s = None  # acquiring, or the law squaring up itself
                return None
            if self._fold_since_s is None:
                self._fold_since_s = now_s
            due = now_s - self._fold_since_s >= cfg.nose_square_after_s - 1e-9
            if due and not self._squaring_spent:
                self._squaring_s = now_s
        if self._squaring_s is not None:
            reason = "nose on the leader, standing beside: turning it out"
            return _without_estimate(0, cfg.nose_square_pct, ControlState.CORRECTING, reason)
        if self._squared_s is not None and now_s - self._squared_s < cfg.nose_wait_s:
            reason = "nose turned out, standing beside: waiting for the leader to move"
            wait = _without_estimate(0, 0, ControlState.CORRECTING, reason)
            return replace(wait, leader_speed_scale=1.0)
        return None

    def _too_near(self, tel: Telemetry, mode: FormationMode) -> FollowerCommand | None:
        """Not locked on, with the pair reading under 10 cm: open the gap first.

        Behind, back away slowly; beside, creep forward turning away from the leader
        (the nose leaves it; the guard vetoes what would swing a corner into it).
        """
        cfg = self.config
        i1, i2 = cfg.sensors.pair(mode)
        near = [0 < tel.distances_cm[i] < cfg.range_min_cm for i in (i1, i2)]
        self._near_steps = self._near_steps + 1 if any(near) else 0
        if not any(near):
            return None
        if self._move is not None and self._near_steps < 2:
            # Mid-move, one reading under 10 cm is as likely a spike (a quarter of a
            # Sharp's spikes read 7–10 cm): it sent a turning follower 12 % sideways for a
            # step with its leader 60 cm away (switch.py). The move is planned 4 cm clear
            # and the guard stays under it; a second reading opens the gap.
            return None
        if mode is FormationMode.BEHIND:
            speed, rotation = -cfg.escape_speed_pct, 0
        else:
            speed, rotation = cfg.escape_speed_pct, cfg.escape_rotation_pct
        reason = "leader nearer than 10 cm: opening the gap"
        return _without_estimate(speed, rotation, ControlState.CORRECTING, reason)

    def _agreeing(self) -> list[tuple[int, int]]:
        """The largest set of the recent pairs (in their order) that agree within
        ``init_spread_cm`` in both mean and difference; the newest wins a tie."""
        pairs = self._recent_pairs
        limit = self.config.init_spread_cm
        for size in range(len(pairs), 0, -1):
            for drop in itertools.combinations(range(len(pairs)), len(pairs) - size):
                keep = [p for k, p in enumerate(pairs) if k not in drop]
                means = [(a + b) / 2 for a, b in keep]
                diffs = [b - a for a, b in keep]
                if max(means) - min(means) <= limit and max(diffs) - min(diffs) <= limit:
                    return keep
        return []

    def _consistent_start(self) -> bool:
        """Enough valid pairs in a row that agree in mean and difference; of the last
        ``init_readings + init_outliers``, that many may be a spike and are left out."""
        return len(self._agreeing()) >= self.config.init_readings

    def _start_pair(self) -> tuple[float, float]:
        """The median of the agreeing pairs (each ray's own median)."""
        pairs = self._agreeing()
        firsts = sorted(a for a, _ in pairs)
        seconds = sorted(b for _, b in pairs)
        mid = len(pairs) // 2
        return float(firsts[mid]), float(seconds[mid])

    def _lost_reason(self, now_s: float) -> str | None:
        cfg, flt = self.config, self._filter
        assert flt is not None
        if not flt.initialized:
            if self._recent_pairs:
                n = len(self._agreeing())
                return f"acquiring the leader: {n} of {cfg.init_readings} consistent readings"
            return "leader not in view of both sensors"
        if self._last_seen_s is None or now_s - self._last_seen_s > cfg.lost_after_s:
            return f"no usable reading for over {cfg.lost_after_s:.1f} s"
        if not math.isfinite(flt.gap_cm()):
            return "leader's face out of the rays' reach"
        sx, sy, spsi = flt.std()
        gap_sigma = sx if self._mode is FormationMode.BEHIND else sy
        if gap_sigma > cfg.lost_gap_sigma_cm or spsi > cfg.lost_heading_sigma_deg:
            return "estimate too uncertain"
        if flt.divergent():
            return "readings no longer fit the estimate"
        one_ray_s = now_s - (self._both_seen_s if self._both_seen_s is not None else now_s)
        if one_ray_s > cfg.one_ray_lost_s and self._one_ray_side != 0.0:
            # The other ray has been off the leader too long for the estimate to be trusted
            # (it may be seeing the leader's side): search toward the ray that sees it.
            return f"only one ranger on the leader for {one_ray_s:.1f} s"
        return None

    def _search(self, now_s: float, reason: str, tel: Telemetry) -> FollowerCommand:
        """Stop; rotate toward the leader's last bearing for a bounded time (behind, first
        backing off straight if a front ranger reads the leader too near to turn)."""
        cfg, flt = self.config, self._filter
        assert flt is not None
        if self._lost_since_s is None:
            self._lost_since_s = now_s
            self._search_sign = self._bearing_side() if flt.initialized else 0.0
            if flt.initialized:  # a real loss: what was gathered before it is stale
                self._valid_pairs = 0
                self._recent_pairs = []
            flt.reset()
        if self._switch_fix is not None:
            return self._search_after_switch(now_s, tel)
        if cfg.single_ray_search and self._one_ray_side != 0.0:
            # One ray sees the leader, the other does not: it lies toward the seeing ray
            # (behind: the left ray → turn left; beside: the front ray → turn left, which
            # swings the right-side pair's boresight forward). Search there, afresh.
            if self._one_ray_side != self._search_sign:
                self._lost_since_s = now_s
            self._search_sign = self._one_ray_side
        searching = now_s - self._lost_since_s < cfg.search_time_s and self._search_sign != 0.0
        acquiring = self._valid_pairs > 0
        rotation = round(self._search_sign * cfg.search_rotation_pct) if searching else 0
        if acquiring:
            # Both rays see it: hold still, so the readings that start the estimate
            # are of one pose (turning, the pair's tilt sweeps through them).
            rotation = 0
            reason += "; holding still"
        elif self._search_sign != 0.0 and not searching:
            reason += "; search timed out"
        elif searching:
            reason += "; searching " + ("left" if rotation > 0 else "right")
        return self._search_turn(rotation, reason, now_s, tel)

    def _search_turn(
        self, rotation: int, reason: str, now_s: float, tel: Telemetry
    ) -> FollowerCommand:
        """A search's turn on the spot, or, behind, a straight back-off first when a front
        ranger reads the leader too near to turn."""
        speed = 0
        if rotation and self._mode is FormationMode.BEHIND and self._too_near_to_turn(tel):
            # The search turn would swing a front corner into the leader, and the guard
            # vetoes it: the follower would wait, and hold its leader, for ever
            # (robustness seed 1, draw 76: started 11 cm off the leader's corner, the
            # leader never moved). Back straight off first; the search starts afresh.
            speed, rotation = -self.config.escape_speed_pct, 0
            self._lost_since_s = now_s
            reason += "; backing off to turn"
        return _without_estimate(speed, rotation, ControlState.LEADER_LOST, reason)

    def _search_after_switch(self, now_s: float, tel: Telemetry) -> FollowerCommand:
        """Just switched formation: turn toward where both tracks carry the leader, if a
        turn within the search's reach shows the new pair its face; else hold still
        and say where it is (the follower must be moved, not turned: beside from
        behind, behind from beside). Stray single rays are not followed, nor pairs
        that read something other than the leader. Each way it cannot find the leader
        ends in holding still, the leader held, with one warning: place the follower,
        then select the formation again (which starts it afresh)."""
        cfg, flt = self.config, self._filter
        assert flt is not None and self._switch_fix is not None and self._lost_since_s is not None
        leader = self._carried_fix(self._switch_fix, now_s)
        place = self._placement()
        again = f"place this follower {place}, then select {self._mode} again"
        remaining_s = max(cfg.search_time_s - (now_s - self._lost_since_s), 0.0)
        reach_rad = cfg.search_rotation_pct * cfg.rad_s_per_pct * remaining_s
        ranges = (cfg.range_min_cm, cfg.range_max_cm)
        turn = turn_to_face(flt.geometry, leader, reach_rad, ranges)
        rotation, stuck = 0, False
        if self._move is not None:
            fits = self._valid_pairs > 0 and self._switch_refused is None
            fits = fits and not self._move.timed_out(now_s)  # (then _moving gives up)
            if fits and self._fits_switch_fix(*self._recent_pairs[-1], now_s):
                # The new pair reads the leader where it should: hold still to lock on
                # (the move goes on if the start pair then does not fit).
                reason = "switched formation: the leader in view; holding still to lock on"
                return _without_estimate(0, 0, ControlState.LEADER_LOST, reason)
            # What the pair reads on the way (the leader's rear plate, turning out from
            # behind it; its corner, turning in) is not where the new formation sees it.
            self._switch_refused = None
            return self._moving(leader, now_s)
        if self._switch_refused is not None:
            s1, s2 = self._switch_refused
            where = self._where(leader)
            reason = (
                f"switched formation: the rangers read {s1:.0f}/{s2:.0f} cm, not the leader"
                f" ({where}): {again}"
            )
            stuck = True
        elif self._valid_pairs > 0:
            reason = "switched formation: acquiring the leader; holding still"
        elif turn is None and self._plannable(leader, now_s):
            return self._moving(leader, now_s)
        elif turn is None and self._move_refused:
            reason = (
                f"switched formation: {self._where(leader)}, no path {place} keeps clear"
                f" of it: {again}"
            )
            stuck = True
        elif turn is not None and abs(turn) > math.radians(cfg.switch_aim_deg):
            self._switch_waiting_since_s = None
            rotation = cfg.search_rotation_pct if turn > 0 else -cfg.search_rotation_pct
            reason = (
                f"switched formation: turning {'left' if turn > 0 else 'right'} toward the leader"
            )
        elif turn is not None:
            if self._switch_waiting_since_s is None:
                self._switch_waiting_since_s = now_s
            waited_s = now_s - self._switch_waiting_since_s
            reason = "switched formation: the leader should be in view; waiting for both rays"
            side = self._one_ray_after_move(tel)
            if side and waited_s < cfg.search_time_s:
                # A metre of dead reckoning left one ray off the face: turn toward the
                # ray that sees it (behind: the left ray, turn left; beside: the front
                # ray, turn left, swinging the pair's boresight forward).
                rotation = round(side * cfg.move.slow_turn_pct)
                reason = "switched formation: one ray on the leader; turning toward it"
            if waited_s >= cfg.search_time_s:
                reason = (
                    f"switched formation: the rays do not find the leader where it was: {again}"
                )
                stuck = True
        elif not self._turned:
            reason = f"switched formation: {self._where(leader)}, out of reach of a turn: {again}"
            stuck = True
        else:
            reason = f"switched formation: search timed out, the leader not found: {again}"
            stuck = True
        notice = None
        if stuck and not self._switch_told:
            notice, self._switch_told = f"{reason} (the leader is held)", True
        return replace(self._search_turn(rotation, reason, now_s, tel), notice=notice)

    def _may_move(self) -> bool:
        return self.config.move_after_switch and self._in_pair

    def _hold_unplaced(self) -> FollowerCommand:
        """Restarted mid-move: still, the leader held, one warning."""
        place = self._placement()
        reason = (
            f"the formation restarted while this follower was moving to its place:"
            f" place it {place}, then select {self._mode} again"
        )
        told, self._unplaced_told = self._unplaced_told, True
        return _held(reason, told)

    def _plannable(self, leader: State, now_s: float) -> bool:
        """Start the move to the new formation's place, if one is allowed and clear.
        Plans once: a move that ended or gave up is not planned again, nor one whose
        legs would not keep the bodies clear."""
        cfg = self.config
        if not self._may_move() or self._moved:
            return False
        assert self._filter is not None
        self._move = plan_move(
            inverse(leader),
            self._filter.geometry.reference,
            self._mode is FormationMode.BESIDE,
            cfg.robot_length_cm,
            cfg.robot_width_cm,
            now_s,
            cfg.move,
        )
        self._moved = self._move_refused = self._move is None
        return self._move is not None

    def _moving(self, leader: State, now_s: float) -> FollowerCommand:
        """A step of the move to the new formation's place (the leader held): its legs
        on both tracks, the guard's stop, slow and turn rules under it."""
        move = self._move
        assert move is not None
        place = self._placement()
        if move.timed_out(now_s):
            self._move, self._moved = None, True
            reason = (
                f"switched formation: could not drive {place} in {move.config.timeout_s:.0f} s"
                f" ({self._where(leader)}): place this follower {place}, then select"
                f" {self._mode} again"
            )
            told, self._switch_told = self._switch_told, True
            return _held(reason, told)
        step = move.step(inverse(leader))
        if step is None:
            self._move, self._moved = None, True
            reason = f"switched formation: {place}; looking for the leader"
            return _without_estimate(0, 0, ControlState.LEADER_LOST, reason)
        speed, rotation, doing = step
        reason = f"switched to {self._mode}: {doing}"
        return replace(
            _without_estimate(speed, rotation, ControlState.MOVING, reason),
            moving_to_place=True,
        )

    def _one_ray_after_move(self, tel: Telemetry) -> float:
        """After a move to the new place, +1 if only the pair's left (behind) or front
        (beside) ray reads something within ``switch_move_near_cm``, −1 for the other
        ray alone, else 0 (no move made, both rays or neither)."""
        if not self._moved or self._move_refused or self._mode is None:
            return 0.0
        s1, s2 = self._readings(tel, self._mode)
        near = self.config.switch_move_near_cm
        if s1 is not None and s2 is None and s1 <= near:
            return 1.0
        if s2 is not None and s1 is None and s2 <= near:
            return -1.0
        return 0.0

    def _fits_switch_fix(self, s1_cm: float, s2_cm: float, t_s: float) -> bool:
        """Both rays read what the carried leader would give them, within
        ``switch_fit_cm`` each, and their difference its tilt within
        ``switch_tilt_fit_cm`` (after a switch, a start must be the leader)."""
        assert self._switch_fix is not None and self._filter is not None
        leader = self._carried_fix(self._switch_fix, t_s)
        cfg = self.config
        expected = rays_read_face(self._filter.geometry, leader, (0.0, math.inf))
        if expected is None:
            return False
        if self._move is not None and self._move.turning:
            # Turning, the pair sweeps the leader's face at a steep angle: locked on
            # there (the last leg's turn, 45° to the flank) the follower drove off and
            # lost it (benchmarks/switch.py --seed 1, draw 3). Not a start.
            return False
        # A metre of dead reckoning widens the fit once the move is near its end: on its
        # first legs the pair sweeps the leader's other faces (the rear plate, a corner).
        near_end = self._move is not None and self._move.on_last_leg
        moving = near_end or (self._moved and not self._move_refused)
        fit = cfg.switch_move_fit_cm if moving else cfg.switch_fit_cm
        tilt_cm = (s2_cm - s1_cm) - (expected[1] - expected[0])
        if abs(tilt_cm) > cfg.switch_tilt_fit_cm:
            return False
        return all(abs(r - e) <= fit for r, e in zip((s1_cm, s2_cm), expected, strict=True))

    def _carried_fix(self, fix: tuple[State, State, State], t_s: float) -> State:
        """A fix's leader pose, moved to ``t_s`` by both tracks."""
        state, own_at, leader_at = fix
        d_own = between(own_at, self._own.pose_at(t_s))
        d_lead = between(leader_at, self._leader.pose_at(t_s))
        return _carried(state, d_own, d_lead)

    def _where(self, leader: State) -> str:
        """Where the leader is, as the operator sees it from the follower."""
        x, y, _ = leader
        bearing = math.degrees(math.atan2(y, x))
        if abs(bearing) <= 45:
            where = "ahead"
        elif abs(bearing) >= 135:
            where = "behind"
        else:
            where = "on the left" if bearing > 0 else "on the right"
        return f"the leader is {where} ({math.hypot(x, y):.0f} cm centre to centre)"

    def _placement(self, mode: FormationMode | None = None) -> str:
        """Where this formation (or ``mode``) needs the follower placed."""
        mode = self._mode if mode is None else mode
        return "behind it" if mode is FormationMode.BEHIND else "on its left"

    def _too_near_to_turn(self, tel: Telemetry) -> bool:
        """A front ranger (aa, bb, cc) reads something within ``search_clear_cm``."""
        cfg = self.config
        return any(0 < tel.distances_cm[i] <= cfg.search_clear_cm for i in cfg.search_clear_rangers)

    def _bearing_side(self) -> float:
        """+1 to turn left, −1 right: whichever swings the pair's boresight toward the leader."""
        flt = self._filter
        assert flt is not None
        r1, r2 = flt.geometry.rays
        ox, oy = (r1.origin_x_cm + r2.origin_x_cm) / 2, (r1.origin_y_cm + r2.origin_y_cm) / 2
        x, y, _ = flt.state
        seen = math.atan2(y - oy, x - ox)
        boresight = math.atan2(r1.dir_y, r1.dir_x)
        off = math.atan2(math.sin(seen - boresight), math.cos(seen - boresight))
        return 1.0 if off >= 0 else -1.0

    def _track(self, inputs: FollowerInputs) -> FollowerCommand:
        cfg, flt = self.config, self._filter
        assert flt is not None
        # Behind, each robot's own speed per % (1.0 until its path counter has shown it,
        # and without ``speed_gains``: the tracks then do not learn it).
        g_l, g_f = 1.0, 1.0
        if self._mode is FormationMode.BEHIND:
            g_l, g_f = self._leader.speed_gain, self._own.speed_gain
        v_l = inputs.leader_command[0] * cfg.cm_s_per_pct * g_l
        w_l = inputs.leader_command[1] * cfg.rad_s_per_pct
        # Each robot's unseen curvature: the leader turns by its own as well as by its
        # command, and the follower's command must leave room for its own (below).
        k_f, k_l = flt.steering_curvatures_per_cm() if cfg.curvature_feedforward else (0, 0)
        # Backing up behind, the leader's turn may carry this follower's re-centring turn
        # (the governor adds it): the reversing law's arc and the turn scale are the
        # operator's, without it; the feed-forward below is all of it. A sub-percent
        # phantom here is a false arc: at −30 % it moved Y* by 4 cm.
        w_added = inputs.leader_turn_added_pct * cfg.rad_s_per_pct
        w_l_asked = w_l - w_added  # what the operator asked (shaped)
        w_l += k_l * v_l
        drift_f = k_f * self._own.last_command[0] * cfg.cm_s_per_pct * g_f  # rad/s, unasked
        x, y, psi = self._relative_at(inputs.now_s + cfg.lead_s, inputs.now_s)
        gap_cm = flt.gap_cm((x, y, psi))
        if not math.isfinite(gap_cm):
            # Both rays would miss the leader's face at the predicted pose, so the range
            # they would read is undefined. It was infinite here, and a follower of a
            # chain, its estimate turned 28°, asked for 100 % forward while its nose was
            # 7 cm from its leader (the guard stopped it). Take the gap from the pose.
            gap_cm = cfg.reference_gap_cm + self._pose_gap_error_cm(x, y)
        gap_error = gap_cm - cfg.reference_gap_cm
        ref_x = flt.geometry.reference[0]
        # The formation's direction of travel is its head's. In a chain a follower's
        # predecessor is a follower whose command swings both ways as it corrects: read
        # as the direction of travel, each swing flipped the side-gap heading and the
        # reversing law down the chain, and the swings grew (a chain of 10 beside held
        # its leader still, lost followers and erred 40 cm; see benchmarks/chain.py).
        v_dir = v_l
        if inputs.head_command is not None:
            v_dir = inputs.head_command[0] * cfg.cm_s_per_pct
        blend = max(-1.0, min(1.0, v_dir / cfg.reverse_blend_cm_s))
        turn_add = 0.0
        if self._mode is FormationMode.BEHIND:
            # Look-ahead point at the reference gap tracks the centre of the leader's
            # plate, so both rays stay on it (the plate swings out when the leader turns).
            face = flt.geometry.surface
            c, s = math.cos(psi), math.sin(psi)
            qx = x + c * face.center_x_cm - s * face.center_y_cm
            qy = y + s * face.center_x_cm + c * face.center_y_cm
            qy_rate = v_l * s + w_l * (c * face.center_x_cm - s * face.center_y_cm)
            look_cm = max(qx, 20.0)
            w_pursuit = (qy_rate + cfg.lateral_gain_per_s * qy) / look_cm
            # Forward or standing: look-ahead; backing up (unstable zero dynamics): reversing.py.
            backing, fx = max(-blend, 0.0), face.center_x_cm
            psi_ref, y_err = reverse_heading_reference(
                x, y, psi, v_l, w_l - w_added, ref_x + fx, fx, cfg.reverse
            )
            if backing > 0 and not inputs.follows_a_follower:
                w_add = reversing.leader_recentre_rad_s(x, y, psi, y_err, cfg.reverse)
                turn_add = backing * clamp(w_add / cfg.rad_s_per_pct, cfg.reverse.recentre_max_pct)
            w_back = reverse_rotation(psi, psi_ref, w_l, cfg.reverse)
            w_cmd = (1 - backing) * w_pursuit + backing * w_back
            # Backing up, ask the leader for an arc the follower can hold (reversing.py).
            kappa = reversing.feasible_curvature_per_cm(ref_x + fx, ref_x, cfg.reverse)
            turn_scale = self._turn.update(v_l, w_l_asked, cfg.rad_s_per_pct, kappa, backing)
            angle_error_deg = math.degrees(math.atan2(qy, qx))
            angle_p = (1 - backing) * cfg.lateral_gain_per_s * qy / look_cm
            if cfg.centre_gap:
                # (the leader at its reference place has the plate's centre on the axis)
                gap_error = qx - (ref_x + face.center_x_cm)
                gap_cm = cfg.reference_gap_cm + gap_error
            speed_error = gap_error
            along_rate = v_l * c - w_l * (s * face.center_x_cm + c * face.center_y_cm)
            lateral_arm = qy
        else:
            # Close the side gap by heading in (sign follows the direction of travel).
            speed_ref = max(abs(v_dir), cfg.side_gap_speed_floor_cm_s)
            psi_max = math.radians(cfg.heading_max_deg)
            # The integral answers what the rays cannot tell apart from a heading: two
            # rangers' unequal gains (an apparent tilt) and a robot that curves unseen.
            bias_max = math.radians(cfg.side_bias_max_deg)
            calibrated, chained = inputs.rangers_calibrated, inputs.follows_a_follower
            ki, band_cm = cfg.side_gap_integral(calibrated, chained)
            within = band_cm is None or abs(gap_error) <= band_cm
            if abs(v_dir) > cfg.reverse_blend_cm_s and within:
                self._side_integral += gap_error * inputs.dt_s
                bound = bias_max * speed_ref / max(ki, 1e-9)
                self._side_integral = clamp(self._side_integral, bound)
            side_p = clamp(self._detune * cfg.side_gap_gain_per_s * gap_error / speed_ref, psi_max)
            side_i = clamp(ki * self._side_integral / speed_ref, bias_max)
            psi_des = blend * (side_p + side_i)
            heading_error = psi - psi_des
            heading_gain = cfg.heading_gain_per_s
            if inputs.follows_a_follower:
                heading_gain = cfg.chain_heading_gain_per_s
            heading_gain *= self._detune
            w_cmd = w_l + heading_gain * heading_error
            angle_error_deg = math.degrees(heading_error)
            angle_p = heading_gain * heading_error
            if cfg.swing_detune:
                self._watch_swings(angle_error_deg, inputs.now_s, inputs.dt_s, blend)
            speed_error = x - ref_x  # along-track slip: leader ahead → speed up
            v_along = v_l
            if inputs.follows_a_follower:
                v_along = v_l + cfg.chain_head_speed_share * (v_dir - v_l)
            along_rate, lateral_arm, turn_scale = v_along * math.cos(psi), y, 1.0
        # w_cmd is the turn rate wanted; the robot adds its unseen drift to what it is sent.
        rot_pct = clamp((w_cmd - drift_f) / cfg.rad_s_per_pct, cfg.max_rotation_pct)
        w_cmd = rot_pct * cfg.rad_s_per_pct + drift_f
        # A turn swings the leader along the follower's axis by w·arm, and the speed
        # feed-forward answers it. Beside, that is right for the leader's turn (the
        # follower rides a concentric circle), but the follower's own heading correction
        # is a yaw of its frame that it undoes a moment later: fed forward in full (its
        # −14 % of turn at the 42 cm arm is 59 % of speed), a follower squaring up to a
        # leader standing still drove off at −57 %, and set a chain's tail swinging.
        w_arm = w_cmd
        if self._mode is FormationMode.BESIDE:
            own = 0.0 if inputs.follows_a_follower else cfg.beside_own_turn_share
            w_arm = w_l + own * abs(blend) * (w_cmd - w_l)
        feed_pct = (along_rate + w_arm * lateral_arm) / (cfg.cm_s_per_pct * g_f)
        band = None
        if self._mode is FormationMode.BESIDE and cfg.beside_speed_margin_pct is not None:
            # What the leader's motion alone asks of it: its concentric circle's speed.
            ride = (along_rate + w_l * lateral_arm) / (cfg.cm_s_per_pct * g_f)
            band = (ride - cfg.beside_speed_margin_pct, ride + cfg.beside_speed_margin_pct)
        distance = self._speed_terms(speed_error, feed_pct, inputs.dt_s, band)
        speed = round(clamp(distance.output, cfg.max_speed_pct))
        rotation = round(rot_pct)
        angle = PidTerms(angle_error_deg, angle_p / cfg.rad_s_per_pct, 0.0, 0.0, rotation)
        ok = abs(gap_error) < cfg.tracking_band_cm and abs(angle_error_deg) < cfg.tracking_band_deg
        state = ControlState.TRACKING if ok else ControlState.CORRECTING
        reason = f"gap {gap_cm:.1f} cm, heading {math.degrees(psi):.1f}°"
        if self._mode is FormationMode.BESIDE and self._detune < 1.0:
            reason += f", heading loop at {self._detune:.0%} (it swung)"
        terms = ControlTerms(gap_cm, math.degrees(psi), distance, angle, state, reason)
        # The leader waits for a follower that lags along its track: behind, that is the
        # gap; beside, the along-track slip. A side-gap error is closed only by driving
        # (heading in), so slowing the leader for it held a stop-and-go run's leader to
        # 70 % while the side gap stayed 4 cm short (robustness draw 57: path 63 %).
        lag_cm = gap_error if self._mode is FormationMode.BEHIND else speed_error
        scale = self._leader_scale(lag_cm, psi)
        return FollowerCommand(speed, rotation, terms, scale, turn_scale, round(turn_add, 2))

    def _watch_swings(self, error_deg: float, now_s: float, dt_s: float, blend: float) -> None:
        """Beside: detune the heading loop while its error swings, restore it after
        (``swing_detune``). Only driving forward (``blend`` 1): backing up, the law's
        heading flips with the direction of travel, and a reverse's transient is not a
        swing the radio keeps up."""
        cfg = self.config
        peak = self._swing_peak
        if blend < 1.0:
            peak, self._swings = 0.0, []
        if peak and error_deg * peak < 0:  # the error changed sign
            if abs(peak) >= cfg.swing_deg:
                self._swings = [t for t in self._swings if now_s - t <= cfg.swing_window_s]
                self._swings.append(now_s)
                self._last_swing_s = now_s
            peak = 0.0
        if abs(error_deg) > abs(peak):
            peak = error_deg
        self._swing_peak = peak
        if len(self._swings) >= cfg.swing_count:
            self._detune = max(cfg.swing_floor, self._detune * cfg.swing_cut)
            self._swings = []  # the next cut takes as many swings again
        elif self._last_swing_s is None or now_s - self._last_swing_s > cfg.swing_window_s:
            self._detune = min(1.0, self._detune + max(dt_s, 0.0) / cfg.swing_recover_s)

    def _pose_gap_error_cm(self, x_cm: float, y_cm: float) -> float:
        """The gap error the pose gives directly: behind along the pair's axis, beside
        across it (how much further the leader is than its reference place)."""
        flt = self._filter
        assert flt is not None
        rx, ry, _ = flt.geometry.reference
        if self._mode is FormationMode.BEHIND:
            return x_cm - rx
        return abs(y_cm) - abs(ry)

    def _speed_terms(
        self,
        error: float,
        feed_pct: float,
        dt_s: float,
        band: tuple[float, float] | None = None,
    ) -> PidTerms:
        """Feed-forward + PI(D) on ``error`` (cm), with a clamped integrator; the output
        also held within ``band`` (low, high %) when given."""
        gains = self.config.speed
        limit = self.config.integral_limit_pct
        lo, hi = -gains.out_limit, gains.out_limit
        if band is not None:
            lo, hi = (clamp(edge, gains.out_limit) for edge in band)
        d = 0.0
        if self._prev_error is not None and dt_s > 0:
            d = gains.kd * (error - self._prev_error) / dt_s
        self._prev_error = error
        p = gains.kp * error
        unclamped = feed_pct + p + gains.ki * self._integral + d
        if lo < unclamped < hi:  # no windup while saturated
            self._integral += error * dt_s
        if gains.ki > 0:
            self._integral = clamp(self._integral, limit / gains.ki)
        i = gains.ki * self._integral
        return PidTerms(error, p, i, d, min(max(feed_pct + p + i + d, lo), hi))

    def _leader_scale(self, lag_cm: float, psi_rad: float) -> float:
        """Slow the leader when the follower lags (``lag_cm`` off its place along the
        track), turns hard or nears the face's edge."""
        cfg, flt = self.config, self._filter
        assert flt is not None
        lag = (abs(lag_cm) - cfg.slow_start_cm) / cfg.slow_span_cm
        turn = (abs(math.degrees(psi_rad)) - cfg.slow_heading_start_deg) / cfg.slow_heading_span_deg
        hits = [h for h in flt.predicted() if h is not None]
        margin = min((flt.geometry.surface.half_length_cm - abs(h[1]) for h in hits), default=0.0)
        edge = 1.0 - margin / cfg.slow_edge_margin_cm
        worst = max(0.0, min(1.0, max(lag, turn, edge)))
        return round(1.0 - (1.0 - cfg.min_leader_scale) * worst, 3)

    def _emit(self, command: FollowerCommand, now_s: float) -> FollowerCommand:
        if self._found_after_told and command.notice is None:
            self._found_after_told = False
            found = f"found the leader after all and follows it ({self._mode})"
            command = replace(command, notice=f"{found}: no need to place it", notice_level="info")
        self._own.command((command.speed_pct, command.rotation_pct), now_s)
        if command.rotation_pct:
            self._turned = True
        self._turn.scale = command.leader_turn_scale
        return command

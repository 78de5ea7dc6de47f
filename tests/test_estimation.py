"""Ray geometry and the leader-pose filter."""

import math

import pytest

from emir_console.controllers.estimation import (
    LeaderPoseFilter,
    back_hit,
    behind_geometry,
    beside_geometry,
    ray_hit,
    side_pair_on_rear_geometry,
    turn_to_face,
)


@pytest.mark.parametrize("build", [behind_geometry, beside_geometry, side_pair_on_rear_geometry])
def test_reference_pose_reads_the_reference_gap(build):
    geo = build(30.0, 25.0, 14.0, 17.0)
    hits = [ray_hit(ray, geo.surface, geo.reference) for ray in geo.rays]
    assert [round(h[0], 6) for h in hits] == [17.0, 17.0]
    assert all(abs(h[1]) < geo.surface.half_length_cm for h in hits)


@pytest.mark.parametrize("build", [behind_geometry, beside_geometry])
def test_leader_turned_left_reads_farther_on_s2_by_l_tan_psi(build):
    geo = build(30.0, 25.0, 14.0, 17.0)
    x, y, _ = geo.reference
    psi = math.radians(10.0)
    s1, s2 = (ray_hit(ray, geo.surface, (x, y, psi))[0] for ray in geo.rays)
    assert s2 - s1 == pytest.approx(14.0 * math.tan(psi))


def test_filter_initialises_from_a_pair_and_marks_a_ray_past_the_edge():
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(16, 18)
    assert flt.gap_cm() == pytest.approx(17.0, abs=0.5)
    assert math.degrees(flt.state[2]) == pytest.approx(math.degrees(math.atan(2 / 14)), abs=2)
    before_y = flt.state[1]
    report = flt.update((None, 17))  # the left ray sees nothing: a spike, or the edge?
    assert not report.edge[0] and flt.state[1] == pytest.approx(before_y, abs=0.5)
    report = flt.update((None, 17))  # still nothing: the plate slid right
    assert report.edge[0]
    assert flt.state[1] < -1.0


def test_a_ray_that_stays_blank_is_taken_further_past_the_edge_each_reading():
    """A blank ray says only "past the edge". Pinned just past it, a follower sliding off
    the plate corrected by as little as it believed (world sweep draw 30): each further
    blank reading puts the ray a centimetre further off, up to ``edge_push_max_cm``."""
    from dataclasses import replace

    from emir_console.controllers.estimation import FilterNoise

    def left_ray_past_edge_cm(noise: FilterNoise, blanks: int) -> float:
        flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0), noise)
        flt.initialize(17, 17)
        for _ in range(blanks):
            flt.update((None, 17))
        return flt.predicted()[0][1] - flt.geometry.surface.half_length_cm

    noise = FilterNoise()
    pinned = replace(noise, edge_push_cm=0.0)
    # without the push, the ray creeps up to a centimetre past, however long it is blank
    assert left_ray_past_edge_cm(pinned, 40) < 1.1
    # with it, it moves further each reading, and no further than the bound
    pushed = [left_ray_past_edge_cm(noise, n) for n in (3, 5, 8, 40)]
    assert pushed[0] < pushed[1] < pushed[2] < pushed[3]
    assert pushed[2] > left_ray_past_edge_cm(pinned, 8) + 2.0
    assert pushed[3] < 1.0 + noise.edge_push_max_cm + 0.1


def test_start_aligned_prior_reads_a_small_tilt_as_the_pairs_bias():
    """Regression: unequal ranger gains (a 1 cm tilt at the start) made the follower
    align to a phantom 4° heading and drift sideways, unseen, until a ray left the plate."""
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(17, 18, aligned_sigma_deg=1.5)
    for _ in range(30):  # standing still, as placed
        flt.update((17, 18))
    assert abs(math.degrees(flt.state[2])) < 0.5 * math.degrees(math.atan(1 / 14))
    assert flt.bias_cm > 0.4


def test_start_aligned_prior_is_dropped_when_the_pair_reads_a_clear_tilt():
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(14, 20, aligned_sigma_deg=1.5)
    assert math.degrees(flt.state[2]) == pytest.approx(math.degrees(math.atan(6 / 14)), abs=3)
    assert abs(flt.bias_cm) < 0.2


# -- robustness: association, divergence (controllers/estimation.py) ---------------


def _true_ranges(geo, state):
    """What each ray really reads: the nearest face of the leader's body it meets."""
    from emir_console.controllers.estimation import associate

    out = []
    for ray in geo.rays:
        face = associate(ray, geo, state, margin_cm=0.0)
        out.append(None if face is None else round(ray_hit(ray, face, state)[0]))
    return tuple(out)


def test_a_ray_on_the_leaders_side_is_read_as_its_side_not_its_plate():
    """Regression: in a long turn the follower took one ranger's view of the leader's
    side for its rear plate and drove on a confident wrong estimate."""
    geo = behind_geometry(30.0, 25.0, 14.0, 17.0)
    # The leader has turned 50° left and sits to the right: both rays pass its plate
    # and meet its left flank, 33 and 22 cm away.
    truth = (52.0, -8.0, math.radians(50.0))
    readings = _true_ranges(geo, truth)
    assert None not in readings
    from emir_console.controllers.estimation import associate

    assert all(associate(ray, geo, truth) is geo.others[0] for ray in geo.rays)
    flt = LeaderPoseFilter(geo)
    flt.initialized = True
    flt.state = (truth[0] + 1.0, truth[1] - 1.0, truth[2] - math.radians(3.0))
    for _ in range(10):
        flt.update(readings)
    assert flt.faces == ["left", "left"]
    assert flt.state[0] == pytest.approx(truth[0], abs=2.0)
    assert math.degrees(flt.state[2]) == pytest.approx(50.0, abs=6.0)
    assert not flt.divergent()


def test_readings_that_keep_disagreeing_with_the_estimate_make_it_divergent():
    """A confident wrong estimate (here: the leader believed 10 cm farther) that the
    rays contradict reading after reading is declared divergent; one spike is not."""
    from dataclasses import replace

    from emir_console.controllers.estimation import FilterNoise

    geo = behind_geometry(30.0, 25.0, 14.0, 17.0)
    # Spike acceptance off: only the divergence test can end the disagreement here.
    flt = LeaderPoseFilter(geo, replace(FilterNoise(), spike_accept_after=10**6))
    flt.initialize(17, 17)
    for _ in range(20):
        flt.update((17, 17))
    assert not flt.divergent()
    flt.update((30, 17))  # one spike: the window's median does not move
    assert not flt.divergent()
    flt.state = (flt.state[0] + 10.0, flt.state[1], flt.state[2])
    flt.cov[0, 0] = 0.25  # …and sure of it
    verdicts = []
    for _ in range(6):
        flt.update((17, 17))
        verdicts.append(flt.divergent())
    assert verdicts[-1] and not verdicts[0]


def test_a_reading_far_past_the_face_while_the_partner_sees_it_is_an_edge():
    """A Sharp past the plate's edge reads what lies behind it (here 45 cm): that pins
    where along the plate the rays are, instead of dragging the gap to 45 cm."""
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(17, 17)
    for _ in range(3):
        report = flt.update((45, 17))
    assert report.edge[0] and not report.used[0]
    assert flt.gap_cm() == pytest.approx(17.0, abs=1.0)
    assert flt.state[1] < -1.0  # the plate slid right, past the left ray


def _drive_with_unseen_curvature(curvature_states: bool, leader_deg_per_m: float):
    """Both robots' counters say "straight ahead, 2 cm a step"; in truth the leader also
    curves at ``leader_deg_per_m`` (a tyre mismatch its encoders do not see), while the
    follower turns to keep it ahead (its own turn its counters see). 2 m with the rays
    on the plate, then 40 cm with both rays blank (a dropout: prediction only). Returns
    the filter and its relative-heading error at the end of the dropout, degrees."""
    from dataclasses import replace

    from emir_console.controllers.estimation import FilterNoise
    from emir_console.controllers.odometry import compose, inverse

    geo = behind_geometry(30.0, 25.0, 14.0, 17.0)
    flt = LeaderPoseFilter(geo, replace(FilterNoise(), curvature_states=curvature_states))
    flt.initialize(17, 17)
    true = geo.reference
    kappa = math.radians(leader_deg_per_m) / 100.0  # rad per cm
    for k in range(120):
        follower = (2.0, 0.0, 0.5 * true[2])
        true = compose(compose(inverse(follower), true), (2.0, 0.0, kappa * 2.0))
        flt.predict_motion(follower, (2.0, 0.0, 0.0), 0.2, 0.3)
        if k < 100:
            hits = (ray_hit(r, geo.surface, true) for r in geo.rays)
            flt.update(tuple(round(h[0]) if h else None for h in hits))
    return flt, math.degrees(flt.state[2] - true[2])


def test_the_filter_learns_a_curvature_the_counters_do_not_see():
    """A leader whose tyres differ curves while its counters say straight. As a state,
    the filter learns that drift and, when the rays drop out, predicts it: the relative
    heading stays right, where the drift taken as white noise is off by the whole turn
    (15°/m over 40 cm: 6°)."""
    flt, error_deg = _drive_with_unseen_curvature(True, 15.0)
    # Side by side at one speed only the difference of the two drifts shows (the tilt
    # grows by it); it is learned to within a few °/m.
    k_follower, k_leader = (math.degrees(k) * 100 for k in flt.curvature_per_cm)  # °/m
    assert k_leader - k_follower == pytest.approx(15.0, abs=4.0)
    _, white_error_deg = _drive_with_unseen_curvature(False, 15.0)
    assert abs(error_deg) < 3.0 < abs(white_error_deg)
    # No drift: nothing learned beyond the noise of whole-cm readings.
    still, _ = _drive_with_unseen_curvature(True, 0.0)
    assert all(abs(math.degrees(k) * 100) < 3.0 for k in still.curvature_per_cm)


def test_the_filter_steers_by_a_learned_curvature_and_not_by_its_prior():
    """What the controller steers by: each curvature state shrunk by k² / (k² + σ²). A
    state at one σ of its uncertainty steers by half, one at three σ by nine tenths;
    after 2 m of a 15°/m drift most of the learned difference is steered by."""
    learned, _ = _drive_with_unseen_curvature(True, 15.0)
    k_f, k_l = learned.curvature_per_cm
    s_f, s_l = learned.steering_curvatures_per_cm()
    assert 0.6 * (k_l - k_f) < s_l - s_f < k_l - k_f
    sigma = math.sqrt(learned.cov[4, 4])
    learned.curvature_per_cm = [sigma, -3 * math.sqrt(learned.cov[5, 5])]
    s_f, s_l = learned.steering_curvatures_per_cm()
    assert s_f == pytest.approx(0.5 * sigma)
    assert s_l == pytest.approx(0.9 * learned.curvature_per_cm[1])
    from dataclasses import replace

    off = LeaderPoseFilter(learned.geometry, replace(learned.noise, curvature_states=False))
    off.curvature_per_cm = [1e-3, 1e-3]
    assert off.steering_curvatures_per_cm() == (0.0, 0.0)


def test_the_leaders_rear_ranger_reads_the_reference_gap_on_the_followers_front():
    behind = behind_geometry(30.0, 25.0, 14.0, 17.0)
    assert back_hit(behind, behind.reference) == pytest.approx((17.0, 0.0))
    # The plate's centre gap is ff's range × cos ψ, wherever along it the pair looks.
    x, y, psi = behind.reference[0], 4.0, math.radians(25.0)
    range_cm, _ = back_hit(behind, (x, y, psi))
    centre_x = x - 15.0 * math.cos(psi)  # the plate's centre, in the follower's frame
    assert range_cm * math.cos(psi) == pytest.approx(centre_x - 15.0)
    beside = beside_geometry(30.0, 25.0, 14.0, 17.0)
    assert back_hit(beside, beside.reference) is None  # no rear view side by side


def _pair_readings(flt, truth):
    return tuple(round(h[0]) for h in flt.predicted(truth))


def _held_on_a_turn(use_back: bool, off_cm: float):
    """Placed square at the reference gap (ff's offset is learned there), then locked on
    afresh on a sustained turn: the plate turned 25°, the follower 5 cm to the right of
    its centre by ``off_cm``. The pair cannot tell where along the plate it looks, and the estimate
    starts with the plate centred on it. Readings exact but for whole-cm rounding."""
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(17, 17, aligned_sigma_deg=1.5)
    for _ in range(20):
        flt.update((17, 17))
        if use_back:
            flt.back_update(17)
    psi = math.radians(25.0)
    truth = (15.0 + 17.0 + 15.0 * math.cos(psi), -off_cm + 15.0 * math.sin(psi), psi)
    ranges = [h[0] for h in flt.predicted(truth)]
    # The pair's mean range is short of the plate's centre gap (17) by 5 cm × tan 25°.
    assert 17.0 - sum(ranges) / 2 == pytest.approx(off_cm * math.tan(psi))
    flt.reset()
    flt.initialize(*_pair_readings(flt, truth))
    for _ in range(30):
        flt.update(_pair_readings(flt, truth))
        if use_back:
            flt.back_update(round(back_hit(flt.geometry, truth)[0]))
    return flt, truth


@pytest.mark.parametrize("off_cm", [2.0, 3.0, 4.0])
def test_the_leaders_rear_ranger_finds_where_along_the_plate_the_follower_is(off_cm):
    """Regression (robustness draw 444, circle behind): on a sustained turn the pair read
    the right range and tilt while the follower rode 4–5 cm off the plate's centre, which
    was then 2.3 cm further than the gap held. ff reads the plate centre's gap × 1/cos ψ,
    wherever along the plate the pair looks."""

    def centre_gap_cm(state):  # the plate's centre, ahead of the follower's front
        return state[0] - 15.0 * math.cos(state[2]) - 15.0

    pair_only, truth = _held_on_a_turn(False, off_cm)
    with_back, _ = _held_on_a_turn(True, off_cm)
    assert centre_gap_cm(truth) == pytest.approx(17.0)
    assert abs(centre_gap_cm(pair_only.state) - 17.0) > 1.0
    assert abs(centre_gap_cm(with_back.state) - 17.0) < 0.5
    assert abs(with_back.state[1] - truth[1]) < abs(pair_only.state[1] - truth[1])


def test_the_rear_rangers_offset_is_learned_standing_square():
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    flt.initialize(17, 17, aligned_sigma_deg=1.5)
    for _ in range(30):
        flt.update((17, 17))
        assert flt.back_update(19) is True  # ff reads 2 cm long
    assert flt.back_bias_cm == pytest.approx(2.0, abs=0.3)
    assert flt.gap_cm() == pytest.approx(17.0, abs=0.3)  # the gap stays the pair's


def test_the_rear_ranger_is_not_used_off_the_followers_front_nor_as_a_spike():
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0))
    assert flt.back_update(17) is None  # not locked on
    flt.initialize(17, 17)
    before = flt.state
    assert flt.back_update(40) is False  # gated: a spike moves nothing
    assert flt.state == before
    x, _, psi = flt.state
    flt.state = (x, 14.0, psi)  # ff would hit past the follower's front-left corner
    assert flt.back_update(17) is None


@pytest.mark.parametrize("offset_sigma_cm", [0.0, 0.85])
def test_the_pairs_common_offset_is_weighed_against_the_rear_ranger(offset_sigma_cm):
    """Standing square at the reference gap, the pair reads 2 cm long (both rays: a
    common offset no ray of the pair can see) and the leader's ff reads the gap true.
    With the common offset as a state the filter shares the 2 cm out between the two
    sensors by their priors, σ_c² / (σ_c² + σ_ff²) of it to the pair; with it inert
    (σ 0: calibrated) the gap is the pair's, and ff's offset takes all of it."""
    from emir_console.controllers.estimation import FilterNoise

    noise = FilterNoise(
        pair_bias_sigma_cm=2.0, pair_offset_sigma_cm=offset_sigma_cm, back_bias_sigma_cm=1.2
    )
    flt = LeaderPoseFilter(behind_geometry(30.0, 25.0, 14.0, 17.0), noise)
    flt.initialize(19, 19, aligned_sigma_deg=1.5)
    for _ in range(60):
        flt.update((19, 19))
        assert flt.back_update(17) is True
    share = offset_sigma_cm**2 / (offset_sigma_cm**2 + 1.2**2)
    assert flt.pair_offset_cm == pytest.approx(2.0 * share, abs=0.15)
    assert flt.gap_cm() == pytest.approx(19.0 - 2.0 * share, abs=0.15)
    assert flt.back_bias_cm - flt.pair_offset_cm == pytest.approx(-2.0, abs=0.15)
    flt.reset()  # a loss: the offsets are the rangers', they outlive the leader
    flt.initialize(19, 19)
    assert flt.gap_cm() == pytest.approx(19.0 - 2.0 * share, abs=0.3)


def test_turn_to_face_finds_the_smallest_turn_that_shows_the_face_or_none() -> None:
    """Turning on the spot changes where the rays point, never which of the leader's
    faces is toward the follower."""
    behind, beside = (
        behind_geometry(30.0, 25.0, 14.0, 17.0),
        beside_geometry(30.0, 25.0, 14.0, 17.0),
    )
    reach, ranges = math.radians(90), (10.0, 80.0)
    assert turn_to_face(behind, behind.reference, reach, ranges) == 0.0
    assert turn_to_face(beside, beside.reference, reach, ranges) == 0.0
    assert turn_to_face(beside, behind.reference, reach, ranges) is None  # leader ahead
    assert turn_to_face(behind, beside.reference, reach, ranges) is None  # on the right

    def seen_after_turning(state, turn_deg: float):
        """``state`` as the follower sees it after it turned by ``turn_deg`` (+ left)."""
        a = math.radians(-turn_deg)
        x, y, psi = state
        return (math.cos(a) * x - math.sin(a) * y, math.sin(a) * x + math.cos(a) * y, psi + a)

    # Turned away from the reference pose, the way back points the pair at the middle
    # of the face (not at the first turn that shows it, where a ray grazes its edge).
    right_60 = seen_after_turning(behind.reference, -60)  # the leader now lies to the left
    turn = turn_to_face(behind, right_60, reach, ranges)
    assert turn is not None and math.degrees(turn) == pytest.approx(60, abs=2)
    assert turn_to_face(behind, right_60, math.radians(20), ranges) is None  # out of reach
    left_40 = seen_after_turning(beside.reference, 40)
    turn = turn_to_face(beside, left_40, reach, ranges)
    assert turn is not None and math.degrees(turn) == pytest.approx(-40, abs=2)
    # Within reach of the face's near edge only, it aims at the middle of what it reaches.
    edge = turn_to_face(behind, right_60, math.radians(56), ranges)
    assert edge is not None and 50 < math.degrees(edge) < 56


def test_a_seeded_side_pair_corrects_on_the_rear_plate_what_a_turn_got_wrong():
    """A move out from behind to beside: the follower turns 90° left on the spot, its
    counters reading 7 % short, and drives out past the leader's rear plate with its
    right-side pair on it. Seeded from the behind filter (the pose, its covariance and
    the learned curvatures; its own ranger priors, another pair), the side pair's
    filter takes the plate's distance and tilt: the turn's 6° heading error shrinks,
    and the distance across to the plate is kept within a centimetre."""
    import numpy as np

    from emir_console.controllers.odometry import compose, inverse

    behind = behind_geometry(30.0, 25.0, 14.0, 17.0)
    geo = side_pair_on_rear_geometry(30.0, 25.0, 14.0, 17.0)
    source = LeaderPoseFilter(behind)
    source.initialize(17, 17)
    source.curvature_per_cm = [1e-4, -2e-4]
    source.bias_cm = 0.7
    guide = LeaderPoseFilter(geo)
    guide.seed(source, sensors=False)
    assert guide.initialized and guide.state == source.state
    assert guide.curvature_per_cm == [1e-4, -2e-4] and guide.bias_cm == 0.0
    assert np.allclose(guide.cov[:3, :3], source.cov[:3, :3])
    true = (behind.reference[0], 6.0, 0.0)  # 6 cm to the left of the plate's centre
    for _ in range(9):  # the counters say 10° a step; it turns 10.7°
        true = compose(inverse((0.0, 0.0, math.radians(10.7))), true)
        guide.predict_motion((0.0, 0.0, math.radians(10.0)), (0.0, 0.0, 0.0), 0.2, 0.3)
    turned_error = guide.state[2] - true[2]
    assert math.degrees(turned_error) == pytest.approx(6.3, abs=0.1)
    for _ in range(8):  # 2 cm a step along its heading, the pair reading the plate
        true = compose(inverse((2.0, 0.0, 0.0)), true)
        guide.predict_motion((2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.2, 0.3)
        hits = [ray_hit(r, geo.surface, true) for r in geo.rays]
        on = [h is not None and abs(h[1]) <= geo.surface.half_length_cm for h in hits]
        guide.update(tuple(round(h[0]) if ok else None for h, ok in zip(hits, on, strict=True)))
    assert abs(guide.state[2] - true[2]) < 0.7 * abs(turned_error)
    assert abs(guide.state[1] - true[1]) < 1.0


def test_a_heading_prior_is_taken_unless_the_pair_reads_a_clear_tilt():
    """The prior a move's tracks give at a lock (or "placed parallel"): a small tilt
    the pair reads is pulled toward it; a clear tilt overrules it (gated)."""
    geo = beside_geometry(30.0, 25.0, 14.0, 17.0)
    small = LeaderPoseFilter(geo)
    small.initialize(17, 19)
    read = small.state[2]
    assert small.heading_prior(0.0, 2.0)
    assert abs(small.state[2]) < 0.5 * abs(read)
    clear = LeaderPoseFilter(geo)
    clear.initialize(14, 26)
    read = clear.state[2]
    assert not clear.heading_prior(0.0, 2.0)
    assert clear.state[2] == read

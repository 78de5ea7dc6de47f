"""Ray geometry and the leader-pose filter."""

import math

import pytest

from emir_console.controllers.estimation import (
    LeaderPoseFilter,
    behind_geometry,
    beside_geometry,
    ray_hit,
)


@pytest.mark.parametrize("build", [behind_geometry, beside_geometry])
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

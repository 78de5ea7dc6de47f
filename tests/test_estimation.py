"""Ray geometry and the leader-pose filter."""

import math

import pytest

from emir_console.estimation import LeaderPoseFilter, behind_geometry, beside_geometry, ray_hit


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
    report = flt.update((None, 17))  # the left ray sees nothing: the plate slid right
    assert report.edge[0]
    assert flt.state[1] < -1.0

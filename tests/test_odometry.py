"""Each robot's odometry: pose algebra, quantised cells, validation of every signal."""

import math

import pytest

from emir_console.controllers.odometry import (
    OdometryConfig,
    RobotOdometry,
    between,
    compose,
    inverse,
)


def test_compose_inverse_and_between_are_rigid_motions():
    a, b = (10.0, -4.0, 0.7), (3.0, 2.0, -0.2)
    assert compose(a, inverse(a)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert compose(a, between(a, b)) == pytest.approx(b)


def drive(
    odo, seconds, speed_pct, rotation_pct, *, counters=True, azimuth=True, t0=0.0, travel=1.0
):
    """A robot at constant (speed, rotation) reporting at 10 Hz, with true counters; it
    travels ``travel`` × what its % gives at the nominal 0.30 m/s."""
    cm_s, rad_s = speed_pct * 0.30, rotation_pct * 2 * 0.30 / 0.22 / 100
    odo.command((speed_pct, rotation_pct), t0)
    for k in range(1, int(seconds * 10) + 1):
        t = t0 + k / 10
        path_cm, heading_deg = cm_s * (t - t0), math.degrees(rad_s * (t - t0))
        odo.observe(
            speed_pct,
            rotation_pct,
            t,
            azimuth_deg=(2 * round(heading_deg / 2)) % 360 if azimuth is True else azimuth,
            path_count=int(path_cm * travel / 1.03) if counters else None,
            angle_count=int(heading_deg / 2.14) if counters else None,
        )
    return cm_s * seconds, math.degrees(rad_s * seconds)


def test_counters_and_azimuth_give_a_heading_finer_than_either_step():
    odo = RobotOdometry()
    odo.observe(0, 0, 0.0, azimuth_deg=0.0, path_count=0, angle_count=0)
    path_cm, heading_deg = drive(odo, 3.0, 20, 5, t0=0.0)
    x, y, th = odo.pose_at(3.0)
    assert math.degrees(th) == pytest.approx(heading_deg, abs=1.0)
    assert math.hypot(x, y) == pytest.approx(path_cm, abs=1.5)
    assert "angle counter" in odo.sources and "azimuth" in odo.sources


def test_a_frozen_azimuth_is_ignored_once_the_robot_has_turned():
    odo = RobotOdometry()
    odo.observe(0, 0, 0.0, azimuth_deg=0.0, path_count=0, angle_count=0)
    _, heading_deg = drive(odo, 4.0, 0, 20, azimuth=0.0)
    assert not odo.azimuth.alive
    assert odo.angle_counter.alive
    assert math.degrees(odo.pose_at(4.0)[2]) == pytest.approx(heading_deg, abs=2.5)


def test_without_counters_the_reported_rates_carry_the_pose():
    odo = RobotOdometry()
    odo.observe(0, 0, 0.0, azimuth_deg=0.0)
    path_cm, _ = drive(odo, 2.0, 40, 0, counters=False)
    assert odo.pose_at(2.0)[0] == pytest.approx(path_cm, rel=0.1)


def test_rate_fields_stuck_at_zero_fall_back_to_the_commanded_motion():
    odo = RobotOdometry()
    odo.command((50, 0), 0.0)
    for k in range(1, 21):  # a firmware that reports 0 % while driving
        odo.observe(0, 0, k / 10, azimuth_deg=0.0)
    assert not odo.rates_alive
    assert odo.pose_at(2.0)[0] > 0.5 * 50 * 0.30 * 1.7  # it is believed to be moving


def test_past_the_last_packet_the_pose_is_extrapolated_by_the_command():
    odo = RobotOdometry()
    odo.observe(30, 0, 0.0, azimuth_deg=0.0, path_count=0, angle_count=0)
    odo.command((30, 0), 0.0)
    ahead = odo.pose_at(0.2)
    assert ahead[0] == pytest.approx(30 * 0.30 * 0.2, abs=0.2)
    held = odo.pose_at(0.4, hold_after_s=0.2)
    assert held[0] == pytest.approx(2 * ahead[0], abs=0.3)


@pytest.mark.parametrize(("speed_pct", "travel"), [(40, 1.08), (-40, 0.92), (25, 0.9)])
def test_a_robots_speed_per_percent_is_learned_from_its_path_counter(speed_pct, travel):
    """Real eMIRs' top speeds differ (±10 %): the path counter shows what the % does."""
    gains = []
    for seconds in (0.5, 4.0):
        odo = RobotOdometry()
        odo.observe(0, 0, 0.0, azimuth_deg=0.0, path_count=0, angle_count=0)
        drive(odo, seconds, speed_pct, 0, travel=travel)
        gains.append(odo.speed_gain)
    assert gains[0] == 1.0  # under 6 cm of travel: not enough to tell yet
    assert gains[1] == pytest.approx(travel, abs=0.02)


@pytest.mark.parametrize(
    ("speed_pct", "travel", "learn"),
    [(8, 1.1, True), (40, 2.0, True), (40, 1.1, False)],
    ids=["crawling", "implausible-counter", "switched-off"],
)
def test_crawling_an_implausible_counter_or_the_switch_teach_no_speed_gain(
    speed_pct, travel, learn
):
    """Below 12 % stiction breaks the proportion; a counter twice the rates is broken."""
    odo = RobotOdometry(OdometryConfig(learn_speed_gain=learn))
    odo.observe(0, 0, 0.0, azimuth_deg=0.0, path_count=0, angle_count=0)
    drive(odo, 8.0, speed_pct, 0, travel=travel)
    assert odo.speed_gain == 1.0

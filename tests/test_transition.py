"""The move between formations (emir_console/controllers/transition.py): its plan, its
clearance check, and its steps driven on an ideal differential-drive pose."""

from __future__ import annotations

import math

import pytest

from emir_console.controllers.estimation import behind_geometry, beside_geometry
from emir_console.controllers.odometry import inverse
from emir_console.controllers.transition import (
    Leg,
    MoveConfig,
    plan_clear,
    plan_legs,
    plan_move,
)

LENGTH, WIDTH = 30.0, 25.0
BEHIND = behind_geometry(LENGTH, WIDTH, 14.0, 17.0).reference
BESIDE = beside_geometry(LENGTH, WIDTH, 14.0, 17.0).reference
AT_BEHIND = (-47.0, 0.0, 0.0)  # the follower in the leader's frame, held behind
AT_BESIDE = (0.0, 42.0, 0.0)  # … held beside, on the leader's left


def test_the_goals_are_the_formations_places_in_the_leaders_frame() -> None:
    assert inverse(BEHIND) == pytest.approx(AT_BEHIND)
    assert inverse(BESIDE) == pytest.approx(AT_BESIDE)


def test_to_beside_goes_out_sideways_behind_then_forward_along_the_flank() -> None:
    legs = plan_legs(AT_BEHIND, AT_BESIDE, to_beside=True)
    assert legs == (Leg(-47.0, 42.0, reverse=False), Leg(0.0, 42.0, reverse=False))


def test_to_behind_backs_along_the_flank_then_crosses_behind() -> None:
    legs = plan_legs(AT_BESIDE, (-55.0, 0.0, 0.0), to_beside=False)
    assert legs == (Leg(-55.0, 42.0, reverse=True), Leg(-55.0, 0.0, reverse=False))


def test_the_moves_end_with_room_to_spare_and_following_closes_the_gap() -> None:
    # To behind, short of the gap: the last turn's corner clears the plate.
    move = plan_move(AT_BESIDE, BEHIND, False, LENGTH, WIDTH, 0.0)
    assert move is not None
    assert move.goal == pytest.approx((-47.0 - MoveConfig().behind_room_cm, 0.0, 0.0))
    # To beside, wider than the gap: the forward leg's drift does not reach the flank.
    move = plan_move(AT_BEHIND, BESIDE, True, LENGTH, WIDTH, 0.0)
    assert move is not None
    assert move.goal == pytest.approx((0.0, 42.0 + MoveConfig().beside_room_cm, 0.0))
    assert move.legs == (Leg(-47.0, 50.0, reverse=False), Leg(0.0, 50.0, reverse=False))


def test_a_plan_through_the_leader_is_refused() -> None:
    # Beside but far ahead of the leader: to behind, the cross leg would pass through it.
    ahead = (40.0, 42.0, 0.0)
    legs = plan_legs(ahead, (-55.0, 0.0, 0.0), to_beside=False)
    assert plan_clear(ahead, legs, LENGTH, WIDTH, 4.0)  # back along the flank, then across
    # Nose to nose at 10 cm, "behind": the sideways leg starts inside the clearance.
    close = (-35.0, 0.0, 0.0)
    assert plan_move(close, BESIDE, True, LENGTH, WIDTH, 0.0) is None
    # A leg that crosses the leader's body.
    assert not plan_clear((-47.0, 0.0, 0.0), (Leg(47.0, 0.0, False),), LENGTH, WIDTH, 4.0)


def drive(start, move, steps=2000, dt_s=0.05, cm_s_per_pct=0.29, rad_s_per_pct=0.0273):
    """Step ``move`` on an ideal robot (no lag) from ``start``; the poses visited and
    the last step's output."""
    x, y, th = start
    poses = [start]
    for _ in range(steps):
        out = move.step((x, y, th))
        if out is None:
            return poses, None
        v = out[0] * cm_s_per_pct
        w = out[1] * rad_s_per_pct
        x += v * math.cos(th) * dt_s
        y += v * math.sin(th) * dt_s
        th += w * dt_s
        poses.append((x, y, th))
    return poses, out


@pytest.mark.parametrize(
    ("start", "reference", "to_beside"),
    [(AT_BEHIND, BESIDE, True), (AT_BESIDE, BEHIND, False)],
)
def test_the_move_reaches_its_goal_and_faces_the_leaders_heading(
    start, reference, to_beside
) -> None:
    move = plan_move(start, reference, to_beside, LENGTH, WIDTH, 0.0)
    assert move is not None
    poses, last = drive(start, move)
    assert last is None, f"not done: {last}"
    x, y, th = poses[-1]
    gx, gy, gth = move.goal
    assert math.hypot(x - gx, y - gy) < 3.0
    assert abs(math.degrees(th - gth)) <= MoveConfig().heading_tolerance_deg + 1.0
    # Never nearer the leader's body than the plan allows (its half-diagonal + clearance).
    radius = math.hypot(LENGTH, WIDTH) / 2
    for px, py, _ in poses:
        dx, dy = max(abs(px) - LENGTH / 2, 0.0), max(abs(py) - WIDTH / 2, 0.0)
        assert math.hypot(dx, dy) >= radius + 2.0


def test_the_move_turns_on_the_spot_before_each_leg_and_backs_up_along_the_flank() -> None:
    move = plan_move(AT_BEHIND, BESIDE, True, LENGTH, WIDTH, 0.0)
    assert move is not None
    speed, rotation, doing = move.step(AT_BEHIND)
    assert (speed, rotation) == (0, MoveConfig().turn_pct)  # left, toward the leader's left
    assert doing == "leg 1 of 2: turning to face along it"
    back = plan_move(AT_BESIDE, BEHIND, False, LENGTH, WIDTH, 0.0)
    assert back is not None
    speed, rotation, doing = back.step(AT_BESIDE)
    assert speed == -MoveConfig().speed_pct and rotation == 0
    assert doing.startswith("leg 1 of 2: backing up")


def test_the_move_gives_up_after_its_time() -> None:
    move = plan_move(AT_BEHIND, BESIDE, True, LENGTH, WIDTH, 10.0)
    assert move is not None
    assert not move.timed_out(10.0 + MoveConfig().timeout_s)
    assert move.timed_out(10.0 + MoveConfig().timeout_s + 0.1)

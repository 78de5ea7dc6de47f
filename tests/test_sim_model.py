"""Drive physics: mixing, kinematics, the wheel-speed loop's lag, contact geometry."""

from __future__ import annotations

import math

import pytest

from emir_console import protocol as P
from emir_console.sim import Pose, RobotParams, World
from emir_console.sim.model import (
    Drivetrain,
    advance_pose,
    body_corners,
    mix_wheels,
    separation_m,
)


def drive(world: World, packet: bytes, seconds: float, name: str = "red") -> None:
    """Repeat ``packet`` every 0.2 s for ``seconds`` (a console's heartbeat)."""
    for _ in range(round(seconds / 0.2)):
        world.write(name, packet)
        world.step(0.2)


def lone_robot() -> World:
    return World(robots=("red",))


def test_mixing_follows_the_doc() -> None:
    assert mix_wheels(50, 10) == (40, 60)
    assert mix_wheels(90, 30) == (60, 100)  # clamped
    assert mix_wheels(0, -100) == (100, -100)
    assert mix_wheels(50, 10, flipped=True) == (60, 40)


def test_advance_pose_arcs() -> None:
    track = 0.22
    straight = advance_pose(Pose(), 0.1, 0.1, track)
    assert straight == Pose(0.1, 0.0, 0.0)
    spin = advance_pose(Pose(), -track * math.pi / 4, track * math.pi / 4, track)
    assert spin.heading_rad == pytest.approx(math.pi / 2)
    assert math.hypot(spin.x_m, spin.y_m) == pytest.approx(0, abs=1e-12)
    # a quarter circle of radius 1 m turning left ends at (1, 1)
    r = 1.0
    quarter = advance_pose(
        Pose(), (r - track / 2) * math.pi / 2, (r + track / 2) * math.pi / 2, track
    )
    assert (quarter.x_m, quarter.y_m) == pytest.approx((1.0, 1.0))


def test_dead_zone_holds_the_wheel() -> None:
    drive_train = Drivetrain(RobotParams())
    drive_train.pwm_pct = [3.0, -3.9]
    assert drive_train.advance(1.0) == (0.0, 0.0)
    drive_train.pwm_pct = [100.0, 100.0]
    drive_train.advance(2.0)
    assert drive_train.speed_mps[0] == pytest.approx(0.30, rel=1e-3)


def test_straight_line_speed_at_100_percent() -> None:
    world = lone_robot()
    drive(world, P.move(100, 0), 3.0)
    x0 = world.pose("red").x_m
    drive(world, P.move(100, 0), 2.0)
    speed = (world.pose("red").x_m - x0) / 2.0
    assert speed == pytest.approx(0.30, rel=0.03)
    assert abs(world.pose("red").y_m) < 1e-9 and world.pose("red").heading_rad == 0


def test_positive_rotation_turns_counter_clockwise() -> None:
    world = lone_robot()
    drive(world, P.move(0, 100), 2.0)
    h0 = world.pose("red").heading_rad
    drive(world, P.move(0, 100), 1.0)
    rate_deg_s = math.degrees(world.pose("red").heading_rad - h0)
    if rate_deg_s < 0:
        rate_deg_s += 360
    assert rate_deg_s == pytest.approx(156, rel=0.05)
    world2 = lone_robot()
    drive(world2, P.move(30, 20), 2.0)
    pose = world2.pose("red")
    assert pose.heading_rad > 0.2 and pose.y_m > 0  # curving left


def test_step_response_is_delayed_a_few_hundred_ms() -> None:
    """A command takes effect only when the robot's slow wheel loop acts on it."""
    starts, halves = [], []
    for k in range(13):  # the command lands at every phase of the 100/260 ms loop
        world = lone_robot()
        world.step(1.0 + 0.1 * k)
        t0 = world.now_s
        samples = []
        while world.now_s < t0 + 2.5:
            if round((world.now_s - t0) / 0.01) % 20 == 0:
                world.write("red", P.move(50, 0))
            x_before = world.pose("red").x_m
            world.step(0.01)
            samples.append((world.now_s - t0, (world.pose("red").x_m - x_before) / 0.01))
        starts.append(next(t for t, v in samples if v > 1e-6))
        halves.append(next(t for t, v in samples if v >= 0.5 * 0.15))
        settled = [v for t, v in samples if t > 2.0]
        assert sum(settled) / len(settled) == pytest.approx(0.15, rel=0.05)
    assert max(starts) <= 0.4 and max(halves) <= 0.45, halves
    assert 0.15 <= sum(starts) / len(starts) <= 0.3, starts
    assert 0.2 <= sum(halves) / len(halves) <= 0.4, halves


def test_separation_of_rectangles() -> None:
    a = body_corners(Pose(0, 0, 0), 0.30, 0.25)
    b = body_corners(Pose(0.47, 0, 0), 0.30, 0.25)
    assert separation_m(a, b) == pytest.approx(0.17)
    c = body_corners(Pose(0.29, 0.1, 0.3), 0.30, 0.25)
    assert separation_m(a, c) < 0
    wall = [(0.2, -1.0), (0.2, 1.0)]
    assert separation_m(a, wall) == pytest.approx(0.05)


def test_a_radio_latency_delays_both_ways_and_loses_no_motion() -> None:
    """50 ms each way: a command reaches the robot 50 ms after it is written, its status
    reaches the console 50 ms after it was sent, and driven the same it goes as far."""
    from emir_console.protocol import FrameParser

    def drive(latency_s: float):
        world = World(robots=("red",), radio_latency_s=latency_s)
        world.write("red", P.telemetry(True))
        world.step(0.5)
        world.read("red")
        received_at = None
        for k in range(150):  # 1.5 s, the move re-sent every 0.2 s
            if k % 20 == 0:
                world.write("red", P.move(50, 0))
            world.step(0.01)
            if received_at is None and world.commands_received("red") > 1:
                received_at = world.now_s
        return received_at, world

    prompt, world0 = drive(0.0)
    late, world = drive(0.05)
    assert prompt is not None and late is not None
    assert late - prompt == pytest.approx(0.05, abs=0.011)
    assert world0.pose("red").x_m > 0.1
    # The same motion, no later than the latency (the firmware latches commands on its
    # own clock): no wheel travel is lost when a delayed command arrives.
    world.step(0.05)
    assert world0.pose("red").x_m - 1e-4 <= world.pose("red").x_m
    assert world.pose("red").x_m <= world0.pose("red").x_m + 0.15 * 0.05 + 1e-3
    # status: what the robot sends arrives 50 ms later, none of it lost
    fast, slow = World(robots=("red",)), World(robots=("red",), radio_latency_s=0.05)
    counts = []
    for world in (fast, slow):
        world.write("red", P.telemetry(True))
        parser, frames = FrameParser(), []
        for _ in range(100):
            world.step(0.01)
            frames.append(len(parser.feed(world.read("red"))))
        counts.append(frames)
    # "telemetry on" reaches the robot 50 ms late and each status comes back 50 ms
    # after it is sent: the stream is the same, 100 ms later.
    by = [[sum(c[:k]) for k in range(101)] for c in counts]
    assert by[0][30] >= 3 and by[1][30] < by[0][30]
    assert all(by[1][k + 10] == by[0][k] for k in range(10, 90))


def test_radio_latency_is_checked() -> None:
    with pytest.raises(ValueError, match=r"radio_latency_s must be 0\.\.1 s, got -0\.1"):
        World(robots=("red",), radio_latency_s=-0.1)

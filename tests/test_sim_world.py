"""The world: placements, ground truth, collisions, walls, determinism."""

from __future__ import annotations

import math

import pytest

from emir_console import protocol as P
from emir_console.sim import Pose, World, WorldConfig
from emir_console.sim.model import body_corners, separation_m


def drive(world: World, commands: dict[str, bytes], seconds: float) -> None:
    for _ in range(round(seconds / 0.2)):
        for name, packet in commands.items():
            world.write(name, packet)
        world.step(0.2)


def gap_m(world: World, a: str, b: str) -> float:
    pa, pb = world.params(a), world.params(b)
    return separation_m(
        body_corners(world.pose(a), pa.length_m, pa.width_m),
        body_corners(world.pose(b), pb.length_m, pb.width_m),
    )


def test_behind_is_a_column_17_cm_apart() -> None:
    world = World(robots=("red", "blue", "yellow"), formation="behind")
    assert world.names == ("red", "blue", "yellow")
    assert world.pose("red") == Pose()
    assert world.pose("blue").x_m == pytest.approx(-0.47)
    assert world.pose("yellow").x_m == pytest.approx(-0.94)
    for follower, leader in (("blue", "red"), ("yellow", "blue")):
        truth = world.formation_error(follower, leader, "behind")
        assert truth.gap_cm == pytest.approx(17)
        assert truth.bearing_deg == pytest.approx(0) and truth.lateral_cm == pytest.approx(0)
        assert truth.heading_error_deg == pytest.approx(0)
    assert world.colour("yellow") != world.colour("red")


def test_beside_places_each_robot_on_the_left() -> None:
    world = World(robots=("red", "blue"), formation="beside")
    assert world.pose("blue").y_m == pytest.approx(0.42) and world.pose("blue").x_m == 0
    truth = world.formation_error("blue", "red", "beside")
    assert truth.gap_cm == pytest.approx(17) and truth.bearing_deg == pytest.approx(0)
    dd, ee = world.true_distances_cm("blue")[3:5]  # the right-side pair sees the leader
    assert dd == pytest.approx(17) and ee == pytest.approx(17)


def test_start_errors_and_their_signs() -> None:
    world = World(
        WorldConfig(
            robots=("red", "blue"),
            start_gap_error_cm=5,
            start_lateral_error_cm=4,
            start_heading_error_deg=10,
        )
    )
    truth = world.formation_error("blue", "red", "behind")
    assert truth.heading_error_deg == pytest.approx(-10)  # the follower is turned left
    blue = world.pose("blue")
    assert blue.y_m == pytest.approx(0.04)  # shifted to the left of the column
    assert truth.bearing_deg < 0  # the leader is now to the follower's right
    assert truth.lateral_cm < 0
    assert 17 < truth.gap_cm < 25


def test_behind_truth_follows_a_moving_leader() -> None:
    world = World(robots=("red", "blue"))
    world.set_pose("red", Pose(0.0, 0.10, 0.0))  # leader 10 cm to the follower's left
    truth = world.formation_error("blue", "red", "behind")
    assert truth.lateral_cm == pytest.approx(10)
    assert truth.bearing_deg == pytest.approx(math.degrees(math.atan2(10, 17)))
    world.set_pose("red", Pose(0.0, 0.0, math.radians(20)))
    assert world.formation_error("blue", "red", "behind").heading_error_deg == pytest.approx(20)


def test_beside_truth_signs() -> None:
    world = World(robots=("red", "blue"), formation="beside")
    world.set_pose("red", Pose(0.05, 0.0, 0.0))  # the leader 5 cm ahead
    truth = world.formation_error("blue", "red", "beside")
    assert truth.lateral_cm == pytest.approx(5) and truth.bearing_deg > 0
    world.set_pose("red", Pose(0.0, -0.03, 0.0))
    assert world.formation_error("blue", "red", "beside").gap_cm == pytest.approx(20)


def test_robots_collide_once_and_do_not_pass_through() -> None:
    world = World(robots=("red", "blue"))
    min_gap = math.inf
    for _ in range(20):  # the follower drives into the stopped leader for 4 s
        world.write("blue", P.move(50, 0))
        for _ in range(20):
            world.step(0.01)
            min_gap = min(min_gap, gap_m(world, "red", "blue"))
    assert world.collisions == 1  # one contact event, however long it lasts
    assert min_gap > -1e-9
    assert world.pose("red") == Pose()  # not pushed: contact stops the mover
    assert gap_m(world, "red", "blue") < 0.01
    drive(world, {"blue": P.move(-50, 0)}, 1.0)
    assert gap_m(world, "red", "blue") > 0.05  # backing off works
    drive(world, {"blue": P.move(60, 0)}, 2.0)
    assert world.collisions == 2


def test_a_turning_robot_cannot_sweep_through_another() -> None:
    world = World(robots=("red", "blue"), formation="beside", gap_cm=2)
    drive(world, {"red": P.move(0, 60)}, 3.0)
    assert world.collisions >= 1
    assert gap_m(world, "red", "blue") > -1e-9


def test_arena_walls_stop_robots_and_are_seen() -> None:
    world = World(robots=("red",), arena_size_m=(1.0, 1.0))
    assert len(world.walls) == 4
    truth = world.true_distances_cm("red")
    assert truth[1] == pytest.approx(35) and truth[5] == pytest.approx(35)
    drive(world, {"red": P.move(60, 0)}, 4.0)
    assert world.wall_collisions == 1
    assert 0.34 < world.pose("red").x_m <= 0.35  # front face at the wall (x = 0.5)


def test_rays_report_true_hits_for_an_arena_view() -> None:
    world = World(robots=("red", "blue"))
    rays = world.rays("blue")
    assert [r.sensor for r in rays] == ["aa", "bb", "cc", "dd", "ee", "ff"]
    bb = rays[1]
    assert bb.length_m == pytest.approx(0.17)
    assert bb.end_xy == pytest.approx((-0.15, 0.07))  # on red's rear edge
    assert rays[5].length_m == math.inf  # nothing behind the column's tail


def test_same_seed_gives_identical_telemetry_bytes() -> None:
    def run(seed: int) -> bytes:
        world = World(robots=("red", "blue"), seed=seed)
        out = bytearray()
        world.write("blue", P.telemetry(True))
        for k in range(50):
            world.write("red", P.move(30, k % 7 - 3))
            world.write("blue", P.move(35, 0))
            world.step(0.2)
            out += world.read("blue")
        return bytes(out)

    first = run(11)
    assert len(first) > 1500
    assert run(11) == first
    assert run(12) != first


def test_unknown_robot_is_a_clear_error() -> None:
    world = World(robots=("red",))
    with pytest.raises(KeyError, match="no robot named 'green'; robots: red"):
        world.write("green", P.stop())


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="unique"):
        WorldConfig(robots=("red", "red"))
    with pytest.raises(ValueError, match="behind or beside"):
        WorldConfig(formation="diagonal")


def test_step_splits_into_small_substeps() -> None:
    coarse, fine = World(robots=("red",)), World(robots=("red",))
    coarse.write("red", P.move(60, 30))
    fine.write("red", P.move(60, 30))
    coarse.step(0.9)
    for _ in range(90):
        fine.step(0.01)
    assert coarse.now_s == pytest.approx(0.9)
    assert coarse.pose("red").x_m == pytest.approx(fine.pose("red").x_m, abs=1e-9)


def test_truth_says_whether_both_beams_are_on_the_leaders_plate() -> None:
    """The rangers' definition of "placed": both beams of the pair reach the plate."""
    from emir_console.sim.world import World as _World

    for formation, pair in (("behind", (1, 2)), ("beside", (3, 4))):
        centred = _World(robots=("red", "blue"), formation=formation)
        truth = centred.formation_error("blue", "red", formation)
        assert truth.pair_on_plate and truth.axis_gap_cm == pytest.approx(17.0)
        # 10 cm to one side, one beam passes the plate's edge and sees something else.
        offset = _World(robots=("red", "blue"), formation=formation, start_lateral_error_cm=10)
        truth = offset.formation_error("blue", "red", formation)
        assert not truth.pair_on_plate
        seen = offset.true_distances_cm("blue")
        assert max(seen[i] for i in pair) > 17 + 10
    # The leader turned 20° about its plate's centre, 3 cm to the left: the pair's mean
    # is the gap on the follower's centre line, which differs from the gap to the
    # plate's centre by lateral × tan(20°).
    import math

    from emir_console.sim.model import Pose

    turned = _World(robots=("red", "blue"))
    half = turned.params("red").length_m / 2
    theta = math.radians(20.0)
    rear_x, rear_y = -half, 0.03
    turned.set_pose(
        "red", Pose(rear_x + half * math.cos(theta), rear_y + half * math.sin(theta), theta)
    )
    truth = turned.formation_error("blue", "red", "behind")
    assert truth.pair_on_plate and truth.lateral_cm == pytest.approx(3.0)
    bb, cc = (turned.true_distances_cm("blue")[i] for i in (1, 2))
    assert (bb + cc) / 2 == pytest.approx(truth.axis_gap_cm, abs=0.5)
    assert truth.axis_gap_cm - truth.gap_cm == pytest.approx(3.0 * math.tan(theta), abs=0.01)

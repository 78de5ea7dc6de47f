"""Seeded plant variation: ranges, determinism, nominal untouched, each field bites."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from emir_console import protocol as P
from emir_console.sim import Firmware, Pose, RobotParams, SharpParams, World, WorldConfig
from emir_console.sim.sensors import SensorBank
from emir_console.sim.variation import RANGES, describe_variation, vary_one, vary_params

ROBOTS = ("red", "blue", "yellow")


# ---------------------------------------------------------------- the draws


def test_every_draw_stays_in_its_range_and_the_ranges_are_used() -> None:
    plants = [p for seed in range(150) for p in vary_params(seed, ROBOTS).values()]
    nominal = RobotParams()

    def spread(values, low, high) -> None:
        values = np.asarray(values)
        assert values.min() >= low and values.max() <= high, (values.min(), values.max())
        # Uniform over the range: 450 draws come near both ends.
        assert values.min() < low + 0.05 * (high - low)
        assert values.max() > high - 0.05 * (high - low)

    spread([p.motor_time_constant_s for p in plants], 0.15, 0.40)
    spread([p.dead_zone_pct for p in plants], 3.0, 10.0)
    spread([p.full_speed_mps / nominal.full_speed_mps for p in plants], 0.90, 1.10)
    spread([p.wheel_mismatch for p in plants], -0.04, 0.04)
    spread([p.path_counter_scale for p in plants], 0.96, 1.04)
    spread([p.angle_counter_scale for p in plants], 0.95, 1.05)
    spread([p.sharp.spike_probability for p in plants], 0.005, 0.03)
    spread([g for p in plants for g in p.sharp.gains], 0.92, 1.08)
    spread([o for p in plants for o in p.sharp.offsets_cm], -1.5, 1.5)
    for p in plants:
        assert len(p.sharp.gains) == len(p.sharp.offsets_cm) == 6
        # What does not vary stays the base's.
        assert p.track_m == nominal.track_m and p.sensor_layout == nominal.sensor_layout
        assert p.measure_period_s == nominal.measure_period_s
        assert p.sharp.noise_v == nominal.sharp.noise_v


def test_the_ranges_table_is_the_documented_one() -> None:
    assert RANGES.lag_s == (0.15, 0.40) and RANGES.dead_zone_pct == (3.0, 10.0)
    assert RANGES.top_speed_rel == 0.10 and RANGES.wheel_mismatch == 0.04
    assert RANGES.path_counter_rel == 0.04 and RANGES.angle_counter_rel == 0.05
    assert RANGES.ir_gain_rel == 0.08 and RANGES.ir_offset_cm == 1.5
    assert RANGES.spike_probability == (0.005, 0.03)


def test_same_seed_same_robots_by_index_and_every_robot_differs() -> None:
    a = vary_params(7, ROBOTS)
    assert a == vary_params(7, ROBOTS)
    assert list(a) == list(ROBOTS)
    # By place in the list, not by name, and unaffected by robots that follow.
    b = vary_params(7, ("green", "orange"))
    assert b["green"] == a["red"] and b["orange"] == a["blue"]
    assert vary_one(7, 2) == a["yellow"]
    plants = list(a.values())
    for i in range(len(plants)):
        for j in range(i + 1, len(plants)):
            assert plants[i] != plants[j]
            assert plants[i].motor_time_constant_s != plants[j].motor_time_constant_s
    assert vary_params(8, ROBOTS)["red"] != a["red"]


def test_base_supplies_what_does_not_vary() -> None:
    base = RobotParams(full_speed_mps=0.5, track_m=0.3, sharp=SharpParams(noise_v=0.05))
    for seed in range(20):
        p = vary_params(seed, ["red"], base)["red"]
        assert 0.45 <= p.full_speed_mps <= 0.55
        assert p.track_m == 0.3 and p.sharp.noise_v == 0.05


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_a_bad_seed_is_refused(seed) -> None:
    with pytest.raises(ValueError, match="whole number >= 0"):
        vary_params(seed, ROBOTS)
    with pytest.raises(ValueError, match="vary_seed"):
        WorldConfig(vary_seed=seed)


def test_describe_variation_is_one_line_with_the_values() -> None:
    p = vary_params(3, ROBOTS)["blue"]
    line = describe_variation(p)
    assert "\n" not in line
    assert f"lag {p.motor_time_constant_s:.2f} s" in line
    assert f"mismatch {p.wheel_mismatch * 100:+.1f} %" in line
    assert f"spikes {p.sharp.spike_probability * 100:.1f} %" in line
    assert "IR gain nominal" in describe_variation(RobotParams())


# ---------------------------------------------------------------- nominal untouched


def short_run_digest(**config: object) -> str:
    """Status bytes and poses of a short two-robot run."""
    world = World(WorldConfig(robots=("red", "blue"), seed=4, **config))
    digest = hashlib.sha256()
    for name in world.names:
        world.write(name, P.command("telemetry", 1))
    for k in range(15):
        world.write("red", P.command("move", 50, 20 if k < 8 else -20))
        world.write("blue", P.command("move", 45, 0))
        world.step(0.2)
        for name in world.names:
            pose = world.pose(name)
            digest.update(world.read(name))
            digest.update(repr((pose.x_m, pose.y_m, pose.heading_rad)).encode())
    return digest.hexdigest()


NOMINAL_DIGEST = "82b5f2ae610ca5d389aef05e2bccc54f5c4dfa58c0ecc2082248f17681361477"
"""The run above on the simulator as it was before plant variation existed. If
the nominal model is changed on purpose, recompute it; otherwise a mismatch
means the default robot is no longer the one every earlier figure came from."""


def test_nominal_runs_are_byte_for_byte_what_they_were() -> None:
    assert short_run_digest() == NOMINAL_DIGEST
    assert short_run_digest(vary_seed=None) == NOMINAL_DIGEST
    explicit = RobotParams(
        wheel_mismatch=0.0,
        path_counter_scale=1.0,
        angle_counter_scale=1.0,
        sharp=SharpParams(gains=None, offsets_cm=None),
    )
    assert explicit == RobotParams()
    assert short_run_digest(params={"red": explicit, "blue": explicit}) == NOMINAL_DIGEST


def test_a_vary_seed_changes_the_run_and_named_params_win() -> None:
    assert short_run_digest(vary_seed=0) != NOMINAL_DIGEST
    assert short_run_digest(vary_seed=0) == short_run_digest(vary_seed=0)
    world = World(WorldConfig(robots=ROBOTS, vary_seed=5, params={"blue": RobotParams()}))
    varied = vary_params(5, ROBOTS)
    assert world.params("red") == varied["red"]
    assert world.params("blue") == RobotParams()
    assert world.params("yellow") == varied["yellow"]  # by index in the whole list
    assert world.firmware("yellow").params == varied["yellow"]


# ---------------------------------------------------------------- each field bites


def drive_straight(params: RobotParams, seconds: float = 3.0) -> World:
    world = World(WorldConfig(robots=("red",), params={"red": params}))
    world.write("red", P.command("telemetry", 1))
    for _ in range(round(seconds / 0.2)):
        world.write("red", P.command("move", 50, 0))
        world.step(0.2)
    return world


def test_wheel_mismatch_bends_a_straight_command_and_the_odometry_does_not_notice() -> None:
    straight = drive_straight(RobotParams())
    assert straight.pose("red").heading_rad == 0.0 and straight.pose("red").y_m == 0.0
    right = drive_straight(RobotParams(wheel_mismatch=0.04))
    left = drive_straight(RobotParams(wheel_mismatch=-0.04))
    # Left wheel faster: a clockwise arc, to the right; the mirror image for m < 0.
    assert right.pose("red").heading_deg < -8 and right.pose("red").y_m < -0.03
    assert left.pose("red").heading_deg == pytest.approx(-right.pose("red").heading_deg)
    assert left.pose("red").y_m == pytest.approx(-right.pose("red").y_m)
    # The encoders (and so the loop, the counters, the azimuth) saw a straight run.
    fw = right.firmware("red")
    assert fw.angle_deg == 0.0 and fw.azimuth_deg == 0.0
    assert fw.path_m == pytest.approx(straight.firmware("red").path_m)


def last_status(fw: Firmware) -> P.Telemetry:
    frames = [f for f in P.FrameParser().feed(fw.read()) if isinstance(f, P.Telemetry)]
    return frames[-1]


def counters_after_a_drive(params: RobotParams) -> tuple[Firmware, P.Telemetry]:
    fw = Firmware(params)
    fw.receive(P.command("telemetry", 1), 0.0)
    t = 0.0
    for _ in range(15):
        fw.receive(P.command("move", 60, 25), t)
        t += 0.2
        fw.tick(t)
    return fw, last_status(fw)


def test_counter_scales_change_the_reported_counters_only() -> None:
    fw0, nominal = counters_after_a_drive(RobotParams())
    fw1, scaled = counters_after_a_drive(
        RobotParams(path_counter_scale=1.04, angle_counter_scale=0.95)
    )
    assert fw1.path_m == fw0.path_m and fw1.angle_deg == fw0.angle_deg  # the same motion
    assert nominal.path_cm > 40 and nominal.angle_deg > 60
    # pp and ss are truncated counts: the scaled ones are off by the scale, ± one unit.
    assert scaled.path_cm == pytest.approx(nominal.path_cm * 1.04, abs=1.1)
    assert scaled.angle_deg == pytest.approx(nominal.angle_deg * 0.95, abs=2.2)
    assert scaled.path_cm > nominal.path_cm and scaled.angle_deg < nominal.angle_deg
    assert scaled.azimuth_deg == nominal.azimuth_deg


def quiet(**changes: object) -> SharpParams:
    return SharpParams(**{"noise_v": 0.0, "spike_probability": 0.0, "gain_sigma": 0.0, **changes})


def test_ir_offsets_and_gains_shift_the_readings() -> None:
    true_cm = np.full(6, 20.0)
    plain = SensorBank(quiet(), np.random.default_rng(0)).sample(true_cm)
    offsets = (3.0, -3.0, 0.0, 2.0, -2.0, 0.0)
    shifted = SensorBank(quiet(offsets_cm=offsets), np.random.default_rng(0)).sample(true_cm)
    assert list(plain) == [20] * 6
    assert list(shifted) == [23, 17, 20, 22, 18, 20]
    gains = (1.08, 0.92, 1.0, 1.0, 1.0, 1.0)
    scaled = SensorBank(quiet(gains=gains), np.random.default_rng(0)).sample(true_cm)
    assert scaled[0] < 20 < scaled[1] and list(scaled[2:]) == [20] * 4  # more volts: nearer
    # Nothing seen stays nothing seen.
    far = SensorBank(quiet(offsets_cm=offsets), np.random.default_rng(0)).sample(np.full(6, np.inf))
    assert set(far) == {SharpParams().out_of_range_cm}


def test_explicit_gains_keep_the_noise_stream() -> None:
    a = SensorBank(SharpParams(), np.random.default_rng(1))
    b = SensorBank(SharpParams(gains=(1.0,) * 6), np.random.default_rng(1))
    assert np.all(b.gains == 1.0) and not np.all(a.gains == 1.0)
    assert a._rng.random() == b._rng.random()


def test_ir_offset_reaches_the_follower_in_the_world() -> None:
    def front_pair(sharp: SharpParams) -> list[int]:
        world = World(
            WorldConfig(robots=("red", "blue"), params={"blue": RobotParams(sharp=sharp)})
        )
        world.step(0.1)
        return world.firmware("blue").readings_cm[1:3]

    assert front_pair(quiet()) == [17, 17]
    assert front_pair(quiet(offsets_cm=(0.0, 4.0, -4.0, 0.0, 0.0, 0.0))) == [21, 13]


def test_spike_probability_is_the_varied_rate() -> None:
    def spikes(probability: float) -> int:
        bank = SensorBank(quiet(spike_probability=probability), np.random.default_rng(2))
        readings = np.array([bank.sample(np.full(6, 20.0)) for _ in range(500)])
        return int(np.count_nonzero(readings != 20))

    assert spikes(0.0) == 0
    assert 0.02 * 3000 < spikes(0.03) < 0.04 * 3000


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"gains": (1.0,) * 5}, "SharpParams.gains needs 6 finite numbers"),
        ({"offsets_cm": (0.0,) * 5 + (float("nan"),)}, "SharpParams.offsets_cm needs 6"),
    ],
)
def test_bad_per_sensor_values_are_refused(changes: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        SensorBank(SharpParams(**changes), np.random.default_rng(0))


@pytest.mark.parametrize(
    "changes",
    [{"wheel_mismatch": 0.6}, {"path_counter_scale": 0.0}, {"angle_counter_scale": -1.0}],
)
def test_bad_plant_fields_are_refused(changes: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(changes))):
        RobotParams(**changes)


def test_varied_plants_are_still_drivable() -> None:
    """Every corner of the ranges keeps a stable wheel loop and a sane top speed."""
    slow = dataclasses.replace(
        RobotParams(), motor_time_constant_s=0.40, dead_zone_pct=10.0, full_speed_mps=0.27
    )
    world = drive_straight(slow, seconds=4.0)
    fw = world.firmware("red")
    speed, _ = fw.measured_speeds_pct()
    assert 45 <= speed <= 55  # the loop holds 50 %
    assert world.pose("red").x_m > 0.3
    assert world.pose("red") != Pose()

"""The Sharp GP2Y0A21YK0F model: statistics, range limits, fold-back, geometry, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emir_console import protocol as P
from emir_console.protocol import FrameParser, Telemetry
from emir_console.sim import OUT_OF_RANGE_CM, Pose, SharpParams, World
from emir_console.sim.sensors import RayBundle, SensorBank, SensorLayout, cast_rays

N = 4000


def readings(true_cm: float, seed: int = 7, n: int = N, **params: float) -> np.ndarray:
    """``n`` refreshes of one ranger at a fixed true distance."""
    bank = SensorBank(SharpParams(**params), np.random.default_rng(seed), count=1)
    return np.concatenate([bank.sample(np.array([true_cm])) for _ in range(n)])


def robust_sigma(values: np.ndarray) -> float:
    """σ of the readings between the 1st and 99th percentile (ignores the rare spikes)."""
    lo, hi = np.percentile(values, [1, 99])
    return float(values[(values >= lo) & (values <= hi)].std())


@pytest.mark.parametrize(
    ("true_cm", "sigma_low", "sigma_high", "width_low", "width_high"),
    [(15, 0.2, 0.8, 1, 2), (17, 0.2, 0.8, 1, 2), (30, 0.7, 2.0, 2, 6), (60, 2.5, 6.0, 8, 20)],
)
def test_mean_and_spread(
    true_cm: float, sigma_low: float, sigma_high: float, width_low: float, width_high: float
) -> None:
    """≈1 cm spread at 15–17 cm, several cm at 60 cm; unbiased within ±2 cm."""
    for seed in (1, 2, 3):  # each seed is another sensor, with its own gain error
        r = readings(true_cm, seed)
        seen = r[r != OUT_OF_RANGE_CM]
        assert abs(float(np.median(seen)) - true_cm) <= 2
        assert abs(float(seen.mean()) - true_cm) <= 2
        assert sigma_low <= robust_sigma(seen) <= sigma_high
        width = float(np.percentile(seen, 95) - np.percentile(seen, 5))
        assert width_low <= width <= width_high  # the 90 % band, in whole centimetres
        assert np.issubdtype(r.dtype, np.integer)


def test_noise_grows_roughly_with_distance_squared() -> None:
    s17, s30, s60 = (robust_sigma(readings(d, spike_probability=0.0)) for d in (17, 30, 60))
    assert s17 < s30 < s60
    assert s60 / s17 > 5


def test_spikes_are_occasional() -> None:
    r = readings(30, n=20000)
    far_off = np.mean(np.abs(r - 30) > 12)
    assert 0.001 <= far_off <= 0.015
    assert np.ptp(readings(30, n=2000, spike_probability=0.0)) < 12


def test_out_of_range_beyond_80_cm() -> None:
    assert np.mean(readings(95) == OUT_OF_RANGE_CM) > 0.9
    assert np.mean(readings(math.inf) == OUT_OF_RANGE_CM) > 0.99
    near_limit = readings(70)
    assert 0.5 < np.mean(near_limit != OUT_OF_RANGE_CM) < 1.0  # flickers near the limit
    assert OUT_OF_RANGE_CM > P.IR_MAX_CM


def test_fold_back_below_10_cm_reads_farther_again() -> None:
    medians = {d: float(np.median(readings(d, n=500))) for d in (1, 3, 5, 7, 10)}
    assert medians[10] == pytest.approx(10, abs=1)
    assert medians[7] < medians[10]
    assert medians[5] > medians[7]
    assert medians[3] > medians[5] >= P.IR_MIN_CM - 1
    assert medians[1] > medians[3] > 12  # a touching object looks like a far one


def test_cast_rays_geometry() -> None:
    seg_a = np.array([[1.0, -1.0], [0.5, 0.02]])
    seg_b = np.array([[1.0, 1.0], [0.5, 0.1]])
    owner = np.array([-1, 0])
    rays = RayBundle(
        origins=np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.05]]),
        directions=np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]),
        owner=np.array([1, 1, 1, 0]),
    )
    lengths = cast_rays(rays, seg_a, seg_b, owner, 1.5, 75.0)
    assert lengths[0] == pytest.approx(1.0)  # the wall; the short segment lies off this ray
    assert lengths[1] == math.inf and lengths[2] == math.inf
    assert lengths[3] == pytest.approx(1.0)  # its own segment at 0.5 m is invisible to it
    slanted = RayBundle(np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([1]))
    grazing_a, grazing_b = np.array([[0.5, -0.1]]), np.array([[1.5, 0.1]])  # ~79° incidence
    assert cast_rays(slanted, grazing_a, grazing_b, np.array([-1]), 1.5, 75.0)[0] == math.inf
    assert cast_rays(slanted, grazing_a, grazing_b, np.array([-1]), 1.5, 85.0)[0] < 1.5


def test_default_layout() -> None:
    layout = SensorLayout()
    assert layout.names == ("aa", "bb", "cc", "dd", "ee", "ff")
    bb, cc, dd, ee = layout.sensors[1:5]
    assert bb.y_m - cc.y_m == pytest.approx(0.14) and bb.angle_deg == cc.angle_deg == 0
    assert dd.x_m - ee.x_m == pytest.approx(0.14) and dd.angle_deg == ee.angle_deg == -90
    assert layout.front_indices() == (1, 2)


def wall_ahead_world(distance_cm: float, seed: int = 3) -> World:
    front_m = 0.15
    x = front_m + distance_cm / 100
    return World(robots=("red",), walls=((x, -1.0, x, 1.0),), seed=seed)


def telemetry_over(world: World, seconds: float, name: str = "red") -> list[Telemetry]:
    parser = FrameParser()
    world.write(name, P.telemetry(True))
    frames: list[Telemetry] = []
    for _ in range(round(seconds / 0.5)):
        world.write(name, P.telemetry(True))
        world.step(0.5)
        frames += [f for f in parser.feed(world.read(name)) if isinstance(f, Telemetry)]
    return frames


def test_readings_through_the_world_and_the_status_bytes() -> None:
    world = wall_ahead_world(30)
    assert world.true_distances_cm("red")[1:3] == pytest.approx((30, 30))
    frames = telemetry_over(world, 20)
    assert len(frames) >= 195
    for field in (1, 2):  # bb, cc
        values = np.array([f.distances_cm[field] for f in frames])
        assert abs(float(np.median(values)) - 30) <= 2
    # aa looks 45° left from the front face: it sees the wall at 30·√2 cm; dd, ee, ff nothing
    aa = np.array([f.distances_cm[0] for f in frames])
    assert abs(float(np.median(aa)) - 30 * math.sqrt(2)) <= 3
    for field in (3, 4, 5):
        assert np.mean([f.distances_cm[field] == OUT_OF_RANGE_CM for f in frames]) > 0.95


def test_rangers_refresh_at_about_26_hz_and_hold_between() -> None:
    world = wall_ahead_world(40)
    fw = world.firmware("red")
    refreshes = 0
    held = fw.readings_cm
    for _ in range(200):  # 2 s in 10 ms steps
        world.step(0.01)
        if fw.readings_cm is not held:
            refreshes += 1
            held = fw.readings_cm
    assert 50 <= refreshes <= 54


def test_sensors_off_stop_sampling() -> None:
    world = wall_ahead_world(30)
    world.write("red", P.sensors(False))
    frames = telemetry_over(world, 2)
    assert all(f.distances_cm == (OUT_OF_RANGE_CM,) * 6 for f in frames)


def test_another_robot_is_seen_by_its_body_edges() -> None:
    world = World(robots=("red", "blue"))  # blue 17 cm behind red
    truth = world.true_distances_cm("blue")
    assert truth[1] == pytest.approx(17) and truth[2] == pytest.approx(17)
    assert world.true_distances_cm("red")[5] == pytest.approx(17)
    # turn the leader 30°: the cone still finds the nearest edge
    world.set_pose("red", Pose(0.0, 0.0, math.radians(30)))
    bb, cc = world.true_distances_cm("blue")[1:3]
    assert bb < cc  # the rear left corner swung toward the follower's left sensor

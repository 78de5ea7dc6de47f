"""How fast the simulator runs on its virtual clock: two robots, one simulated minute.

Both robots get telemetry on and a move command every 0.2 s of simulated time
(the leader drives a slow S-curve, the follower a fixed command), status
bytes are read and parsed as a console would. Prints the wall time and the
real-time ratio; the target is ≥ 50× (one simulated minute in ≤ 1.2 s).

Run: ``python benchmarks/sim_speed.py [--seconds 60] [--profile]``.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time

from emir_console import protocol
from emir_console.sim import World, WorldConfig

TARGET_RATIO = 50.0


def run(sim_seconds: float) -> tuple[float, int]:
    """Simulate; return wall seconds and the number of status packets parsed."""
    world = World(WorldConfig(robots=("red", "blue"), formation="behind", seed=1))
    parsers = {name: protocol.FrameParser() for name in world.names}
    for name in world.names:
        world.write(name, protocol.telemetry(True))
    packets = 0
    period_s = 0.2
    steps = round(sim_seconds / period_s)
    start = time.perf_counter()
    for k in range(steps):
        t = k * period_s
        world.write("red", protocol.move(40, round(8 * math.sin(t / 3))))
        world.write("blue", protocol.move(40, 0))
        world.step(period_s)
        for name, parser in parsers.items():
            packets += len(parser.feed(world.read(name)))
    return time.perf_counter() - start, packets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--profile", action="store_true", help="print the top of a profile")
    args = parser.parse_args()
    run(2.0)  # warm up imports and caches
    if args.profile:
        profile = cProfile.Profile()
        profile.enable()
        wall_s, packets = run(args.seconds)
        profile.disable()
        pstats.Stats(profile).sort_stats("cumulative").print_stats(20)
    else:
        wall_s, packets = run(args.seconds)
    ratio = args.seconds / wall_s
    verdict = "ok" if ratio >= TARGET_RATIO else f"BELOW the {TARGET_RATIO:g}x target"
    print(
        f"{args.seconds:g} simulated s for 2 robots in {wall_s:.3f} wall s:"
        f" {ratio:.0f}x real time ({packets} status packets parsed) - {verdict}"
    )


if __name__ == "__main__":
    main()

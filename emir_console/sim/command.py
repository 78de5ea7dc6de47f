"""``emir-console sim``: serve simulated robots on TCP or pty endpoints until Ctrl-C.

stdout carries one line per robot, ``NAME URL`` (flushed at once, so a script
can read them), and after the stop one ``NAME: N commands received`` line per
robot; errors go to stderr as one line naming the value and the fix. With
``--vary`` the plants are varied, and stderr says how, one line per robot.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import TextIO

from emir_console.robots import ROBOT_NAME_RULE, robot_name_problem
from emir_console.sim.options import add_world_options, join_negative_values, world_options
from emir_console.sim.server import SimServer, SimServerError, check_host
from emir_console.sim.variation import describe_variation
from emir_console.sim.world import FORMATIONS, World, WorldConfig

DEFAULT_BASE_PORT = 7001
MAX_RATE_HZ = 100.0
"""57600 bit/s carries at most ~160 status packets per second; 100 Hz leaves room."""


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the ``sim`` subcommand's options to ``parser``."""
    parser.description = (
        "Serve simulated eMIR robots, each on its own endpoint, until Ctrl-C. Prints one"
        " line per robot with the pyserial URL to connect to."
    )
    parser.add_argument(
        "--robots",
        default="red,blue",
        metavar="NAMES",
        help="comma-separated robot names, leader first (any names: " + ROBOT_NAME_RULE + ";"
        " default red,blue)",
    )
    parser.add_argument(
        "--formation",
        choices=FORMATIONS,
        default="behind",
        help="start placement: a column (behind) or side by side (beside); default behind",
    )
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)"
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_BASE_PORT,
        metavar="BASE",
        help=f"robot i listens on BASE+i (default {DEFAULT_BASE_PORT}; 0 = any free ports)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--pty", action="store_true", help="serve pseudo-terminals instead of TCP ports"
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host that is not loopback (the robots become reachable from the network)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=10.0,
        metavar="HZ",
        help="status packets per second after telemetry-on (default 10)",
    )
    parser.add_argument(
        "--short-status",
        action="store_true",
        help="send the manual's 30-digit status (no path/angle counters)",
    )
    add_world_options(parser)


def parse_robots(text: str) -> tuple[str, ...]:
    """Robot names from ``red,blue``; raises ValueError naming the bad value and the fix."""
    names = tuple(n.strip().lower() for n in text.split(",") if n.strip())
    if not names:
        raise ValueError("--robots is empty; give names like --robots red,blue")
    for name in names:
        if (problem := robot_name_problem(name)) is not None:
            raise ValueError(f"--robots {text!r}: {problem}")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"robot {name!r} is named twice in --robots; name each robot once")
        seen.add(name)
    return names


def build_world(args: argparse.Namespace) -> World:
    """The world the options describe (raises ValueError on a bad value)."""
    robots = parse_robots(args.robots)
    if not 0 < args.rate <= MAX_RATE_HZ:
        raise ValueError(f"--rate {args.rate:g} is out of range; use 0 < HZ <= {MAX_RATE_HZ:g}")
    if not 0 <= args.port <= 65535 or (args.port and args.port + len(robots) - 1 > 65535):
        raise ValueError(f"--port {args.port} is out of range; use 1024..{65535 - len(robots) + 1}")
    return World(
        WorldConfig(
            robots=robots,
            formation=args.formation,
            seed=args.seed,
            status_rate_hz=args.rate,
            long_status=not args.short_status,
            **world_options(args),
        )
    )


def run(args: argparse.Namespace, *, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Serve until SIGINT/SIGTERM; 0 on a clean stop, 2 on a bad option."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        world = build_world(args)
        if not args.pty:
            check_host(args.host, args.allow_remote)
        server = SimServer(
            world, args.host, args.port, args.pty, allow_remote=args.allow_remote
        ).start()
    except (ValueError, SimServerError) as exc:
        print(f"emir-console sim: {exc}", file=err, flush=True)
        return 2
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        if world.config.vary_seed is not None:
            for name in world.names:
                plant = describe_variation(world.params(name))
                print(
                    f"emir-console sim: {name} plant (--vary {world.config.vary_seed}): {plant}",
                    file=err,
                    flush=True,
                )
        for name, url in server.urls.items():
            print(f"{name} {url}", file=out, flush=True)
        while not stop.wait(0.2):
            if not server.running:
                print(f"emir-console sim: serving stopped: {server.error!r}", file=err)
                break
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()  # handlers stay ours until here: a second Ctrl-C must not break the stop
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for name in world.names:
        print(f"{name}: {world.commands_received(name)} commands received", file=out, flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m emir_console.sim.command``)."""
    parser = argparse.ArgumentParser(prog="emir-console sim")
    configure_parser(parser)
    return run(parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv)))


if __name__ == "__main__":
    raise SystemExit(main())

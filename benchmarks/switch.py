"""Switching formation while driving: does the follower reach the new place, lock on,
and never touch another robot, on varied plants?

Each draw drives a pair (or, with ``--chains``, a chain of three, which holds and
tells instead of moving) in formation, behind or beside, on a varied plant (``--vary``:
wheel lag, stiction, top speed and mismatch, counter scales, ranger gains and
offsets, spikes), the leader at Y 20–50 % and a gentle turn or none. After 8 s the
operator selects the other formation, and ``--phase-s`` later the first again. Per
switch and follower it measures, from the simulator's ground truth and the loop's
snapshots: whether the follower locked on in the new formation (following on an
estimate, tracking or correcting, with both rays on the formation's face by truth:
a lock on another face is counted apart) and how long that took, the least gap
between any two robots' bodies at every physics step until 3 s after the lock (or
the phase's end), collisions (and which robots touched), the warnings to the
operator and the guard's events, and the formation's RMS gap error over the last
10 s of the phase (the leader driving again). The default controller, guard on,
through the real loop on the virtual clock.

Run: ``python benchmarks/switch.py [--draws 40] [--seed 0] [--phase-s 70] [--jobs 2]
[--latency-ms 0] [--chains]``; one draw with its trace: ``--rerun INDEX``.
"""

from __future__ import annotations

import argparse
import functools
import math
import multiprocessing
import random
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from emir_console.control import ControlLoop, LoopConfig, SetFormation
from emir_console.formation import FormationMode
from emir_console.joystick import AnsweringScript, ScriptedJoystick, ScriptRow
from emir_console.link import VirtualLink
from emir_console.sim.world import World, WorldConfig

STEP_S = 0.2
PHYSICS_S = 0.01
SWITCH_AT_S = 8.0
TAIL_S = 10.0
"""The formation's RMS gap error is taken over the last this many seconds of a phase."""


@dataclass(frozen=True)
class Draw:
    index: int
    seed: int
    vary_seed: int
    start: str
    robots: tuple[str, ...]
    speed_pct: int
    turn_x: int


def make_draw(sweep_seed: int, index: int, chains: bool = False) -> Draw:
    rng = random.Random(f"emir-switch:{sweep_seed}:{index}")
    start = ("behind", "beside")[index % 2]
    robots = ("red", "blue", "yellow") if chains else ("red", "blue")
    return Draw(
        index=index,
        seed=rng.randrange(1_000_000),
        vary_seed=rng.randrange(1_000_000),
        start=start,
        robots=robots,
        speed_pct=rng.choice((20, 30, 40, 50)),
        turn_x=rng.choice((0, 0, -10, 10)),
    )


def _corners(world: World, name: str) -> list[tuple[float, float]]:
    pose, p = world.pose(name), world.params(name)
    hl, hw = p.length_m / 2, p.width_m / 2
    return [pose.to_world(sx * hl, sy * hw) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]


def _segment_distance(p, a, b) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def body_gap_cm(world: World, a: str, b: str) -> float:
    """The least distance between two robots' rectangles, cm (0 when they overlap:
    a vertex of one inside the other)."""
    pa, pb = _corners(world, a), _corners(world, b)
    for poly, other in ((pa, pb), (pb, pa)):
        for px, py in other:
            inside = all(
                (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1) <= 0
                for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1], strict=True)
            )
            if inside:
                return 0.0
    best = math.inf
    for poly, other in ((pa, pb), (pb, pa)):
        for p in other:
            for a1, a2 in zip(poly, poly[1:] + poly[:1], strict=True):
                best = min(best, _segment_distance(p, a1, a2))
    return best * 100


def run_draw(task: tuple[int, int, float, float, bool, bool]) -> list[dict[str, Any]]:
    """One draw: a record per switch and follower."""
    sweep_seed, index, phase_s, latency_ms, chains, trace = task
    d = make_draw(sweep_seed, index, chains)
    world_options: dict[str, Any] = {"vary_seed": d.vary_seed}
    if latency_ms > 0:
        world_options["radio_latency_s"] = latency_ms / 1000
    world = World(WorldConfig(robots=d.robots, formation=d.start, seed=d.seed, **world_options))
    clock = lambda: world.now_s  # noqa: E731 - the loop's clock is the world's
    links = [
        VirtualLink(n, functools.partial(world.write, n), functools.partial(world.read, n), clock)
        for n in d.robots
    ]
    end_s = SWITCH_AT_S + 2 * phase_s
    script = [ScriptRow(0, 0, 0), ScriptRow(1, d.turn_x, d.speed_pct)]
    script.append(ScriptRow(end_s, d.turn_x, d.speed_pct))
    start = FormationMode(d.start)
    other = FormationMode.BESIDE if start is FormationMode.BEHIND else FormationMode.BEHIND
    # The operator answers when the leader waits for one (after a switch's move).
    loop = ControlLoop(
        links,
        AnsweringScript(
            ScriptedJoystick(script), lambda: loop.snapshot is None or loop.snapshot.armed
        ),
        LoopConfig(formation=start, start_armed=True),
        clock=clock,
    )
    phases = [(SWITCH_AT_S, other), (SWITCH_AT_S + phase_s, start)]
    followers = range(1, len(d.robots))
    stats = {
        (p, k): {
            "locked_s": None,
            "gap_min": math.inf,
            "sq": [],
            "warn": set(),
            "guard": set(),
            "watch": True,
            "wrong_face": False,
            "moved": False,
            "last": "",
        }
        for p in range(2)
        for k in followers
    }
    collisions = [0, 0]
    contacts: list[list[str]] = [[], []]
    next_step, phase = 0.0, -1
    while world.now_s < end_s - 1e-9:
        if world.now_s >= next_step - 1e-9:
            if phase + 1 < len(phases) and world.now_s >= phases[phase + 1][0] - 1e-9:
                phase += 1
                loop.post(SetFormation(phases[phase][1]))
            snap = loop.step_safely(world.now_s)
            next_step += STEP_S
            if phase >= 0 and snap is not None:
                since = world.now_s - phases[phase][0]
                mode = str(phases[phase][1])
                phase_end = phases[phase][0] + phase_s
                for k in followers:
                    st = stats[(phase, k)]
                    name, ahead = d.robots[k], d.robots[k - 1]
                    view = snap.robots[k]
                    reason = view.terms.reason if view.terms else ""
                    st["moved"] |= (
                        view.terms is not None and view.terms.state.value == "moving to place"
                    )
                    terms = view.terms
                    following = terms is not None and terms.gap_cm is not None
                    following = following and terms.state.value in ("tracking", "correcting")
                    if following and st["locked_s"] is None and since > 0:
                        st["locked_s"] = since
                        # Locked on the leader's face the formation follows, by truth?
                        truth = world.formation_error(name, ahead, mode)
                        st["wrong_face"] = truth.pair_on_plate is False
                    st["watch"] = st["locked_s"] is None or since - st["locked_s"] < 3.0
                    st["warn"] |= {
                        e.seq
                        for e in snap.events
                        if e.level == "warning" and e.message.startswith(name + " ")
                    }
                    st["guard"] |= {
                        e.seq
                        for e in snap.events
                        if e.level == "warning" and e.message.startswith(f"guard on {name}:")
                    }
                    if st["locked_s"] is None:
                        st["last"] = reason
                    if world.now_s >= phase_end - TAIL_S:
                        st["sq"].append(world.formation_error(name, ahead, mode).gap_cm - 17.0)
                if trace:
                    commands = [snap.robots[k].command for k in followers]
                    first = snap.robots[1].terms
                    why = first.reason[:90] if first else ""
                    lead, own = world.pose(d.robots[0]), world.pose(d.robots[1])
                    rx, ry = lead.to_local(own.x_m, own.y_m)
                    turned = (own.heading_deg - lead.heading_deg + 180.0) % 360.0 - 180.0
                    rel = f"({rx * 100:.0f},{ry * 100:.0f},{turned:.0f})"
                    print(f"{world.now_s:6.1f} {rel} {snap.leader_command} {commands} {why}")
        before = world.collisions
        world.step(PHYSICS_S)
        if phase >= 0:  # the least gap, at every physics step while it is watched
            for k in followers:
                st = stats[(phase, k)]
                if st["watch"]:
                    for j in range(len(d.robots)):
                        if j != k:
                            gap = body_gap_cm(world, d.robots[k], d.robots[j])
                            st["gap_min"] = min(st["gap_min"], gap)
        if phase >= 0 and world.collisions > before:
            collisions[phase] += world.collisions - before
            names = d.robots
            touching = [
                f"{a}-{b}"
                for i, a in enumerate(names)
                for b in names[i + 1 :]
                if body_gap_cm(world, a, b) < 0.5
            ]
            contacts[phase].append(f"{world.now_s:.1f} s {'/'.join(touching) or '?'}")
        for link in links:
            link.pump()
    loop.stop_all_robots()
    out = []
    for (p, k), st in stats.items():
        sq = st["sq"]
        out.append(
            {
                "index": d.index,
                "to": str(phases[p][1]),
                "chain": len(d.robots) > 2,
                "follower": k,
                "speed_pct": d.speed_pct,
                "turn_x": d.turn_x,
                "vary_seed": d.vary_seed,
                "locked_s": st["locked_s"],
                "moved": st["moved"],
                "body_gap_min_cm": round(st["gap_min"], 2),
                "collisions": collisions[p],
                "contacts": contacts[p],
                "warnings": len(st["warn"]),
                "guard_events": len(st["guard"]),
                "wrong_face": st["wrong_face"],
                "last_reason": st["last"],
                "tail_rms_gap_cm": math.sqrt(sum(e * e for e in sq) / len(sq)) if sq else None,
            }
        )
    return out


def report(records: list[dict[str, Any]], phase_s: float) -> bool:
    ok = True
    for to in ("beside", "behind"):
        for chain in (False, True):
            rows = [r for r in records if r["to"] == to and r["chain"] == chain]
            if not rows:
                continue
            wrong = [r for r in rows if r["locked_s"] is not None and r["wrong_face"]]
            locked = [r for r in rows if r["locked_s"] is not None and not r["wrong_face"]]
            times = sorted(r["locked_s"] for r in locked)
            gaps = [r["body_gap_min_cm"] for r in rows]
            tails = [r["tail_rms_gap_cm"] for r in locked if r["tail_rms_gap_cm"] is not None]
            coll = sum(r["collisions"] for r in rows if r["follower"] == 1)
            warned = sum(1 for r in rows if r["warnings"])
            guarded = sum(r["guard_events"] for r in rows)
            row_ok = len(locked) == len(rows) and coll == 0
            ok &= row_ok
            kind = "chain of 3" if chain else "pair"
            print(
                f"{'PASS' if row_ok else 'FAIL'}  to {to:6s} {kind:10s}"
                f" {len(rows)} switches: locked {len(locked)}/{len(rows)}"
                + (
                    f" in median {statistics.median(times):.1f} s, worst {times[-1]:.1f} s"
                    if times
                    else ""
                )
                + f"; on a wrong face {len(wrong)}; collisions {coll};"
                f" least body gap {min(gaps):.1f} cm; warned {warned}; guard events {guarded};"
                + (
                    f" RMS gap, last {TAIL_S:g} s: median {statistics.median(tails):.2f},"
                    f" worst {max(tails):.2f} cm"
                    if tails
                    else ""
                )
            )
            bad = [r for r in rows if r["locked_s"] is None or r["warnings"] or r["wrong_face"]]
            bad += sorted(rows, key=lambda r: r["body_gap_min_cm"])[:1]
            for r in bad[:3]:
                when = "never" if r["locked_s"] is None else f"{r['locked_s']:.1f} s"
                when += " (on a wrong face)" if r["wrong_face"] else ""
                print(
                    f"        draw {r['index']} follower {r['follower']}: locked {when},"
                    f" least gap {r['body_gap_min_cm']:.1f} cm, warnings {r['warnings']},"
                    f" Y {r['speed_pct']} X {r['turn_x']}"
                    f"  python benchmarks/switch.py --rerun {r['index']}"
                )
                if r["locked_s"] is None:
                    print(f"          last: {r['last_reason'][:110]}")
    print(
        f"each switch is given {phase_s:g} s; targets: every follower locks on (following on"
        " an estimate, both rays on the formation's face by truth at the lock), 0 collisions"
        " (the least body gap, sampled at every physics step until 3 s after the lock, the"
        " warnings to the operator and the guard's events are shown, not judged)"
    )
    return ok


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--phase-s", type=float, default=70.0, help="time each switch is given")
    parser.add_argument("--latency-ms", type=float, default=0.0, help="radio latency each way")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--chains",
        action="store_true",
        help="chains of three (they do not move: each follower holds and tells)",
    )
    parser.add_argument("--rerun", type=int, metavar="INDEX")
    args = parser.parse_args(argv)
    if args.draws < 1 or args.phase_s < 20 or args.latency_ms < 0:
        parser.error(
            f"--draws {args.draws} / --phase-s {args.phase_s:g} / --latency-ms"
            f" {args.latency_ms:g}: give at least 1 draw, 20 s a phase, latency ≥ 0"
        )
    if args.rerun is not None:
        task = (args.seed, args.rerun, args.phase_s, args.latency_ms, args.chains, True)
        records = run_draw(task)
        for r in records:
            print(r)
        return 0
    tasks = [
        (args.seed, i, args.phase_s, args.latency_ms, args.chains, False) for i in range(args.draws)
    ]
    with multiprocessing.Pool(args.jobs) as pool:
        records = [r for rs in pool.imap(run_draw, tasks) for r in rs]
    what = "chains of three" if args.chains else "pairs"
    print(
        f"switch.py: {args.draws} draws (seed {args.seed}), {what}, varied plants,"
        f" latency {args.latency_ms:g} ms"
    )
    return 0 if report(records, args.phase_s) else 1


if __name__ == "__main__":
    sys.exit(main())

"""A chain of N simulated robots in formation on the standard courses (issue 12's target).

Robot k follows robot k − 1, behind or beside, on the six standard courses of
``benchmarks/formation.py``, nominal plants, several seeds, on the virtual
clock (the real loop, the real controllers, guard and governor). Prints, per
course and formation, the worst follower's true RMS gap error, the loss
events and collisions over the chain, and the leader's path as a share of the
two-robot run's (a chain that holds its leader still "wins" nothing).

Target: every follower's RMS gap error ≤ 3 cm, 0 collisions, on every course.

Usage: python benchmarks/chain.py [--robots 10] [--seeds 5] [--formation behind|beside|both]
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from pathlib import Path

from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import load_script

sys.path.insert(0, str(Path(__file__).resolve().parent))

from formation import COURSES, COURSES_DIR  # the standard courses: one list

TARGET_RMS_CM = 3.0


def run(args: tuple[str, str, int, int]) -> dict:
    course, formation, seed, robots = args
    script = load_script(COURSES_DIR / f"{course}.csv")
    summary = run_simulated(
        RunOptions(
            script=script,
            robots=tuple(f"r{k}" for k in range(robots)),
            formation=FormationMode(formation),
            seed=seed,
        )
    )
    truths = [f.get("truth") or {} for f in summary["followers"].values()]
    rms = [(t.get("gap_error_cm") or {}).get("rms") for t in truths]
    worst = max(rms, key=lambda v: float("inf") if v is None else v)
    return {
        "course": course,
        "formation": formation,
        "seed": seed,
        "robots": robots,
        "worst_rms_cm": worst,
        "worst_follower": 1 + rms.index(worst),
        "losses": sum(t.get("loss_events") or 0 for t in truths),
        "collisions": summary["collisions"],
        "path_m": summary["leader_path_m"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--formation", choices=["behind", "beside", "both"], default="both")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    formations = ("behind", "beside") if args.formation == "both" else (args.formation,)
    jobs = [
        (course, formation, seed, robots)
        for formation in formations
        for course in COURSES
        for seed in range(args.seeds)
        for robots in (args.robots, 2)
    ]
    with multiprocessing.Pool(args.jobs) as pool:
        results = pool.map(run, jobs)
    print(
        f"chain of {args.robots} on the standard courses, nominal plants, seeds 0–{args.seeds - 1}"
        f" ({Path(__file__).name}); path: the chain leader's, against the two-robot run's"
    )
    ok = True
    for formation in formations:
        for course in COURSES:
            rows = [
                r for r in results
                if r["course"] == course and r["formation"] == formation
                and r["robots"] == args.robots
            ]  # fmt: skip
            pair = [
                r for r in results
                if r["course"] == course and r["formation"] == formation and r["robots"] == 2
            ]  # fmt: skip
            worst = max(rows, key=lambda r: r["worst_rms_cm"] or float("inf"))
            share = min(r["path_m"] for r in rows) / max(min(r["path_m"] for r in pair), 1e-9)
            good = all(
                r["worst_rms_cm"] is not None and r["worst_rms_cm"] <= TARGET_RMS_CM
                and r["collisions"] == 0
                for r in rows
            )  # fmt: skip
            ok &= good
            print(
                f"{'PASS' if good else 'FAIL'}  {formation:6s} {course:12s}"
                f" worst follower RMS gap {worst['worst_rms_cm']:.2f} cm"
                f" (follower {worst['worst_follower']}, seed {worst['seed']});"
                f" loss events {sum(r['losses'] for r in rows)};"
                f" collisions {sum(r['collisions'] for r in rows)};"
                f" leader path {share:.0%} of the pair's (worst seed)"
            )
    print(f"target: every follower's RMS gap ≤ {TARGET_RMS_CM:g} cm and 0 collisions, every run")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

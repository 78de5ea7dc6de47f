"""The standard courses on fresh varied plants: a check on the robustness sweep's tails.

The robustness sweep draws a plant per run; this runs every standard course of
``benchmarks/formation.py`` on each of ``--plants`` varied plant pairs
(``--vary`` FIRST … FIRST + N − 1, simulator seed = its index), nominal starts,
rangers as measured (uncalibrated) or ``--calibrated`` first. A plant whose
tail the sweep never drew shows here on every course at once (plant 1006: its
follower's side pair reads 4.4 cm apart at 17 cm).

Prints, per formation: the runs over the 3 cm target, the RMS gap's p50, p90
and worst, loss events, collisions, and the worst runs with their rerun line.
Ground truth from the simulator on the virtual clock; the default controller
with the guard on (the shipped configuration).

Run: ``python benchmarks/plants.py [--plants 20] [--first 1000]
[--formation behind|beside|both] [--calibrated] [--jobs 2]``
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from emir_console.calibrate import simulated_calibration
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import LeaderMapping, load_script

sys.path.insert(0, str(Path(__file__).resolve().parent))

from formation import COURSES, COURSES_DIR  # the standard courses: one list

ROBOTS = ("red", "blue")
TARGET_RMS_CM = 3.0


def run(task: tuple[str, str, int, bool]) -> dict[str, Any]:
    course, formation, vary, calibrated = task
    seed = vary  # one simulator seed per plant pair, whatever the course
    calibration = (
        simulated_calibration(ROBOTS, FormationMode(formation), seed=seed, vary_seed=vary)
        if calibrated
        else {}
    )
    summary = run_simulated(
        RunOptions(
            script=load_script(COURSES_DIR / f"{course}.csv"),
            robots=ROBOTS,
            formation=FormationMode(formation),
            mapping=LeaderMapping(),
            seed=seed,
            world={"vary_seed": vary},
            calibration=calibration,
        )
    )
    truth = summary["followers"][ROBOTS[1]].get("truth") or {}
    rerun = (
        f"emir-console run --headless --script benchmarks/courses/{course}.csv"
        f" --formation {formation} --seed {seed} --vary {vary}"
        + (" --calibrate" if calibrated else "")
    )
    return {
        "course": course,
        "formation": formation,
        "vary": vary,
        "gap_rms_cm": (truth.get("gap_error_cm") or {}).get("rms"),
        "losses": truth.get("loss_events", 0),
        "collisions": summary["collisions"],
        "rerun": rerun,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", type=int, default=20)
    parser.add_argument("--first", type=int, default=1000, help="the first --vary seed")
    parser.add_argument("--formation", choices=["behind", "beside", "both"], default="both")
    parser.add_argument("--calibrated", action="store_true", help="calibrate the rangers first")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.plants < 1:
        parser.error(f"--plants must be at least 1, got {args.plants}")
    formations = ("behind", "beside") if args.formation == "both" else (args.formation,)
    plants = range(args.first, args.first + args.plants)
    tasks = [(c, f, v, args.calibrated) for f in formations for c in COURSES for v in plants]
    with multiprocessing.Pool(args.jobs) as pool:
        results = pool.map(run, tasks)
    rangers = "calibrated first" if args.calibrated else "as measured"
    print(
        f"standard courses × plants --vary {plants.start}–{plants.stop - 1}, rangers {rangers},"
        f" nominal starts, default controller, guard on ({Path(__file__).name})"
    )
    ok = True
    for formation in formations:
        rows = [r for r in results if r["formation"] == formation]
        gaps = [float("inf") if r["gap_rms_cm"] is None else r["gap_rms_cm"] for r in rows]
        over = sum(g > TARGET_RMS_CM for g in gaps)
        collisions = sum(r["collisions"] for r in rows)
        ok &= over == 0 and collisions == 0
        p90 = statistics.quantiles(gaps, n=10)[-1] if len(gaps) > 1 else gaps[0]
        print(
            f"{'PASS' if over == 0 and collisions == 0 else 'FAIL'}  {formation:6s}"
            f" {len(rows)} runs: over {TARGET_RMS_CM:g} cm {over}; RMS gap p50"
            f" {statistics.median(gaps):.2f}, p90 {p90:.2f}, worst {max(gaps):.2f} cm;"
            f" loss events {sum(r['losses'] for r in rows)}; collisions {collisions}"
        )
        for r in sorted(rows, key=lambda r: -(r["gap_rms_cm"] or float("inf")))[:3]:
            print(f"      {r['gap_rms_cm']:.2f} cm  {r['rerun']}")
    print(f"target: RMS gap ≤ {TARGET_RMS_CM:g} cm and 0 collisions in every run")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""Validation of the measured figures against ground truth, on the simulator.

A student's figures come from the rangers alone (``emir-console run --headless``,
``replay``, the formation panel). This benchmark asks how far those figures are
from what happened: every course in ``benchmarks/courses/`` (the six standard ones
and the hard ones), both formations, on

* **nominal** plants (three simulator seeds),
* **varied** plants (``--vary``, ten seeds), measured as they are, and
* the same varied plants **calibrated** first (``run --calibrate``: the rangers
  measured at the reference gap, the corrections used by the controllers and the
  figures alike).

Per run it compares the measured figure with truth's counterpart:

* RMS gap error (cm): the pair's filtered mean, against the true gap;
* RMS plate angle (°): the pair's ``atan((s2 − s1)/L)``, against the true relative
  heading, both over the samples where both beams are on the leader's plate;
* time in formation (percentage points): gap within ±3 cm with both beams on the
  plate, measured against true;
* the bearing to the plate's centre is not measurable from the rangers: the
  figures say so (the benchmark checks they do) and truth reports it alone.

Targets (issue 11) on nominal plants, in every run: gap within 0.5 cm, plate angle
within 2°, time in formation within 5 points; on varied plants the calibrated
figures must meet the same targets.

Run: ``python benchmarks/measurement.py [--jobs 2] [--out docs/benchmarks.md]
[--no-out] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from robustness import (
    COURSES,
    ROOT,
    course_script,
    course_turn_limit,
    percentile,
    write_section,
)

from emir_console.calibrate import simulated_calibration
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import LeaderMapping

FORMATIONS = ("behind", "beside")
ROBOTS = ("red", "blue")
NOMINAL_SEEDS = (1, 2, 3)
VARY_SEEDS = (11, 33, 58, 207, 5, 71, 123, 314, 901, 2027)
"""Plant-variation seeds; each runs with simulator seed 100 + its index. The figures were
tuned on the first four (sessions 8–12); the other six were added once the heading check
had been tuned, to show what the first four hid."""
GROUPS = ("nominal", "varied, as measured", "varied, calibrated")
TARGET_GAP_CM = 0.5
TARGET_PLATE_DEG = 2.0
TARGET_IN_FORMATION_PP = 5.0
MARK_START = "<!-- measurement:start -->"
MARK_END = "<!-- measurement:end -->"


def tasks(vary_seeds: Sequence[int] = VARY_SEEDS) -> list[tuple[str, str, str, int, int | None]]:
    out: list[tuple[str, str, str, int, int | None]] = []
    for course in COURSES:
        for formation in FORMATIONS:
            for seed in NOMINAL_SEEDS:
                out.append(("nominal", course, formation, seed, None))
            for k, vary in enumerate(vary_seeds):
                out.append(("varied, as measured", course, formation, 100 + k, vary))
                out.append(("varied, calibrated", course, formation, 100 + k, vary))
    return out


def reproduce(group: str, course: str, formation: str, seed: int, vary: int | None) -> str:
    line = (
        f"emir-console run --headless --script benchmarks/courses/{course}.csv"
        f" --formation {formation} --seed {seed} --turn-limit {course_turn_limit(course):g}"
    )
    if vary is not None:
        line += f" --vary {vary}"
    if group == "varied, calibrated":
        line += " --calibrate"
    return line


def run_one(task: tuple[str, str, str, int, int | None]) -> dict[str, Any]:
    group, course, formation, seed, vary = task
    world: dict[str, Any] = {} if vary is None else {"vary_seed": vary}
    calibration = {}
    if group == "varied, calibrated":
        calibration = simulated_calibration(
            ROBOTS, FormationMode(formation), seed=seed, vary_seed=vary
        )
    summary = run_simulated(
        RunOptions(
            script=course_script(course),
            robots=ROBOTS,
            formation=FormationMode(formation),
            mapping=LeaderMapping(turn_limit_pct=course_turn_limit(course)),
            seed=seed,
            world=world,
            calibration=calibration,
        )
    )
    m = summary["followers"][ROBOTS[1]]
    t = m["truth"]

    def diff(measured: float | None, true: float | None) -> float | None:
        return None if measured is None or true is None else measured - true

    return {
        "group": group,
        "course": course,
        "formation": formation,
        "seed": seed,
        "vary": vary,
        "gap_measured_cm": m["gap_error_cm"]["rms"],
        "gap_true_cm": t["axis_gap_error_cm"]["rms"],
        "gap_diff_cm": diff(m["gap_error_cm"]["rms"], t["axis_gap_error_cm"]["rms"]),
        "gap_centre_true_cm": t["gap_error_cm"]["rms"],
        "plate_measured_deg": m["plate_angle_deg"]["rms"],
        "plate_true_deg": t["plate_angle_deg"]["rms"],
        "plate_diff_deg": diff(m["plate_angle_deg"]["rms"], t["plate_angle_deg"]["rms"]),
        "in_formation_measured_pct": m["in_formation_pct"],
        "in_formation_true_pct": t["in_formation_pct"],
        "in_formation_diff_pp": diff(m["in_formation_pct"], t["in_formation_pct"]),
        "bearing_true_deg": t["bearing_error_deg"]["rms"],
        "bearing_said_unmeasurable": m["bearing_error_deg"] is None
        and "not measurable" in m["not_measured"]["bearing_error_deg"],
        "valid_pct": m["valid_pct"],
        "rejected": m["rejected"],
        "loss_measured": m["loss_events"],
        "loss_true": t["loss_events"],
        "collisions": summary["collisions"],
        "reproduce": reproduce(group, course, formation, seed, vary),
    }


FIGURES = (
    ("gap_diff_cm", "RMS gap, measured − true", "cm", TARGET_GAP_CM),
    ("plate_diff_deg", "RMS plate angle, measured − true", "°", TARGET_PLATE_DEG),
    ("in_formation_diff_pp", "time in formation, measured − true", "pp", TARGET_IN_FORMATION_PP),
)


def _f(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:+.{digits}f}"


def group_rows(records: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| plants | runs | figure | target | runs over | worst (measured − true) |"
        " p50 / p95 of \\|difference\\| | worst run |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for group in GROUPS:
        runs = [r for r in records if r["group"] == group]
        for key, label, unit, target in FIGURES:
            values = [r for r in runs if r[key] is not None]
            missing = len(runs) - len(values)
            over = [r for r in values if abs(r[key]) > target] + [r for r in runs if r[key] is None]
            bad = max(values, key=lambda r: abs(r[key])) if values else None
            mags = [abs(r[key]) for r in values]
            lines.append(
                f"| {group} | {len(runs)} | {label} | ±{target:g} {unit} |"
                f" {len(over)}{f' ({missing} without a figure)' if missing else ''} |"
                f" {_f(bad[key]) if bad else 'n/a'} {unit} |"
                f" {percentile(mags, 50):.2f} / {percentile(mags, 95):.2f} |"
                f" {_where(bad)} |"
            )
    return lines


def _where(r: dict[str, Any] | None) -> str:
    if r is None:
        return ""
    vary = "" if r["vary"] is None else f" vary {r['vary']}"
    return f"{r['course']} {r['formation']} seed {r['seed']}{vary}"


def verdicts(records: Sequence[dict[str, Any]]) -> list[tuple[bool, str]]:
    out = []
    for group in ("nominal", "varied, calibrated"):
        runs = [r for r in records if r["group"] == group]
        for key, label, unit, target in FIGURES:
            over = [r for r in runs if r[key] is None or abs(r[key]) > target]
            worst = max((abs(r[key]) for r in runs if r[key] is not None), default=math.nan)
            out.append(
                (
                    not over,
                    f"{group}: {label} within ±{target:g} {unit} in every run:"
                    f" {len(over)} of {len(runs)} over (worst {worst:.2f} {unit})",
                )
            )
    said = [r for r in records if not r["bearing_said_unmeasurable"]]
    out.append(
        (
            not said,
            f"the bearing is reported as not measurable from the rangers in every run:"
            f" {len(records) - len(said)} of {len(records)}",
        )
    )
    return out


def worst_runs(records: Sequence[dict[str, Any]], n: int = 6) -> list[str]:
    def badness(r: dict[str, Any]) -> float:
        return max(
            (abs(r[k]) / target if r[k] is not None else math.inf) for k, _, _, target in FIGURES
        )

    lines = [
        "| plants | course | formation | gap cm measured / true | plate ° measured / true |"
        " in formation % measured / true | true bearing ° | valid % | rerun |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in sorted(records, key=badness, reverse=True)[:n]:
        lines.append(
            f"| {r['group']} | {r['course']} | {r['formation']} |"
            f" {r['gap_measured_cm']} / {r['gap_true_cm']} |"
            f" {r['plate_measured_deg']} / {r['plate_true_deg']} |"
            f" {r['in_formation_measured_pct']} / {r['in_formation_true_pct']} |"
            f" {r['bearing_true_deg']} | {r['valid_pct']} | `{r['reproduce']}` |"
        )
    return lines


def report(
    records: Sequence[dict[str, Any]], wall_s: float, vary_seeds: Sequence[int] = VARY_SEEDS
) -> tuple[list[str], list[str]]:
    checks = verdicts(records)
    rejected: dict[str, int] = {}
    for r in records:
        for k, v in r["rejected"].items():
            rejected[k] = rejected.get(k, 0) + v
    valid = [r["valid_pct"] for r in records if r["valid_pct"] is not None]
    term = [f"{'PASS' if ok else 'FAIL'}  {text}" for ok, text in checks]
    term.append(
        f"valid samples: p50 {percentile(valid, 50):.1f} %, min {min(valid):.1f} %;"
        f" rejected in all runs: {json.dumps(rejected)}"
    )
    md = [
        MARK_START,
        "## Measured figures against ground truth",
        "",
        f"`python benchmarks/measurement.py` — {len(records)} runs, {wall_s:.0f} s,"
        f" {datetime.date.today().isoformat()}. Every course in `benchmarks/courses/`,"
        f" both formations; nominal plants (seeds {', '.join(map(str, NOMINAL_SEEDS))}),"
        f" varied plants (`--vary` {', '.join(map(str, vary_seeds))}) as measured and"
        " calibrated first (`--calibrate`). Definitions: docs/log-format.md.",
        "",
        *[f"- **{'PASS' if ok else 'FAIL'}** {text}" for ok, text in checks],
        f"- valid samples per run: median {percentile(valid, 50):.1f} %, lowest"
        f" {min(valid):.1f} %; rejected over all runs: "
        + ", ".join(f"{k} {v}" for k, v in rejected.items()),
        "",
        *group_rows(records),
        "",
        "The runs furthest from their targets (each figure's difference over its target):",
        "",
        *worst_runs(records),
        MARK_END,
    ]
    return term, md


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    parser.add_argument("--no-out", action="store_true", help="leave the report alone")
    parser.add_argument("--json", type=Path, help="write every run's record here")
    parser.add_argument(
        "--vary-seeds",
        default=",".join(map(str, VARY_SEEDS)),
        help="plant-variation seeds, comma-separated (default %(default)s; others are"
        " plants the figures were not tuned on)",
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        vary_seeds = tuple(int(v) for v in args.vary_seeds.split(","))
    except ValueError:
        parser.error(f"--vary-seeds {args.vary_seeds!r}: whole numbers, e.g. 11,33,58,207")
    todo = tasks(vary_seeds)
    if args.jobs <= 1:
        records = [run_one(t) for t in todo]
    else:
        with multiprocessing.Pool(args.jobs) as pool:
            records = pool.map(run_one, todo, chunksize=2)
    wall_s = time.perf_counter() - started
    term, md = report(records, wall_s, vary_seeds)
    print("\n".join(term))
    for line in group_rows(records):
        print(line)
    if args.json:
        args.json.write_text(json.dumps(records, indent=1), encoding="utf-8")
    if not args.no_out:
        write_section(args.out, md)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

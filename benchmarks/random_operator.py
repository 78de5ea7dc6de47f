"""Random keyboard operators on varied plants: courses no one tuned the formation on.

The other benchmarks drive fixed courses, and a controller tuned on them can pass
them and fail the next one. Here each draw makes its own course, as a student with
latched keys drives on a first day: every 0.5–3 s the speed steps up or down by
10–30 %, the turn by 20–40, or the leader stops, spins on the spot (X ±20…100 at
Y 0), or backs up (Y −10…−40, turning or not), for 35–60 s, at a turn limit of 10 %
(half the draws), 20 or 30 %. Plant variation, sensor seed and start offset are
drawn as ``robustness.py`` draws them; both formations alternate. The default
controller, guard on, through :func:`emir_console.headless.run_simulated` on the
virtual clock. It prints, per formation, the robustness targets (collisions and
loss events by truth, RMS gap median and worst, the leader's path as a share of
what the course asked), the governor's and guard's activity, and the worst runs.
The path asked is the script's, each speed held to the governor's cap (80 %, the
followers' headroom: a course at Y 100 could not reach 80 % of its raw ask by
design); what the envelope shapes besides (a turn too tight to follow, beside the
outer robot's speed) counts against the path.

Run: ``python benchmarks/random_operator.py [--draws 240] [--seed 0] [--jobs 2]
[--calibrated]``; one draw: ``--rerun INDEX`` (its figures), and ``--write-course FILE``
with it writes the course, for ``emir-console run --headless --script FILE`` (the
command line is printed).
"""

from __future__ import annotations

import argparse
import multiprocessing
import random
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import itertools

import robustness as rb  # draws, plants, start offsets and targets: one definition

from emir_console.calibrate import simulated_calibration
from emir_console.controllers.governor import GovernorConfig
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import JoystickReading, LeaderMapping, ScriptRow
from emir_console.sim.world import World, WorldConfig

TURN_LIMITS_PCT = (10.0, 10.0, 20.0, 30.0)
"""Drawn uniformly: the thesis's 10 % half the time, wider for the other half."""


def make_course(rng: random.Random) -> tuple[ScriptRow, ...]:
    """A latched-key timeline (``t,x,y``), ending stopped."""
    rows = [ScriptRow(0.0, 0, 0)]
    t, x, y = 1.0, 0, 0
    length_s = rng.uniform(35.0, 60.0)
    while t < length_s:
        kind = rng.random()
        if kind < 0.15:
            x, y = 0, 0  # Space
        elif kind < 0.25:
            x, y = rng.choice((-1, 1)) * rng.choice((20, 40, 60, 100)), 0  # spin on the spot
        elif kind < 0.40:
            x, y = rng.choice((0, 0, -20, 20, -40, 40)), -rng.choice((10, 20, 30, 40))  # back up
        else:
            y = min(100, max(10, (y if y > 0 else 20) + rng.choice((-20, -10, 10, 20, 30))))
            x = min(100, max(-100, x + rng.choice((-40, -20, 0, 0, 20, 40))))
        rows.append(ScriptRow(round(t, 1), x, y))
        t += rng.uniform(0.5, 3.0)
    rows.append(ScriptRow(round(t, 1), 0, 0))
    rows.append(ScriptRow(round(t + 2.0, 1), 0, 0))  # the script's end: two seconds stopped
    return tuple(rows)


def make_draw(sweep_seed: int, index: int) -> tuple[rb.Draw, tuple[ScriptRow, ...]]:
    """Draw ``index`` of the sweep ``sweep_seed``: its course and its world."""
    rng = random.Random(f"emir-operator:{sweep_seed}:{index}")
    course = make_course(rng)
    draw = rb.Draw(
        index=index,
        course="operator",
        formation=("behind", "beside")[index % 2],
        seed=rng.randrange(1_000_000),
        vary_seed=rng.randrange(1_000_000),
        start_gap_error_cm=round(rng.uniform(-rb.START_GAP_CM, rb.START_GAP_CM), 1),
        start_lateral_error_cm=round(rng.uniform(-rb.START_LATERAL_CM, rb.START_LATERAL_CM), 1),
        start_heading_error_deg=round(rng.uniform(-rb.START_HEADING_DEG, rb.START_HEADING_DEG), 1),
        turn_limit_pct=rng.choice(TURN_LIMITS_PCT),
    )
    return draw, course


def course_csv(course: Sequence[ScriptRow], draw: rb.Draw) -> str:
    """The course as a script file ``emir-console run --script`` reads."""
    lines = [
        f"# benchmarks/random_operator.py draw {draw.index}: a random latched-key operator;"
        f" --turn-limit {draw.turn_limit_pct:g}",
        "t,x,y",
    ]
    lines += [f"{row.t_s:g},{row.x},{row.y}" for row in course]
    return "\n".join(lines) + "\n"


def asked_path_m(
    course: Sequence[ScriptRow], mapping: LeaderMapping, full_speed_mps: float
) -> float:
    """Σ |v|·duration·full speed, each |v| held to the governor's speed cap."""
    cap_pct = GovernorConfig().leader_speed_max_pct
    total = 0.0
    for row, after in itertools.pairwise(course):
        v_pct, _ = mapping.command(JoystickReading(row.x, row.y, "script"))
        total += min(abs(v_pct), cap_pct) / 100 * (after.t_s - row.t_s) * full_speed_mps
    return total


def run_draw(task: tuple[int, int, str]) -> dict[str, Any]:
    sweep_seed, index, mode = task
    draw, course = make_draw(sweep_seed, index)
    mapping = LeaderMapping(turn_limit_pct=draw.turn_limit_pct)
    formation = FormationMode(draw.formation)
    world = dict(rb.world_options(draw, mode))
    calibration = (
        simulated_calibration(rb.ROBOTS, formation, seed=draw.seed, vary_seed=draw.vary_seed)
        if mode == "calibrated"
        else {}
    )
    summary = run_simulated(
        RunOptions(
            script=course,
            robots=rb.ROBOTS,
            formation=formation,
            mapping=mapping,
            seed=draw.seed,
            world=world,
            calibration=calibration,
        )
    )
    truth = summary["followers"][rb.ROBOTS[1]].get("truth") or {}
    # What the script asks of this leader's own top speed (varied), as robustness.py.
    sim = World(WorldConfig(robots=rb.ROBOTS, formation=draw.formation, seed=draw.seed, **world))
    asked = asked_path_m(course, mapping, sim.params(rb.ROBOTS[0]).full_speed_mps)
    return {
        "index": index,
        "formation": draw.formation,
        "turn_limit_pct": draw.turn_limit_pct,
        "length_s": course[-1].t_s,
        "collisions": summary["collisions"],
        "loss_events_truth": truth.get("loss_events", 0),
        "gap_rms_cm": (truth.get("gap_error_cm") or {}).get("rms"),
        "path_share": summary["leader_path_m"] / asked if asked > 0 else None,
        "guard_steps": rb._total(summary.get("guard_steps")),
        "governor_steps": rb._total(summary.get("governor_steps")),
    }


def report(runs: list[dict[str, Any]], sweep_seed: int, mode: str) -> bool:
    """Print the targets per formation; True if every run meets the per-run ones."""
    ok = True
    for formation in ("behind", "beside"):
        rows = [r for r in runs if r["formation"] == formation]
        t = rb.PerRunTargets.of(rows)
        short = t.short
        collided = sum(1 for r in rows if r["collisions"])
        ok &= t.ok
        print(
            f"{'PASS' if t.ok else 'FAIL'}  {formation:6s} {len(rows)} runs: collisions"
            f" {t.collisions} (in {collided} runs); loss events {t.losses}; RMS gap median"
            f" {statistics.median(t.gaps_cm):.2f}, worst {max(t.gaps_cm):.2f} cm, over"
            f" {rb.TARGET_GAP_MAX_CM:g} cm {len(t.over)}; path lowest {min(t.paths):.0%},"
            f" short of {rb.TARGET_PATH_SHARE:.0%} {len(short)}; guard active in"
            f" {sum(1 for r in rows if r['guard_steps'])} runs, governor in"
            f" {sum(1 for r in rows if r['governor_steps'])}"
        )
        flagged = rb.worst(rows, 3) + [r for r in short[:3] if r not in rb.worst(rows, 3)]
        for r in flagged:
            rerun = f"python benchmarks/random_operator.py --seed {sweep_seed} --rerun {r['index']}"
            rerun += " --calibrated" if mode == "calibrated" else ""
            print(
                f"        draw {r['index']}: {r['collisions']} collisions,"
                f" {r['loss_events_truth']} loss events, RMS gap {rb._cm(rb._badness(r)[2])} cm,"
                f" path {rb._pct(r['path_share'])}, turn limit {r['turn_limit_pct']:g} %,"
                f" {r['length_s']:g} s  {rerun}"
            )
    print(
        f"targets (robustness.py's, per run): 0 collisions, 0 loss events (by truth), RMS gap"
        f" ≤ {rb.TARGET_GAP_MAX_CM:g} cm, path ≥ {rb.TARGET_PATH_SHARE:.0%}; the median"
        f" ≤ {rb.TARGET_GAP_MEDIAN_CM:g} cm is shown, not judged (its courses are not these)"
    )
    return ok


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=240, help="runs, both formations (240)")
    parser.add_argument("--seed", type=int, default=0, help="sweep seed (0)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    parser.add_argument("--calibrated", action="store_true", help="rangers calibrated first")
    parser.add_argument("--rerun", type=int, metavar="INDEX", help="one draw; print its figures")
    parser.add_argument(
        "--write-course", type=Path, metavar="FILE", help="with --rerun: write its course"
    )
    args = parser.parse_args(argv)
    mode = "calibrated" if args.calibrated else "world"
    if args.draws < 2:
        raise SystemExit(f"--draws {args.draws}: give at least 2 (one per formation)")
    if args.rerun is not None:
        draw, course = make_draw(args.seed, args.rerun)
        print(run_draw((args.seed, args.rerun, mode)))
        if args.write_course is not None:
            args.write_course.write_text(course_csv(course, draw), encoding="utf-8")
            offset = ",".join(
                f"{v:g}"
                for v in (
                    draw.start_gap_error_cm,
                    draw.start_lateral_error_cm,
                    draw.start_heading_error_deg,
                )
            )
            print(
                f"emir-console run --headless --script {args.write_course}"
                f" --formation {draw.formation} --seed {draw.seed} --vary {draw.vary_seed}"
                f" --turn-limit {draw.turn_limit_pct:g} --start-offset={offset}"
                + (" --calibrate" if args.calibrated else "")
            )
        return 0
    tasks = [(args.seed, i, mode) for i in range(args.draws)]
    with multiprocessing.Pool(args.jobs) as pool:
        runs = pool.map(run_draw, tasks, chunksize=2)
    print(
        f"random_operator.py: {args.draws} random latched-key courses (seed {args.seed}),"
        f" {'calibrated' if args.calibrated else 'varied'} plants, default controller, guard on"
    )
    return 0 if report(runs, args.seed, mode) else 1


if __name__ == "__main__":
    raise SystemExit(main())

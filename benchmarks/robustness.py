"""Monte Carlo robustness benchmark: varied plants × courses × formations × start offsets.

Each *draw* picks a course (``benchmarks/courses/*.csv``, round-robin with the
formation so every course × formation cell gets the same number of draws), a
simulator seed, a plant-variation seed (``WorldConfig.vary_seed``) and a start offset
(gap and lateral within ±5 cm, heading within ±15°). Every draw runs four
times on the same world: the default and the thesis controller, each with the
raw-reading guard on (the shipped configuration) and off. A draw depends only
on ``--seed`` and its index, so ``--quick`` runs the first draws of the full
sweep and ``--rerun INDEX`` repeats one run exactly.

The figures are ground truth from the simulator, through
:func:`emir_console.headless.run_simulated` on the virtual clock. The targets
(PASS/FAIL) apply to the default controller with the guard on, in every run.

Run: ``python benchmarks/robustness.py [--quick] [--runs 648] [--seed 0] [--jobs 2]
[--out docs/benchmarks.md] [--json FILE] [--nominal-plants]``; one run:
``python benchmarks/robustness.py --rerun INDEX [--seed 0] [--controller thesis] [--no-guard]``
(``--rerun`` prints that run's record as JSON; ``--no-out`` leaves the report alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import itertools
import json
import math
import multiprocessing
import random
import re
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from emir_console.calibrate import simulated_calibration
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import JoystickReading, LeaderMapping, ScriptRow, load_script
from emir_console.sim.variation import describe_variation
from emir_console.sim.world import World, WorldConfig

ROOT = Path(__file__).resolve().parent.parent
COURSES_DIR = Path(__file__).resolve().parent / "courses"
COURSES = (
    "straight",
    "stop_and_go",
    "gentle_curve",
    "s_curve",
    "sharp_turn",
    "reverse",
    "circle",
    "key_steps",
    "sharp_turns_30",
)
FORMATIONS = ("behind", "beside")
CELLS = tuple((c, f) for c in COURSES for f in FORMATIONS)
ROBOTS = ("red", "blue")
VARIANTS = (("default", True), ("default", False), ("thesis", True), ("thesis", False))
"""(controller, guard) run on every draw; the first is the one the targets apply to."""

START_GAP_CM = 5.0
START_LATERAL_CM = 5.0
START_HEADING_DEG = 15.0
"""Start offsets are drawn uniformly within ± these."""
DEFAULT_RUNS = 36 * len(CELLS)
"""648 draws. The controller was tuned, session by session, on the first 216 (12 per
cell): on them no run was over 3 cm, on the 432 after them 14 were. A yardstick the
tuning has not seen is the one to report."""
QUICK_RUNS = len(CELLS)

TARGET_GAP_MAX_CM = 3.0
TARGET_GAP_MEDIAN_CM = 1.0
TARGET_PATH_SHARE = 0.80
MARK_START = "<!-- robustness:start -->"
MARK_END = "<!-- robustness:end -->"


# ------------------------------------------------------------------ draws


def course_turn_limit(course: str) -> float:
    """The turn limit a course asks for in its comment (``--turn-limit N``), else the default."""
    text = (COURSES_DIR / f"{course}.csv").read_text(encoding="utf-8")
    for line in text.splitlines():
        if line.startswith("#") and (m := re.search(r"--turn-limit (\d+(?:\.\d+)?)", line)):
            return float(m.group(1))
    return LeaderMapping().turn_limit_pct


@functools.cache
def course_script(course: str) -> tuple[ScriptRow, ...]:
    return tuple(load_script(COURSES_DIR / f"{course}.csv"))


@dataclass(frozen=True)
class Draw:
    """One point of the sweep: everything that sets up a run except the controller."""

    index: int
    course: str
    formation: str
    seed: int
    """Simulator seed (sensor noise, gain errors)."""
    vary_seed: int
    """Plant-variation seed (``WorldConfig.vary_seed``; not applied with --nominal-plants)."""
    start_gap_error_cm: float
    start_lateral_error_cm: float
    start_heading_error_deg: float
    turn_limit_pct: float


def make_draw(sweep_seed: int, index: int) -> Draw:
    """Draw ``index`` of the sweep ``sweep_seed``: independent of how many draws run."""
    rng = random.Random(f"emir-robustness:{sweep_seed}:{index}")
    course, formation = CELLS[index % len(CELLS)]
    return Draw(
        index=index,
        course=course,
        formation=formation,
        seed=rng.randrange(1_000_000),
        vary_seed=rng.randrange(1_000_000),
        start_gap_error_cm=round(rng.uniform(-START_GAP_CM, START_GAP_CM), 1),
        start_lateral_error_cm=round(rng.uniform(-START_LATERAL_CM, START_LATERAL_CM), 1),
        start_heading_error_deg=round(rng.uniform(-START_HEADING_DEG, START_HEADING_DEG), 1),
        turn_limit_pct=course_turn_limit(course),
    )


def world_options(draw: Draw, mode: str, radio_latency_s: float = 0.0) -> dict[str, Any]:
    """The WorldConfig options of a draw (``radio_latency_s``: each way; benchmarks/latency.py)."""
    world: dict[str, Any] = {
        "start_gap_error_cm": draw.start_gap_error_cm,
        "start_lateral_error_cm": draw.start_lateral_error_cm,
        "start_heading_error_deg": draw.start_heading_error_deg,
    }
    if mode in ("world", "calibrated"):
        world["vary_seed"] = draw.vary_seed
    if radio_latency_s > 0:
        world["radio_latency_s"] = radio_latency_s
    return world


def asked_path_m(
    script: Sequence[ScriptRow], mapping: LeaderMapping, full_speed_mps: float
) -> float:
    """Σ |v|·duration·full speed over the script: the leader's path if nothing slowed it."""
    total = 0.0
    for row, after in itertools.pairwise(script):
        v_pct, _ = mapping.command(JoystickReading(row.x, row.y, "script"))
        total += abs(v_pct) / 100 * (after.t_s - row.t_s) * full_speed_mps
    return total


# ------------------------------------------------------------------- runs


def reproduce(
    draw: Draw,
    controller: str,
    guard: bool,
    mode: str,
    sweep_seed: int,
    radio_latency_s: float = 0.0,
) -> str:
    """An ``emir-console run --headless`` line for one run, and the exact rerun here."""
    offset = (draw.start_gap_error_cm, draw.start_lateral_error_cm, draw.start_heading_error_deg)
    parts = [
        "emir-console run --headless",
        f"--script benchmarks/courses/{draw.course}.csv",
        f"--formation {draw.formation} --controller {controller}",
        f"--seed {draw.seed} --turn-limit {draw.turn_limit_pct:g}",
        # "=" so that a negative gap parses as a value
        "--start-offset=" + ",".join(f"{x:g}" for x in offset),
    ]
    if mode in ("world", "calibrated"):
        parts.append(f"--vary {draw.vary_seed}")
    if mode == "calibrated":
        parts.append("--calibrate")
    if not guard:
        parts.append("--no-guard")
    if radio_latency_s > 0:
        parts.append(f"--radio-latency {radio_latency_s * 1000:g}")
    rerun = f"python benchmarks/robustness.py --seed {sweep_seed} --rerun {draw.index}"
    rerun += f" --controller {controller}" + ("" if guard else " --no-guard")
    if mode == "nominal":
        rerun += " --nominal-plants"
    if mode == "calibrated":
        rerun += " --calibrated"
    if radio_latency_s > 0:
        rerun = (
            f"python benchmarks/latency.py --seed {sweep_seed} --rerun {draw.index}"
            f" --latency-ms {radio_latency_s * 1000:g}"
            + (" --calibrated" if mode == "calibrated" else "")
        )
    return f"{' '.join(parts)}\n{rerun}"


def _total(counts: Any) -> int:
    if not isinstance(counts, dict):
        return 0
    return int(sum(v for v in counts.values() if isinstance(v, int | float)))


def run_one(
    task: tuple[Draw, str, bool, str, int] | tuple[Draw, str, bool, str, int, float],
) -> dict[str, Any]:
    """One simulated run of a draw; returns a flat record of its figures (a sixth item in
    ``task``: the radio's latency each way, s)."""
    draw, controller, guard, mode, sweep_seed = task[:5]
    radio_latency_s = float(task[5]) if len(task) > 5 else 0.0  # type: ignore[misc]
    script = course_script(draw.course)
    mapping = LeaderMapping(turn_limit_pct=draw.turn_limit_pct)
    world = world_options(draw, mode, radio_latency_s)
    started = time.perf_counter()
    calibration = (
        simulated_calibration(
            ROBOTS, FormationMode(draw.formation), seed=draw.seed, vary_seed=draw.vary_seed
        )
        if mode == "calibrated"
        else {}
    )
    options = RunOptions(
        script=script,
        robots=ROBOTS,
        formation=FormationMode(draw.formation),
        controller=controller,
        mapping=mapping,
        seed=draw.seed,
        world=dict(world),
        guard=guard,
        calibration=calibration,
    )
    summary = run_simulated(options)
    wall_s = time.perf_counter() - started
    sim = World(WorldConfig(robots=ROBOTS, formation=draw.formation, seed=draw.seed, **world))
    plant = sim.params(ROBOTS[0])
    plants = (
        {name: describe_variation(sim.params(name)) for name in ROBOTS}
        if mode in ("world", "calibrated")
        else None
    )
    asked = asked_path_m(script, mapping, plant.full_speed_mps)
    follower = summary["followers"][ROBOTS[1]]
    truth = follower.get("truth") or {}
    gap = truth.get("gap_error_cm") or {}
    bearing = truth.get("bearing_error_deg") or {}
    return {
        **dataclasses.asdict(draw),
        "vary_applied": mode in ("world", "calibrated"),
        "calibrated": mode == "calibrated",
        "controller": controller,
        "guard": guard,
        "collisions": summary["collisions"],
        "loss_events_truth": truth.get("loss_events", 0),
        "loss_events_measured": follower["loss_events"],
        "gap_rms_cm": gap.get("rms"),
        "gap_max_cm": gap.get("max"),
        "bearing_rms_deg": bearing.get("rms"),
        "bearing_max_deg": bearing.get("max"),
        "in_formation_pct": truth.get("in_formation_pct"),
        "leader_path_m": summary["leader_path_m"],
        "asked_path_m": round(asked, 3),
        "path_share": round(summary["leader_path_m"] / asked, 4) if asked > 0 else None,
        "leader_full_speed_mps": plant.full_speed_mps,
        "plants": plants,
        "guard_steps": _total(summary.get("guard_steps")),
        "governor_steps": _total(summary.get("governor_steps")),
        "guard_steps_by_robot": summary.get("guard_steps"),
        "governor_steps_by_robot": summary.get("governor_steps"),
        "broken": summary.get("broken"),
        "wall_s": round(wall_s, 3),
        "radio_latency_ms": round(radio_latency_s * 1000, 3),
        "reproduce": reproduce(draw, controller, guard, mode, sweep_seed, radio_latency_s),
    }


def run_sweep(
    draws: Sequence[Draw], mode: str, sweep_seed: int, jobs: int, log=print
) -> list[dict[str, Any]]:
    """Every draw × every variant, on ``jobs`` worker processes."""
    tasks = [(d, c, g, mode, sweep_seed) for d in draws for c, g in VARIANTS]
    records: list[dict[str, Any]] = []
    started = time.perf_counter()
    step = max(1, len(tasks) // 10)

    def note(done: int) -> None:
        if done % step == 0 or done == len(tasks):
            log(f"[{time.perf_counter() - started:6.1f} s] {done}/{len(tasks)} runs")

    if jobs <= 1:
        for task in tasks:
            records.append(run_one(task))
            note(len(records))
    else:
        with multiprocessing.Pool(jobs) as pool:
            for record in pool.imap_unordered(run_one, tasks, chunksize=2):
                records.append(record)
                note(len(records))
    order = {v: i for i, v in enumerate(VARIANTS)}
    records.sort(key=lambda r: (r["index"], order[(r["controller"], r["guard"])]))
    return records


# ---------------------------------------------------------------- figures


def percentile(values: Sequence[float], q: float) -> float:
    """Linear-interpolated percentile (q in 0…100); NaN for no values."""
    xs = sorted(values)
    if not xs:
        return math.nan
    pos = (len(xs) - 1) * q / 100
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def variant_name(controller: str, guard: bool) -> str:
    return f"{controller}, guard {'on' if guard else 'off'}"


def select(records: Iterable[dict[str, Any]], controller: str, guard: bool) -> list[dict]:
    return [r for r in records if r["controller"] == controller and r["guard"] == guard]


def _vals(runs: Sequence[dict[str, Any]], key: str) -> list[float]:
    return [r[key] for r in runs if r[key] is not None]


def stats(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One controller variant's figures over its runs."""
    gap, bearing, share = (_vals(runs, k) for k in ("gap_rms_cm", "bearing_rms_deg", "path_share"))

    def count(key: str) -> tuple[int, int]:
        return sum(r[key] for r in runs), sum(1 for r in runs if r[key])

    return {
        "runs": len(runs),
        "no_truth": sum(1 for r in runs if r["gap_rms_cm"] is None),
        "broken": sum(1 for r in runs if r["broken"]),
        "collisions": count("collisions"),
        "loss_truth": count("loss_events_truth"),
        "loss_measured": count("loss_events_measured"),
        "guard": count("guard_steps"),
        "governor": count("governor_steps"),
        "gap": tuple(percentile(gap, q) for q in (50, 95, 100)),
        "bearing": tuple(percentile(bearing, q) for q in (50, 95, 100)),
        "share": (percentile(share, 5), min(share, default=math.nan)),
    }


def targets(runs: Sequence[dict[str, Any]]) -> list[tuple[bool, str]]:
    """(passed, the figure quoted) for each target, over the shipped variant's runs."""
    s = stats(runs)
    n = s["runs"]
    over = [r for r in runs if r["gap_rms_cm"] is None or r["gap_rms_cm"] > TARGET_GAP_MAX_CM]
    short = [r for r in runs if r["path_share"] is None or r["path_share"] < TARGET_PATH_SHARE]
    col, col_runs = s["collisions"]
    loss, loss_runs = s["loss_truth"]
    meas, meas_runs = s["loss_measured"]
    return [
        (col == 0, f"collisions = 0: {col} collisions in {col_runs} of {n} runs"),
        (
            loss == 0,
            f"loss events = 0: {loss} (truth) in {loss_runs} of {n} runs;"
            f" measured {meas} in {meas_runs} runs",
        ),
        (
            not over,
            f"RMS gap ≤ {TARGET_GAP_MAX_CM:g} cm in every run: {len(over)} of {n} runs over"
            f" (max {_cm(s['gap'][2])} cm"
            + (f", {s['no_truth']} without truth samples" if s["no_truth"] else "")
            + ")",
        ),
        (
            s["gap"][0] <= TARGET_GAP_MEDIAN_CM,
            f"median RMS gap ≤ {TARGET_GAP_MEDIAN_CM:g} cm: {_cm(s['gap'][0])} cm",
        ),
        (
            not short,
            f"leader path ≥ {100 * TARGET_PATH_SHARE:.0f} % of asked in every run:"
            f" {len(short)} of {n} runs short (min {_pct(s['share'][1])})",
        ),
    ]


def _cm(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.2f}"


def _deg(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{100 * x:.0f} %"


def _badness(r: dict[str, Any]) -> tuple[float, float, float]:
    gap = math.inf if r["gap_rms_cm"] is None else r["gap_rms_cm"]
    return (r["collisions"], r["loss_events_truth"], gap)


@dataclass(frozen=True)
class PerRunTargets:
    """The per-run targets over a set of run records (``run_one``'s keys): the other
    sweeps that reuse this one's draws (latency.py, random_operator.py) judge them so."""

    gaps_cm: list[float]
    """Each run's RMS gap error (inf: no truth)."""
    paths: list[float]
    """Each run's leader path share (0: none)."""
    over: list[dict[str, Any]]
    short: list[dict[str, Any]]
    collisions: int
    losses: int
    """Loss events by truth."""

    @classmethod
    def of(cls, runs: Sequence[dict[str, Any]]) -> PerRunTargets:
        gaps = [math.inf if r["gap_rms_cm"] is None else r["gap_rms_cm"] for r in runs]
        paths = [0.0 if r["path_share"] is None else r["path_share"] for r in runs]
        return cls(
            gaps,
            paths,
            [r for r, g in zip(runs, gaps, strict=True) if g > TARGET_GAP_MAX_CM],
            [r for r, p in zip(runs, paths, strict=True) if p < TARGET_PATH_SHARE],
            sum(r["collisions"] for r in runs),
            sum(r["loss_events_truth"] for r in runs),
        )

    @property
    def ok(self) -> bool:
        return not self.over and not self.short and self.collisions == 0 and self.losses == 0


def worst(runs: Sequence[dict[str, Any]], n: int = 10) -> list[dict[str, Any]]:
    """By collisions, then (truth) loss events, then RMS gap error."""
    return sorted(runs, key=_badness, reverse=True)[:n]


# ----------------------------------------------------------------- report


def variant_table(records: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| variant | runs | collisions (total / runs) | loss events truth (total / runs) |"
        " loss events measured (total / runs) | guard steps (total / runs) |"
        " governor steps (total / runs) | RMS gap cm p50 / p95 / max |"
        " RMS bearing ° p50 / p95 / max | leader path p5 / min |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for controller, guard in VARIANTS:
        runs = select(records, controller, guard)
        if not runs:
            continue
        s = stats(runs)
        g, b = s["gap"], s["bearing"]
        lines.append(
            f"| {variant_name(controller, guard)} | {s['runs']} |"
            f" {s['collisions'][0]} / {s['collisions'][1]} |"
            f" {s['loss_truth'][0]} / {s['loss_truth'][1]} |"
            f" {s['loss_measured'][0]} / {s['loss_measured'][1]} |"
            f" {s['guard'][0]} / {s['guard'][1]} | {s['governor'][0]} / {s['governor'][1]} |"
            f" {_cm(g[0])} / {_cm(g[1])} / {_cm(g[2])} |"
            f" {b[0]:.1f} / {b[1]:.1f} / {b[2]:.1f} |"
            f" {_pct(s['share'][0])} / {_pct(s['share'][1])} |"
        )
    return lines


def course_table() -> list[str]:
    lines = [
        "| course | what it is | length (s) | turn limit |",
        "| --- | --- | ---: | ---: |",
    ]
    for course in COURSES:
        text = (COURSES_DIR / f"{course}.csv").read_text(encoding="utf-8")
        comment = next((x.lstrip("# ").strip() for x in text.splitlines() if x.startswith("#")), "")
        lines.append(
            f"| `{course}` | {comment} | {course_script(course)[-1].t_s:g} |"
            f" {course_turn_limit(course):g} % |"
        )
    return lines


def cell_table(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| course | formation | turn limit | runs | max RMS gap (cm) | worst draw |"
        " collisions (total / runs) | loss events truth (total / runs) | min leader path |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for course, formation in CELLS:
        cell = [r for r in runs if r["course"] == course and r["formation"] == formation]
        if not cell:
            continue
        bad = max(cell, key=lambda r: _badness(r)[2])
        shares = _vals(cell, "path_share")
        col = sum(r["collisions"] for r in cell), sum(1 for r in cell if r["collisions"])
        loss = (
            sum(r["loss_events_truth"] for r in cell),
            sum(1 for r in cell if r["loss_events_truth"]),
        )
        lines.append(
            f"| {course} | {formation} | {cell[0]['turn_limit_pct']:g} % | {len(cell)} |"
            f" {_cm(_badness(bad)[2])} | {bad['index']} | {col[0]} / {col[1]} |"
            f" {loss[0]} / {loss[1]} | {_pct(min(shares, default=math.nan))} |"
        )
    return lines


OFFSET_BANDS = (
    ("start heading", "start_heading_error_deg", "°", (0.0, 5.0, 10.0, START_HEADING_DEG)),
    ("start lateral", "start_lateral_error_cm", " cm", (0.0, 2.5, START_LATERAL_CM)),
    ("start gap", "start_gap_error_cm", " cm", (0.0, 2.5, START_GAP_CM)),
)
"""Bands of |start offset| for the table that shows which offsets hurt."""


def offset_table(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| start offset band | runs | runs with collisions | runs with loss events |"
        " RMS gap cm p50 / max | runs with leader path < target | leader path p50 |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, key, unit, edges in OFFSET_BANDS:
        for lo, hi in itertools.pairwise(edges):
            band = [r for r in runs if lo <= abs(r[key]) < hi or (hi == edges[-1] == abs(r[key]))]
            if not band:
                continue
            gap, share = _vals(band, "gap_rms_cm"), _vals(band, "path_share")
            short = sum(
                1 for r in band if r["path_share"] is None or r["path_share"] < TARGET_PATH_SHARE
            )
            lines.append(
                f"| {label} {lo:g}–{hi:g}{unit} | {len(band)} |"
                f" {sum(1 for r in band if r['collisions'])} |"
                f" {sum(1 for r in band if r['loss_events_truth'])} |"
                f" {_cm(percentile(gap, 50))} / {_cm(percentile(gap, 100))} | {short} |"
                f" {_pct(percentile(share, 50))} |"
            )
    return lines


def worst_lines(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = []
    for r in worst(runs):
        lines.append(
            f"- draw {r['index']}: {r['course']} {r['formation']}, {r['collisions']} collisions,"
            f" {r['loss_events_truth']} loss events (measured {r['loss_events_measured']}),"
            f" RMS gap {_cm(_badness(r)[2])} cm, RMS bearing {_deg(r['bearing_rms_deg'])}°,"
            f" leader path {_pct(r['path_share'])}; seed {r['seed']}, vary seed"
            f" {r['vary_seed']}{'' if r['vary_applied'] else ' (not applied)'}, start"
            f" gap {r['start_gap_error_cm']:+g} cm, lateral {r['start_lateral_error_cm']:+g} cm,"
            f" heading {r['start_heading_error_deg']:+g}°, turn limit {r['turn_limit_pct']:g} %"
        )
        lines += ["", "  ```", *(f"  {x}" for x in r["reproduce"].splitlines()), "  ```"]
    return lines


HELD_SHARE = 0.05
"""A run whose leader travelled less than this share of what was asked was held in place."""


def held_line(runs: Sequence[dict[str, Any]]) -> str:
    """How many runs kept the leader (almost) still, and the start offsets they had."""
    held = [r for r in runs if r["path_share"] is not None and r["path_share"] < HELD_SHARE]
    if not held:
        return f"No run kept the leader below {100 * HELD_SHARE:g} % of its asked path."
    behind = sum(1 for r in held if r["formation"] == "behind")

    def span(key: str) -> str:
        xs = [abs(r[key]) for r in held]
        return f"{min(xs):g}–{max(xs):g}"

    return (
        f"Leader held (path < {100 * HELD_SHARE:g} % of asked) in {len(held)} of {len(runs)}"
        f" runs ({behind} behind, {len(held) - behind} beside); their |start heading|"
        f" {span('start_heading_error_deg')}°, |lateral| {span('start_lateral_error_cm')} cm,"
        f" |gap| {span('start_gap_error_cm')} cm."
    )


def paired_line(records: Sequence[dict[str, Any]]) -> str:
    """Default vs thesis (both guard on) on the same draws."""
    by = {(r["index"], r["controller"]): r for r in records if r["guard"]}
    pairs = [
        (by[(i, "default")], by[(i, "thesis")])
        for i in sorted({r["index"] for r in records})
        if (i, "default") in by and (i, "thesis") in by
    ]
    if not pairs:
        return ""
    better = sum(1 for d, t in pairs if _badness(d)[2] < _badness(t)[2])
    fewer = sum(1 for d, t in pairs if d["collisions"] < t["collisions"])
    more = sum(1 for d, t in pairs if d["collisions"] > t["collisions"])
    return (
        f"Paired on the same draws (guard on): default has the lower RMS gap in {better} of"
        f" {len(pairs)} draws; fewer collisions than thesis in {fewer}, more in {more}."
    )


def git_state() -> str:
    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
        return out.stdout.strip()

    import emir_console

    package = Path(emir_console.__file__).resolve().parent
    if package.parent != ROOT:
        return f"unknown (emir_console imported from {package}, not from {ROOT})"
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--", "emir_console")
    return head + (" (with uncommitted changes under emir_console/)" if dirty else "")


def marks(mode: str) -> tuple[str, str]:
    """The report section's markers: the calibrated sweep has its own section."""
    if mode == "calibrated":
        return "<!-- robustness-calibrated:start -->", "<!-- robustness-calibrated:end -->"
    return MARK_START, MARK_END


def report(
    records: Sequence[dict[str, Any]], meta: dict[str, Any], mode: str = "world"
) -> tuple[list[str], list[str]]:
    """(terminal lines, markdown lines) of the whole sweep."""
    start, end = marks(mode)
    title = (
        "## Robustness (Monte Carlo), rangers calibrated first"
        if mode == "calibrated"
        else "## Robustness (Monte Carlo)"
    )
    shipped = select(records, *VARIANTS[0])
    checks = sorted(targets(shipped), key=lambda c: c[0])  # failures first
    failed = sum(1 for ok, _ in checks if not ok)
    verdicts = [f"{'PASS' if ok else 'FAIL'}  {text}" for ok, text in checks]
    term = [
        f"Targets, {variant_name(*VARIANTS[0])}: {failed} of {len(checks)} FAIL",
        *(f"  {v}" for v in verdicts),
        "",
        *variant_table(records),
        "",
        paired_line(records),
        "",
        *cell_table(shipped),
        "",
        *offset_table(shipped),
        "",
        held_line(shipped),
        "",
        f"10 worst runs ({variant_name(*VARIANTS[0])}):",
        *worst_lines(shipped),
    ]
    md = [
        start,
        title,
        "",
        f"Generated {meta['date']} on commit {meta['commit']} by `benchmarks/robustness.py`:"
        f" {meta['draws']} draws × {len(VARIANTS)} controller variants = {len(records)} runs"
        f" on the virtual clock, {meta['elapsed_s']:.0f} s wall time with {meta['jobs']}"
        " worker(s).",
        "",
        "```",
        meta["command"],
        "```",
        "",
        f"Each draw: a course × formation cell (round-robin, so all {len(CELLS)} cells get the"
        f" same number of draws), a simulator seed, a plant-variation seed ({meta['variation']}),"
        f" a start offset drawn uniformly within gap ±{START_GAP_CM:g} cm, lateral"
        f" ±{START_LATERAL_CM:g} cm, heading ±{START_HEADING_DEG:g}°; the course's turn limit"
        " (below). All four variants run on the same draws, with the governor on (the"
        " RunOptions default). RMS gap"
        " and bearing are the ground-truth per-run RMS errors (as in the formation benchmark);"
        " loss events are ground truth unless marked measured (from the rangers, as a live run"
        " sees them); guard and governor steps are the control steps on which each acted"
        " (summed over robots; 0 while they are not wired in); leader path is the distance the"
        " leader travelled as a share of Σ |v|·duration·full speed of its (varied) plant.",
        "",
        *course_table(),
        "",
        f"### Targets ({variant_name(*VARIANTS[0])}, every run): {failed} of {len(checks)} FAIL",
        "",
        *(f"- {'**FAIL**' if not ok else 'PASS'} {text}" for ok, text in checks),
        "",
        "### By controller variant",
        "",
        *variant_table(records),
        "",
        paired_line(records),
        "",
        f"### Worst run per course × formation ({variant_name(*VARIANTS[0])})",
        "",
        *cell_table(shipped),
        "",
        f"### By start offset ({variant_name(*VARIANTS[0])})",
        "",
        *offset_table(shipped),
        "",
        held_line(shipped),
        "",
        f"### The 10 worst runs ({variant_name(*VARIANTS[0])})",
        "",
        "By collisions, then loss events, then RMS gap. Each with an `emir-console run"
        " --headless` line (settings the CLI does not take yet are named after `#`) and the"
        " exact rerun through this script.",
        "",
        *worst_lines(shipped),
        "",
        end,
    ]
    return term, md


def write_section(path: Path, section: Sequence[str]) -> None:
    """Replace the marked robustness section of the report (its first line is the start
    marker, its last the end marker), or append it."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    block = "\n".join(section)
    mark_start, mark_end = section[0], section[-1]
    start, end = text.find(mark_start), text.find(mark_end)
    if start >= 0 and end > start:
        text = text[:start] + block + text[end + len(mark_end) :]
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


# ------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs", type=int, help=f"draws = default-controller runs ({DEFAULT_RUNS})"
    )
    parser.add_argument("--seed", type=int, default=0, help="sweep seed (0)")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_RUNS} draws, one per cell")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "benchmarks.md", help="report file"
    )
    parser.add_argument("--no-out", action="store_true", help="do not write the report")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write every run's record")
    parser.add_argument(
        "--nominal-plants", action="store_true", help="no plant variation (to compare)"
    )
    parser.add_argument(
        "--calibrated",
        action="store_true",
        help="varied plants whose rangers are calibrated first, as a lab would"
        " (emir-console calibrate; run --calibrate)",
    )
    parser.add_argument("--rerun", type=int, metavar="INDEX", help="run one draw, print summary")
    parser.add_argument("--controller", default="default", help="with --rerun (default)")
    parser.add_argument("--no-guard", action="store_true", help="with --rerun: guard off")
    args = parser.parse_args(argv)
    mode = "nominal" if args.nominal_plants else "calibrated" if args.calibrated else "world"

    if args.rerun is not None:
        draw = make_draw(args.seed, args.rerun)
        record = run_one((draw, args.controller, not args.no_guard, mode, args.seed))
        print(json.dumps(record, indent=1))
        return 0

    n = args.runs or (QUICK_RUNS if args.quick else DEFAULT_RUNS)
    draws = [make_draw(args.seed, i) for i in range(n)]
    started = time.perf_counter()

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    log(f"{n} draws × {len(VARIANTS)} variants on {args.jobs} worker(s), plants: {mode}")
    records = run_sweep(draws, mode, args.seed, args.jobs, log)
    elapsed = time.perf_counter() - started
    command = "python benchmarks/robustness.py"
    if args.quick and args.runs is None:
        command += " --quick"
    if args.runs is not None:
        command += f" --runs {args.runs}"
    if args.nominal_plants:
        command += " --nominal-plants"
    if args.calibrated:
        command += " --calibrated"
    if args.seed:
        command += f" --seed {args.seed}"
    meta = {
        "date": datetime.date.today().isoformat(),
        "commit": git_state(),
        "command": command,
        "draws": n,
        "seed": args.seed,
        "jobs": args.jobs,
        "elapsed_s": elapsed,
        "variation": {
            "world": "WorldConfig(vary_seed=…)",
            "nominal": "not applied: --nominal-plants, every plant nominal",
            "calibrated": "WorldConfig(vary_seed=…), each follower's formation pair"
            " calibrated at 17 cm before the run (--calibrated)",
        }[mode],
    }
    term, md = report(records, meta, mode)
    print("\n".join(term))
    log(f"{len(records)} runs in {elapsed:.1f} s")
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "runs": records}, indent=1) + "\n")
        log(f"wrote {args.json}")
    if not args.no_out:
        write_section(args.out, md)
        log(f"wrote the robustness section of {args.out}")
    return 1 if any(not ok for ok, _ in targets(select(records, *VARIANTS[0]))) else 0


if __name__ == "__main__":
    sys.exit(main())

"""Formation benchmark: thesis vs default on leader courses, on the simulator.

Every course in ``benchmarks/courses/*.csv`` is a joystick timeline (``t,x,y``)
that ``emir-console run --headless --script FILE`` also accepts. Each course
runs in both formations, with both controllers, over several seeds, through
:func:`emir_console.headless.run_simulated` (the same loop, leader mapping and
metrics as a headless run). The figures are ground truth from the simulator.
Then the same runs on perturbed plants (robustness).

Writes ``docs/benchmarks.md`` and prints a compact table.

Run: ``python benchmarks/formation.py [--quick] [--seeds 3] [--no-robustness]
[--out docs/benchmarks.md]``.
"""

from __future__ import annotations

import argparse
import datetime
import math
import re
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import ScriptRow, load_script
from emir_console.protocol import Scales
from emir_console.sim.model import RobotParams
from emir_console.sim.sensors import SharpParams

ROOT = Path(__file__).resolve().parent.parent
COURSES_DIR = Path(__file__).resolve().parent / "courses"
COURSES = ("straight", "stop_and_go", "gentle_curve", "s_curve", "sharp_turn", "reverse")
FORMATIONS = (FormationMode.BEHIND, FormationMode.BESIDE)
CONTROLLERS = ("thesis", "default")
ROBOTS = ("red", "blue")

GAP_RATIO = 1 / 3
"""default's RMS gap error must be at most this fraction of thesis's…"""
GAP_FLOOR_CM = 1.5
"""…or at most this, where a third would be below the rangers' noise floor…"""
GAP_CEILING_CM = 3.0
"""…and never above this."""
PATH_RATIO = 0.90
"""default's leader path must be at least this fraction of thesis's."""


@dataclass(frozen=True)
class Variant:
    """A plant or loop perturbation for the robustness section."""

    name: str
    description: str
    world: dict[str, Any] = field(default_factory=dict)
    rate_hz: float = 5.0


def _params(**changes: Any) -> dict[str, Any]:
    """The same RobotParams change for both robots, as a WorldConfig option."""
    p = RobotParams(**changes)
    return {"params": {name: p for name in ROBOTS}}


VARIANTS: tuple[Variant, ...] = (
    Variant("nominal", "the simulator's defaults (the doc's decisions)"),
    Variant(
        "fast wheels",
        "full_speed_mps 0.36 (+20 %), controller not told",
        _params(full_speed_mps=0.36),
    ),
    Variant(
        "slow wheels",
        "full_speed_mps 0.24 (−20 %), controller not told",
        _params(full_speed_mps=0.24),
    ),
    Variant(
        "soft speed loop", "wheel PI speed_kp 0.5 (slower, less overshoot)", _params(speed_kp=0.5)
    ),
    Variant("stiff speed loop", "wheel PI speed_kp 1.5 (more overshoot)", _params(speed_kp=1.5)),
    Variant(
        "noisy rangers",
        "ranger voltage noise ×2 (noise_v 0.058 V), spikes ×4",
        _params(sharp=SharpParams(noise_v=0.058, spike_probability=0.02)),
    ),
    Variant(
        "start error",
        "follower starts 5 cm too far and turned 5°"
        " (start_gap_error_cm 5, start_heading_error_deg 5)",
        {"start_gap_error_cm": 5.0, "start_heading_error_deg": 5.0},
    ),
    Variant("20 Hz loop", "control loop at 20 Hz instead of 5 Hz", rate_hz=20.0),
    Variant(
        "30-digit status",
        "the manual's 30-digit status form: no path/angle counters",
        {"long_status": False},
    ),
    Variant(
        "azimuth always 0",
        "a firmware whose azimuth field kk is always 0 (counters still sent)",
        _params(scales=Scales(azimuth_deg_per_unit=360.0)),
    ),
)


def load_course(name: str) -> list[ScriptRow]:
    """A course's joystick timeline from ``benchmarks/courses/NAME.csv``."""
    return load_script(COURSES_DIR / f"{name}.csv")


def run_case(
    course: str | Sequence[ScriptRow],
    formation: FormationMode,
    controller: str,
    seed: int = 0,
    *,
    world: dict[str, Any] | None = None,
    rate_hz: float = 5.0,
) -> dict[str, Any]:
    """One simulated run; returns the truth figures of the single follower."""
    script = load_course(course) if isinstance(course, str) else list(course)
    summary = run_simulated(
        RunOptions(
            script=script,
            robots=ROBOTS,
            formation=formation,
            controller=controller,
            rate_hz=rate_hz,
            seed=seed,
            world=dict(world or {}),
        )
    )
    truth = summary["followers"][ROBOTS[1]]["truth"]
    return {
        "gap_rms_cm": truth["gap_error_cm"]["rms"],
        "gap_max_cm": truth["gap_error_cm"]["max"],
        "bearing_rms_deg": truth["bearing_error_deg"]["rms"],
        "in_formation_pct": truth["in_formation_pct"],
        "loss_events": truth["loss_events"],
        "collisions": summary["collisions"],
        "leader_path_m": summary["leader_path_m"],
    }


def aggregate(runs: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Seeds pooled: RMS figures as the RMS over seeds, counts summed, path averaged."""
    runs = list(runs)

    def rms(key: str) -> float:
        return math.sqrt(statistics.fmean(r[key] ** 2 for r in runs))

    return {
        "gap_rms_cm": rms("gap_rms_cm"),
        "gap_max_cm": max(r["gap_max_cm"] for r in runs),
        "bearing_rms_deg": rms("bearing_rms_deg"),
        "in_formation_pct": statistics.fmean(r["in_formation_pct"] for r in runs),
        "loss_events": sum(r["loss_events"] for r in runs),
        "collisions": sum(r["collisions"] for r in runs),
        "leader_path_m": statistics.fmean(r["leader_path_m"] for r in runs),
        "runs": len(runs),
    }


def check_targets(thesis: dict[str, Any], default: dict[str, Any]) -> dict[str, bool]:
    """The issue's targets for one course × formation (True = pass)."""
    gap_limit = min(GAP_CEILING_CM, max(GAP_RATIO * thesis["gap_rms_cm"], GAP_FLOOR_CM))
    return {
        "gap": default["gap_rms_cm"] <= gap_limit,
        "bearing": default["bearing_rms_deg"] < thesis["bearing_rms_deg"],
        "loss": default["loss_events"] == 0,
        "collisions": default["collisions"] == 0,
        "path": default["leader_path_m"] >= PATH_RATIO * thesis["leader_path_m"],
    }


def run_matrix(
    seeds: Sequence[int],
    variant: Variant = VARIANTS[0],
    courses: Sequence[str] = COURSES,
    progress: Callable[[str], None] | None = None,
) -> dict[tuple[str, str, str], dict[str, Any]]:
    """(course, formation, controller) → aggregated figures for one plant variant."""
    out: dict[tuple[str, str, str], dict[str, Any]] = {}
    for course in courses:
        script = load_course(course)
        for formation in FORMATIONS:
            for controller in CONTROLLERS:
                runs = [
                    run_case(
                        script,
                        formation,
                        controller,
                        seed,
                        world=variant.world,
                        rate_hz=variant.rate_hz,
                    )
                    for seed in seeds
                ]
                out[(course, str(formation), controller)] = aggregate(runs)
        if progress is not None:
            progress(f"{variant.name}: {course} done")
    return out


# ----------------------------------------------------------------- report


def _f(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}"


def _mark(ok: bool) -> str:
    return "pass" if ok else "**FAIL**"


def results_table(matrix: dict[tuple[str, str, str], dict[str, Any]]) -> list[str]:
    """Markdown rows: one per course × formation × controller."""
    lines = [
        "| course | formation | controller | RMS gap err (cm) | max gap err (cm) |"
        " RMS bearing err (°) | in formation (%) | loss events | collisions | leader path (m) |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for (course, formation, controller), r in matrix.items():
        lines.append(
            f"| {course} | {formation} | {controller} | {_f(r['gap_rms_cm'])} |"
            f" {_f(r['gap_max_cm'], 1)} | {_f(r['bearing_rms_deg'])} |"
            f" {_f(r['in_formation_pct'], 1)} | {r['loss_events']} | {r['collisions']} |"
            f" {_f(r['leader_path_m'])} |"
        )
    return lines


def targets_table(matrix: dict[tuple[str, str, str], dict[str, Any]]) -> tuple[list[str], int]:
    """Markdown rows of the targets check, and the number of failed rows."""
    lines = [
        "| course | formation | gap: default ≤ limit (cm) | bearing: default < thesis (°) |"
        " loss = 0 | collisions = 0 | path ≥ 90 % of thesis | row |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    failed = 0
    for course, formation, _ in [k for k in matrix if k[2] == "thesis"]:
        t = matrix[(course, formation, "thesis")]
        d = matrix[(course, formation, "default")]
        ok = check_targets(t, d)
        limit = min(GAP_CEILING_CM, max(GAP_RATIO * t["gap_rms_cm"], GAP_FLOOR_CM))
        ratio = d["leader_path_m"] / t["leader_path_m"] if t["leader_path_m"] else math.inf
        row_ok = all(ok.values())
        failed += not row_ok
        lines.append(
            f"| {course} | {formation} |"
            f" {_f(d['gap_rms_cm'])} ≤ {_f(limit)} {_mark(ok['gap'])} |"
            f" {_f(d['bearing_rms_deg'])} < {_f(t['bearing_rms_deg'])} {_mark(ok['bearing'])} |"
            f" {d['loss_events']} {_mark(ok['loss'])} |"
            f" {d['collisions']} {_mark(ok['collisions'])} |"
            f" {100 * ratio:.0f} % {_mark(ok['path'])} | {_mark(row_ok)} |"
        )
    return lines, failed


def robustness_table(results: dict[str, dict[tuple[str, str, str], dict[str, Any]]]) -> list[str]:
    """Per variant and formation: default's worst figures over the courses, thesis beside."""
    lines = [
        "| plant variant | formation | default worst RMS gap (cm) | thesis worst RMS gap (cm) |"
        " default worst RMS bearing (°) | default loss events | default collisions |"
        " default min path ratio | target rows passed |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, matrix in results.items():
        for formation in FORMATIONS:
            keys = [k for k in matrix if k[1] == str(formation) and k[2] == "default"]
            d = [matrix[k] for k in keys]
            t = [matrix[(k[0], k[1], "thesis")] for k in keys]
            ratios = [a["leader_path_m"] / b["leader_path_m"] for a, b in zip(d, t, strict=True)]
            passed = sum(all(check_targets(b, a).values()) for a, b in zip(d, t, strict=True))
            lines.append(
                f"| {name} | {formation} | {_f(max(r['gap_rms_cm'] for r in d))} |"
                f" {_f(max(r['gap_rms_cm'] for r in t))} |"
                f" {_f(max(r['bearing_rms_deg'] for r in d))} |"
                f" {sum(r['loss_events'] for r in d)} | {sum(r['collisions'] for r in d)} |"
                f" {100 * min(ratios):.0f} % | {passed}/{len(d)} |"
            )
    return lines


def compact(matrix: dict[tuple[str, str, str], dict[str, Any]]) -> str:
    """A plain-text table for the terminal."""
    head = (
        f"{'course':13} {'form':7} {'ctl':8} {'gap':>6} {'brg':>6} {'inF%':>6}"
        f" {'loss':>4} {'col':>4} {'path':>6}  targets"
    )
    rows = [head, "-" * len(head)]
    for (course, formation, controller), r in matrix.items():
        verdict = ""
        if controller == "default":
            ok = check_targets(matrix[(course, formation, "thesis")], r)
            bad = [k for k, v in ok.items() if not v]
            verdict = "ok" if not bad else "FAIL " + ",".join(bad)
        rows.append(
            f"{course:13} {formation:7} {controller:8} {r['gap_rms_cm']:6.2f}"
            f" {r['bearing_rms_deg']:6.2f} {r['in_formation_pct']:6.1f} {r['loss_events']:4d}"
            f" {r['collisions']:4d} {r['leader_path_m']:6.2f}  {verdict}"
        )
    return "\n".join(rows)


DEFINITIONS = """\
## What is measured

All figures are **ground truth** from the simulator (``World.formation_error``),
sampled at every control step while the formation is on; seeds are pooled
(RMS figures are the RMS over seeds, counts are summed over seeds, the path
is the mean).

* **RMS gap error**: behind, the distance along the follower's heading from
  its front face to the centre of the leader's rear edge, minus 17 cm;
  beside, along the follower's right-hand axis from its right face to the
  centre of the leader's left side, minus 17 cm.
* **RMS bearing error**: the sight-line angle of that same point. Behind:
  seen from the centre of the follower's front face, 0° = dead ahead (+ =
  left). Beside: seen from the centre of the follower's right face, 0° =
  straight to the right (+ = ahead). It is *not* the relative heading of
  the two robots: a follower parallel to the leader but 3 cm off its track
  has a bearing error of 10° at a 17 cm gap.
* **In formation**: the gap on the follower's centre line within ±3 cm and both
  beams of the formation pair on the leader's plate (the rangers' own definition,
  docs/log-format.md; before 2026-12-15: |gap error| ≤ 3 cm and |bearing| ≤ 10°).
* **Loss event**: a transition into "neither ranger of the formation's pair
  sees the leader" (both true pair distances > 65 cm).
* **Collisions**: robot–robot contact events.
* **Leader path**: distance the leader's axle centre travelled; the default
  controller may slow the leader (``leader_speed_scale``), the thesis never
  does, so this exposes "winning by standing still".

Targets (issue 4), per course × formation: default's RMS gap error ≤ max(⅓ of
thesis's, 1.5 cm) and never above 3 cm; default's RMS bearing error lower than
thesis's; zero loss events and zero collisions for default; default's leader
path ≥ 90 % of thesis's.
"""


def write_report(
    path: Path,
    nominal: dict[tuple[str, str, str], dict[str, Any]],
    robustness: dict[str, dict[tuple[str, str, str], dict[str, Any]]] | None,
    seeds: Sequence[int],
    command: str,
    notes: str,
) -> int:
    """Write docs/benchmarks.md; returns the number of failed target rows."""
    targets, failed = targets_table(nominal)
    courses = sorted(
        {k[0] for k in nominal}, key=lambda c: COURSES.index(c) if c in COURSES else 99
    )
    lines = [
        "# Formation benchmark: thesis vs default",
        "",
        f"Generated {datetime.date.today().isoformat()} by `benchmarks/formation.py`"
        f" on the simulator; seeds {', '.join(map(str, seeds))}; control loop 5 Hz;"
        " leader mapping v = Y, r = clamp(X·0.5, ±10) for both controllers.",
        "",
        "Reproduce:",
        "",
        "```",
        command,
        "```",
        "",
        "Rerun one course by hand, e.g.:",
        "",
        "```",
        "emir-console run --headless --script benchmarks/courses/sharp_turn.csv"
        " --controller default --formation behind --seed 0",
        "```",
        "",
        "## Courses",
        "",
        "| course | file | length (s) |",
        "| --- | --- | ---: |",
    ]
    for course in courses:
        rows = load_course(course)
        first = _course_comment(course)
        lines.append(
            f"| {course} — {first} | `benchmarks/courses/{course}.csv` | {rows[-1].t_s:g} |"
        )
    lines += ["", DEFINITIONS, "## Results", ""]
    lines += results_table(nominal)
    lines += [
        "",
        "## Targets check",
        "",
        *targets,
        "",
        f"**{len(targets) - 2 - failed} of {len(targets) - 2} rows pass.**",
        "",
    ]
    if robustness:
        lines += [
            "## Robustness",
            "",
            "The same courses (one seed each) on perturbed plants, with the controllers'"
            " configuration unchanged (the controller is *not* told about the change).",
            "",
            "| variant | what changes |",
            "| --- | --- |",
        ]
        for v in VARIANTS:
            if v.name in robustness:
                lines.append(f"| {v.name} | {v.description} |")
        lines += ["", *robustness_table(robustness), ""]
    if notes:
        lines += ["## Notes", "", notes.strip(), ""]
    lines += _kept_sections(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines), encoding="utf-8")
    return failed


KEPT_SECTION = re.compile(r"<!-- ([\w-]+):start -->.*?<!-- \1:end -->", re.DOTALL)
"""The sections other benchmarks write into the report (robustness, measurement, …)."""


def _kept_sections(path: Path) -> list[str]:
    """Every marked section of the current report, to carry over when it is rewritten."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    kept: list[str] = []
    for match in KEPT_SECTION.finditer(text):
        kept += [match.group(0), ""]
    return kept


def _course_comment(course: str) -> str:
    for line in (COURSES_DIR / f"{course}.csv").read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


NOTES_FILE = Path(__file__).resolve().parent / "formation_notes.md"
"""Hand-written analysis appended to the report (kept beside the benchmark)."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed, no robustness runs")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per case (default 3)")
    parser.add_argument("--no-robustness", action="store_true", help="skip perturbed plants")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "benchmarks.md", help="report file"
    )
    args = parser.parse_args(argv)
    seeds = [0] if args.quick else list(range(args.seeds))
    started = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"[{time.perf_counter() - started:5.1f} s] {msg}", file=sys.stderr)

    nominal = run_matrix(seeds, progress=progress)
    print(compact(nominal))
    robustness = None
    if not (args.quick or args.no_robustness):
        robustness = {VARIANTS[0].name: run_matrix([0], VARIANTS[0], progress=progress)}
        for variant in VARIANTS[1:]:
            robustness[variant.name] = run_matrix([0], variant, progress=progress)
        print()
        print("\n".join(robustness_table(robustness)))
    command = "python benchmarks/formation.py" + (" --quick" if args.quick else "")
    if not args.quick and args.seeds != 3:
        command += f" --seeds {args.seeds}"
    if args.no_robustness and not args.quick:
        command += " --no-robustness"
    notes = NOTES_FILE.read_text(encoding="utf-8") if NOTES_FILE.exists() else ""
    failed = write_report(args.out, nominal, robustness, seeds, command, notes)
    progress(f"wrote {args.out} ({failed} target rows failing)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

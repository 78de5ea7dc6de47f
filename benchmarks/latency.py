"""The robustness sweep's draws with the radio delayed: what latency costs the formation.

Bluetooth serial delays each command and each status by tens of milliseconds, and
the console cannot see it (its packets are older than they look, its commands act
later than it thinks). This reruns every ``--every``-th draw of
``benchmarks/robustness.py`` (varied plants, misaligned starts, rangers as
measured or ``--calibrated`` first) at each ``--latency-ms``, each way, and prints
per latency and formation the robustness targets: RMS gap median, runs over 3 cm
and the worst, the leader's path (lowest, runs short of 80 %), collisions and loss
events, with the worst runs' rerun lines. The default controller, guard on.

Run: ``python benchmarks/latency.py [--latency-ms 0,30,60,100] [--every 5] [--seed 0]
[--calibrated] [--jobs 2]``; one draw: ``--rerun INDEX --latency-ms MS``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import robustness as rb  # the sweep's draws, runs and targets: one definition

from emir_console.sim.options import parse_radio_latency


def _run(task: tuple[int, int, float, str]) -> dict[str, Any]:
    seed, index, latency_ms, mode = task
    draw = rb.make_draw(seed, index)
    record = rb.run_one((draw, "default", True, mode, seed, latency_ms / 1000))
    return {**record, "latency_ms": latency_ms}  # as asked, to group by


def _latencies(text: str) -> list[float]:
    """Milliseconds each way, comma-separated; each checked as ``--radio-latency`` is."""
    parts = [part for part in text.split(",") if part.strip()]
    if not parts:
        raise SystemExit(f"--latency-ms {text!r}: give milliseconds each way, e.g. 0,30,60")
    try:
        return [1000 * (parse_radio_latency(part, "--latency-ms") or 0.0) for part in parts]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def _gap(r: dict[str, Any]) -> str:
    return rb._cm(math.nan if r["gap_rms_cm"] is None else r["gap_rms_cm"])


def _rerun_line(r: dict[str, Any]) -> str:
    return r["reproduce"].splitlines()[-1]


def report(runs: list[dict[str, Any]], latencies_ms: Sequence[float]) -> bool:
    """Print the targets per latency and formation; True if every row meets them."""
    ok = True
    for ms in latencies_ms:
        for formation in ("behind", "beside"):
            rows = [r for r in runs if r["latency_ms"] == ms and r["formation"] == formation]
            if not rows:
                print(f"FAIL  {ms:5g} ms  {formation:6s} no runs")
                ok = False
                continue
            t = rb.PerRunTargets.of(rows)  # loss events by truth, as robustness.py
            gaps, paths, short = t.gaps_cm, t.paths, t.short
            over, collisions, losses, row_ok = len(t.over), t.collisions, t.losses, t.ok
            ok &= row_ok
            print(
                f"{'PASS' if row_ok else 'FAIL'}  {ms:5g} ms  {formation:6s} {len(rows)} runs:"
                f" RMS gap median {statistics.median(gaps):.2f}, worst {max(gaps):.2f} cm,"
                f" over {rb.TARGET_GAP_MAX_CM:g} cm {over}; path lowest {min(paths):.0%},"
                f" short of {rb.TARGET_PATH_SHARE:.0%} {len(short)}; collisions {collisions};"
                f" loss events {losses}"
            )
            for r in rb.worst(rows, 2):
                print(
                    f"        {_gap(r)} cm, path {rb._pct(r['path_share'])}: draw {r['index']}"
                    f" ({r['course']})  {_rerun_line(r)}"
                )
            for r in short[:2]:
                print(
                    f"        short: path {rb._pct(r['path_share'])}, draw {r['index']}"
                    f" ({r['course']})  {_rerun_line(r)}"
                )
    print(
        f"targets (robustness.py's): RMS gap ≤ {rb.TARGET_GAP_MAX_CM:g} cm in every run, path ≥"
        f" {rb.TARGET_PATH_SHARE:.0%}, 0 collisions, 0 loss events (by truth); the median"
        f" ≤ {rb.TARGET_GAP_MEDIAN_CM:g} cm is the full sweep's target, shown here per latency"
    )
    return ok


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency-ms", default="0,30,60,100", help="each way (0,30,60,100)")
    parser.add_argument("--every", type=int, default=5, help="every N-th sweep draw (5)")
    parser.add_argument("--seed", type=int, default=0, help="the sweep's seed (0)")
    parser.add_argument("--calibrated", action="store_true", help="rangers calibrated first")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--rerun", type=int, metavar="INDEX", help="one draw; print its figures")
    args = parser.parse_args(argv)
    if args.every < 1 or math.gcd(args.every, len(rb.CELLS)) != 1:
        parser.error(
            f"--every {args.every} leaves some of the sweep's {len(rb.CELLS)} course × formation"
            " cells out (draw i runs cell i mod 18); give a number with no factor in common"
            " with 18, e.g. 5 or 7"
        )
    latencies = _latencies(args.latency_ms)
    mode = "calibrated" if args.calibrated else "world"
    if args.rerun is not None:
        for ms in latencies:
            r = _run((args.seed, args.rerun, ms, mode))
            print(
                f"{ms:g} ms: draw {r['index']} {r['course']} {r['formation']}: RMS gap"
                f" {_gap(r)} cm, path {rb._pct(r['path_share'])}, collisions"
                f" {r['collisions']}, loss events {r['loss_events_truth']}"
            )
        return 0
    indices = range(0, rb.DEFAULT_RUNS, args.every)
    tasks = [(args.seed, index, ms, mode) for ms in latencies for index in indices]
    with multiprocessing.Pool(args.jobs) as pool:
        runs = pool.map(_run, tasks, chunksize=4)
    rangers = "calibrated first" if args.calibrated else "as measured"
    print(
        f"robustness sweep seed {args.seed}, every {args.every}th of {rb.DEFAULT_RUNS} draws,"
        f" varied plants, rangers {rangers}, radio latency each way; default controller,"
        f" guard on ({Path(__file__).name})"
    )
    return 0 if report(runs, latencies) else 1


if __name__ == "__main__":
    raise SystemExit(main())

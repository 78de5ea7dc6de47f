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

SWEEP_DRAWS = 648
"""The world sweep's draws (robustness.py's default)."""


def _run(task: tuple[int, int, float, str]) -> dict[str, Any]:
    seed, index, latency_s, mode = task
    return rb.run_one((rb.make_draw(seed, index), "default", True, mode, seed, latency_s))


def _latencies(text: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise SystemExit(
            f"--latency-ms {text!r}: give milliseconds each way, comma-separated, e.g. 0,30,60"
        ) from None
    if not values or any(not 0 <= v <= 1000 for v in values):
        raise SystemExit(f"--latency-ms {text!r}: each value must be 0..1000 ms")
    return values


def report(runs: list[dict[str, Any]], latencies_ms: Sequence[float]) -> bool:
    """Print the targets per latency and formation; True if every row meets them."""
    ok = True
    for ms in latencies_ms:
        for formation in ("behind", "beside"):
            rows = [r for r in runs if r["radio_latency_ms"] == ms and r["formation"] == formation]
            if not rows:
                continue
            gaps = [float("inf") if r["gap_rms_cm"] is None else r["gap_rms_cm"] for r in rows]
            paths = [0.0 if r["path_share"] is None else r["path_share"] for r in rows]
            over = sum(g > rb.TARGET_GAP_MAX_CM for g in gaps)
            short = sum(p < rb.TARGET_PATH_SHARE for p in paths)
            collisions = sum(r["collisions"] for r in rows)
            losses = sum(r["loss_events_truth"] + r["loss_events_measured"] for r in rows)
            row_ok = over == 0 and short == 0 and collisions == 0 and losses == 0
            ok &= row_ok
            print(
                f"{'PASS' if row_ok else 'FAIL'}  {ms:5g} ms  {formation:6s} {len(rows)} runs:"
                f" RMS gap median {statistics.median(gaps):.2f}, worst {max(gaps):.2f} cm,"
                f" over {rb.TARGET_GAP_MAX_CM:g} cm {over}; path lowest {min(paths):.0%},"
                f" short of {rb.TARGET_PATH_SHARE:.0%} {short}; collisions {collisions};"
                f" loss events {losses}"
            )
            for r in sorted(rows, key=lambda r: -(r["gap_rms_cm"] or float("inf")))[:2]:
                print(
                    f"        {r['gap_rms_cm']:.2f} cm, path {r['path_share']:.0%}: draw"
                    f" {r['index']} ({r['course']})  {r['reproduce'].splitlines()[-1]}"
                )
            for r in [r for r in rows if (r["path_share"] or 0) < rb.TARGET_PATH_SHARE][:2]:
                print(
                    f"        short: path {r['path_share']:.0%}, draw {r['index']}"
                    f" ({r['course']})  {r['reproduce'].splitlines()[-1]}"
                )
    print(
        f"targets (robustness.py's): RMS gap ≤ {rb.TARGET_GAP_MAX_CM:g} cm in every run, path ≥"
        f" {rb.TARGET_PATH_SHARE:.0%}, 0 collisions, 0 loss events; the median"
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
    parser.add_argument("--rerun", type=int, metavar="INDEX", help="one draw; print its record")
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
            r = _run((args.seed, args.rerun, ms / 1000, mode))
            print(
                f"{ms:g} ms: draw {r['index']} {r['course']} {r['formation']}: RMS gap"
                f" {r['gap_rms_cm']:.2f} cm, path {r['path_share']:.0%}, collisions"
                f" {r['collisions']}, loss events {r['loss_events_truth']}"
            )
        return 0
    tasks = [
        (args.seed, index, ms / 1000, mode)
        for ms in latencies
        for index in range(0, SWEEP_DRAWS, args.every)
    ]
    with multiprocessing.Pool(args.jobs) as pool:
        runs = pool.map(_run, tasks, chunksize=4)
    rangers = "calibrated first" if args.calibrated else "as measured"
    print(
        f"robustness sweep seed {args.seed}, every {args.every}th of {SWEEP_DRAWS} draws,"
        f" varied plants, rangers {rangers}, radio latency each way; default controller,"
        f" guard on ({Path(__file__).name})"
    )
    return 0 if report(runs, latencies) else 1


if __name__ == "__main__":
    raise SystemExit(main())

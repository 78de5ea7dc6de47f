"""Does the control loop keep its period with many robots? Chains of N, in real time.

Serves N simulated robots from a separate ``emir-console sim`` process on
loopback TCP (as real robots would be: another program at the far end of a
link), connects the real :class:`~emir_console.link.RobotLink` to each, and
runs the real headless loop (:func:`emir_console.headless.run_real_time`)
driving the chain in formation behind on a straight course. Every step's
start is time-stamped, and printed:

* steps: taken, and missed (a gap between two step starts of more than
  1.5 periods: a step the loop did not take on time);
* the period's mean, and its jitter (|gap − period|) p50 / p99 / max in ms;
* the step's own duration (the loop's work) p50 / p99 / max in ms;
* the formation's measured RMS gap error per follower (the rangers' figure).

Targets (issue 12): 10 robots at 5 Hz and 3 robots at 20 Hz, no missed
steps, jitter p99 < 5 ms. Real time on a shared machine: run it on a quiet one
and read the worst case, not only the median.

With ``--bus`` every case runs twice in the same invocation, without and with
the fleet bus (a publisher on loopback, and a subscriber in another process
counting what arrives), so that the bus's cost to the loop is a ratio
measured minutes apart on the same machine. The bus must not slow the loop.
``--bus-faults`` adds three runs per case, each with the bus on and failing:

* **stalled** — the subscriber process is stopped (SIGSTOP) 2 s in, for good: a
  peer that hangs with its connection open, so what the console sends it backs up;
* **absent** — no peer at all, and the console also told to connect to an endpoint
  where nothing listens (Zenoh retries it in the background);
* **flooded** — a second process floods the bus: liveliness tokens declared and
  dropped as fast as it can, each one delivered to the console's own callback, and
  puts on a command key the console does not accept; the subscriber watches as in
  the healthy run.

Usage: python benchmarks/loop_timing.py [--seconds 30] [--case 10x5 --case 3x20] [--bus]
[--bus-faults]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

from emir_console import control
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_real_time
from emir_console.joystick import ScriptRow

TARGET_JITTER_P99_MS = 5.0


def serve(names: list[str], base_port: int) -> tuple[subprocess.Popen, dict[str, str]]:
    """Start ``emir-console sim`` for ``names``; return it and each robot's URL."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "emir_console.cli",
            "sim",
            "--robots",
            ",".join(names),
            "--port",
            str(base_port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    urls: dict[str, str] = {}
    assert proc.stdout is not None
    while len(urls) < len(names):
        line = proc.stdout.readline()
        if not line:
            raise SystemExit(f"emir-console sim ended before serving {names}")
        name, _, url = line.strip().partition(" ")
        if url.startswith("socket://"):
            urls[name] = url
    return proc, urls


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))
    return ordered[k]


def subscriber(endpoint: str, *extra: str) -> subprocess.Popen:
    """A watcher in another process (bus_listener.py): it reports at stdin's EOF."""
    return subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("bus_listener.py")), endpoint, *extra],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )


BUS_MODES = ("off", "on", "stalled", "absent", "flooded")


def run_case(robots: int, rate_hz: float, seconds: float, base_port: int, bus: str = "off") -> dict:
    names = [f"e{k:02d}" for k in range(robots)]
    proc, urls = serve(names, base_port)
    bus_options = None
    listener = None
    flooder = None
    stopper = None
    stats_seen: list = []
    if bus != "off":
        from emir_console.bus import BusOptions, BusPublisher

        endpoint = f"tcp/127.0.0.1:{base_port + 90}"
        if bus == "absent":  # nobody there: and one endpoint it cannot reach
            bus_options = BusOptions(
                listen=(endpoint,), connect=(f"tcp/127.0.0.1:{base_port + 91}",)
            )
        else:
            bus_options = BusOptions(listen=(endpoint,))
            listener = subscriber(endpoint)
        if bus == "flooded":
            flooder = subscriber(endpoint, "--flood")
        if bus == "stalled":
            import signal
            import threading

            stopper = threading.Timer(2.0, lambda: listener.send_signal(signal.SIGSTOP))
            stopper.start()
        real_close = BusPublisher.close

        def close_and_keep(self, timeout_s: float = 1.0) -> None:
            real_close(self, timeout_s)
            stats_seen.append(self.stats)

        BusPublisher.close = close_and_keep
    starts: list[float] = []
    durations: list[float] = []
    real_step = control.ControlLoop.step_safely

    def timed(self, now_s):
        t0 = time.perf_counter()
        starts.append(t0)
        try:
            return real_step(self, now_s)
        finally:
            durations.append(time.perf_counter() - t0)

    script = [ScriptRow(0.0, 0, 0), ScriptRow(2.0, 0, 30), ScriptRow(seconds, 0, 30)]
    control.ControlLoop.step_safely = timed
    try:
        summary = run_real_time(
            RunOptions(
                script=script,
                robots=tuple(names),
                formation=FormationMode.BEHIND,
                rate_hz=rate_hz,
                duration_s=seconds,
                ports=urls,
                bus=bus_options,
            )
        )
    finally:
        control.ControlLoop.step_safely = real_step
        if bus != "off":
            BusPublisher.close = real_close
        proc.terminate()
        proc.wait(timeout=5)
    received = None
    flood_sent = None
    if stopper is not None:
        stopper.cancel()
        if listener is not None:  # a stopped peer reports nothing: it is not asked to
            listener.kill()
            listener.wait(timeout=5)
            listener = None
    if listener is not None:
        out, _ = listener.communicate("", timeout=10)
        lines = out.strip().splitlines()
        report = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else {}
        received = {kind: figures[0] for kind, figures in report.items()}
    if flooder is not None:
        out, _ = flooder.communicate("", timeout=10)
        lines = out.strip().splitlines()
        flood_sent = json.loads(lines[-1]).get("flood") if lines else None
    period = 1.0 / rate_hz
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    jitter_ms = [abs(g - period) * 1000 for g in gaps]
    gap_rms = {
        name: (f.get("gap_error_cm") or {}).get("rms") for name, f in summary["followers"].items()
    }
    return {
        "robots": robots,
        "rate_hz": rate_hz,
        "seconds": seconds,
        "steps": len(starts),
        "expected_steps": int(seconds * rate_hz),
        "missed": sum(g > 1.5 * period for g in gaps),
        "period_ms": statistics.fmean(gaps) * 1000 if gaps else float("nan"),
        "jitter_ms": (percentile(jitter_ms, 0.5), percentile(jitter_ms, 0.99), max(jitter_ms)),
        "step_ms": tuple(
            x * 1000
            for x in (percentile(durations, 0.5), percentile(durations, 0.99), max(durations))
        ),
        "gap_rms_cm": gap_rms,
        "broken": summary.get("broken"),
        "bus": stats_seen[0] if stats_seen else None,
        "bus_mode": bus,
        "received": received,
        "flood_sent": flood_sent,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument(
        "--case", action="append", metavar="NxHZ", help="robots x rate (default 10x5 and 3x20)"
    )
    parser.add_argument("--base-port", type=int, default=7401)
    parser.add_argument(
        "--bus", action="store_true", help="each case without, then with, the fleet bus"
    )
    parser.add_argument(
        "--bus-faults",
        action="store_true",
        help="also with the bus on and a stalled peer, no peer, and a flood (implies --bus)",
    )
    args = parser.parse_args(argv)
    cases = [tuple(float(x) for x in c.split("x")) for c in (args.case or ["10x5", "3x20"])]
    ok = True
    print(f"control loop timing, real time, {args.seconds:g} s per case ({Path(__file__).name})")
    modes = BUS_MODES if args.bus_faults else ("off", "on") if args.bus else ("off",)
    runs = [(robots, rate, bus) for robots, rate in cases for bus in modes]
    for robots, rate, bus in runs:
        r = run_case(int(robots), rate, args.seconds, args.base_port, bus=bus)
        j50, j99, jmax = r["jitter_ms"]
        s50, s99, smax = r["step_ms"]
        good = r["missed"] == 0 and j99 < TARGET_JITTER_P99_MS and not r["broken"]
        ok &= good
        worst = max((v for v in r["gap_rms_cm"].values() if v is not None), default=None)
        print(
            f"{'PASS' if good else 'FAIL'}  {r['robots']} robots at {r['rate_hz']:g} Hz:"
            f" {r['steps']} steps ({r['expected_steps']} expected), missed {r['missed']};"
            f" period {r['period_ms']:.2f} ms; jitter p50 {j50:.2f} / p99 {j99:.2f} /"
            f" max {jmax:.2f} ms; step p50 {s50:.2f} / p99 {s99:.2f} / max {smax:.2f} ms;"
            f" worst follower RMS gap (rangers) {worst if worst is None else f'{worst:.2f} cm'};"
            f" broken: {r['broken']}"
            + (
                f"; BUS {bus}: put {r['bus'].put}, dropped {r['bus'].dropped},"
                f" failed {r['bus'].failed}; received in another process: {r['received']}"
                + (f"; flood sent (tokens, puts): {r['flood_sent']}" if r["flood_sent"] else "")
                if bus != "off" and r["bus"] is not None
                else ("; bus off" if len(modes) > 1 else "")
            )
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

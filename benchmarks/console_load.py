"""The console's cost as an SSH user feels it: CPU, terminal bytes/s, first screen.

Runs the real `emir-console` in a pseudo-terminal (as sshd would) on two
simulated robots at 10 Hz telemetry, drives the formation for a while, and
prints:

* CPU share of one core used by the console process (from /proc), measured
  with the robots served by a separate `emir-console sim` process, as real
  robots would be, and also for the all-in-one default run (simulator
  in-process);
* bytes per second written to the terminal (what an SSH link must carry);
* time from start to the first full screen.

Targets (issue 5): CPU < 15 % of one core, < 20 kB/s, first screen < 2 s.

With ``--bus``: three robots served apart, the console run without and then
with ``--bus`` (a subscriber in another process on loopback), for the fleet
issue's targets: console CPU with the bus on and 3 robots < 15 % of a core,
and the bus latency from status packet to watcher, p50 < 5 ms. The latency
is the watcher's CLOCK_MONOTONIC at arrival minus the ``t`` the console
stamped on the packet when its link read it (the same clock: one machine).

Usage: python benchmarks/console_load.py [--seconds 20] [--size 100x30] [--bus]
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as handle:
        fields = handle.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def drain(fd: int, seconds: float) -> bytes:
    out = b""
    deadline = time.monotonic() + seconds
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return out
        ready, _, _ = select.select([fd], [], [], min(left, 0.05))
        if ready:
            try:
                out += os.read(fd, 65536)
            except OSError:
                return out


def run_console(args: list[str], seconds: float, cols: int, rows: int) -> dict[str, float]:
    master, slave = pty.openpty()
    import fcntl
    import struct
    import termios

    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    env = dict(os.environ, TERM="xterm-256color")
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "--no-gamepad", *args],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        start_new_session=True,
    )
    os.close(slave)
    screen = b""
    first_screen_s = float("nan")
    while time.monotonic() - started < 10:
        screen += drain(master, 0.02)
        if b"formation" in screen and b"pkt/s" in screen:
            first_screen_s = time.monotonic() - started
            break
    drain(master, 1.0)
    os.write(master, b"b")
    drain(master, 0.5)
    os.write(master, b"\x1b[A\x1b[A\x1b[A")  # Up x3: 30 %
    drain(master, 1.0)
    cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
    written = 0
    turn = 0
    while time.monotonic() - t0 < seconds:
        written += len(drain(master, 1.0))
        turn += 1
        if turn % 5 == 0:  # an operator steering now and then
            os.write(master, b"\x1b[D" if turn % 10 else b"\x1b[C")
    elapsed = time.monotonic() - t0
    cpu = cpu_seconds(proc.pid) - cpu0
    os.write(master, b"q")
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
    os.close(master)
    return {
        "cpu_pct": 100.0 * cpu / elapsed,
        "bytes_per_s": written / elapsed,
        "first_screen_s": first_screen_s,
    }


def bus_case(seconds: float, cols: int, rows: int) -> None:
    sim = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "sim", "--port", "7311",
         "--robots", "red,blue,yellow"],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    urls = {}
    while len(urls) < 3:
        name, url = sim.stdout.readline().split()
        urls[name] = url
    ports = [arg for name, url in urls.items() for arg in ("--port", f"{name}={url}")]
    endpoint = "tcp/127.0.0.1:7397"
    try:
        without = run_console(ports, seconds, cols, rows)
        listener = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("bus_listener.py")), endpoint],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        with_bus = run_console([*ports, "--bus", endpoint], seconds, cols, rows)
        out, _ = listener.communicate("", timeout=20)
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    report = json.loads(out.strip().splitlines()[-1])
    latency = {kind: report[kind] for kind in ("telemetry", "formation") if kind in report}
    print(f"terminal {cols}x{rows}, {seconds:.0f} s of formation driving, 3 robots served apart")
    for label, r in (("bus off", without), ("bus on", with_bus)):
        print(
            f"{label:8s} CPU {r['cpu_pct']:5.1f} % of a core   "
            f"terminal {r['bytes_per_s'] / 1000:5.1f} kB/s"
            f"   first screen {r['first_screen_s']:.2f} s"
        )
    since = {
        "telemetry": "the console's read of the status packet",
        "formation": "the start of the loop step (its work included)",
    }
    for kind, (count, p50, p99, worst) in latency.items():
        print(
            f"bus latency, {kind}, from {since[kind]} to a watcher process:"
            f" {count} messages, p50 {p50:.2f} / p99 {p99:.2f} / max {worst:.2f} ms"
        )
    print("targets: CPU with the bus on < 15 % of a core; telemetry latency p50 < 5 ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--size", default="100x30", help="terminal COLSxROWS")
    parser.add_argument(
        "--bus", action="store_true", help="3 robots, without and with the fleet bus"
    )
    opts = parser.parse_args()
    cols, rows = (int(v) for v in opts.size.split("x"))
    if opts.bus:
        bus_case(opts.seconds, cols, rows)
        return

    sim = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "sim", "--port", "7301"],
        stdout=subprocess.PIPE,
        text=True,
    )
    urls = {}
    while len(urls) < 2:
        name, url = sim.stdout.readline().split()
        urls[name] = url
    try:
        served = run_console(
            ["--port", f"red={urls['red']}", "--port", f"blue={urls['blue']}"],
            opts.seconds,
            cols,
            rows,
        )
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    in_process = run_console([], opts.seconds, cols, rows)

    print(f"terminal {cols}x{rows}, {opts.seconds:.0f} s of formation driving, 10 Hz telemetry")
    for label, r in (("robots served apart", served), ("simulator in-process", in_process)):
        print(
            f"{label:22s} CPU {r['cpu_pct']:5.1f} % of a core   "
            f"terminal {r['bytes_per_s'] / 1000:5.1f} kB/s"
            f"   first screen {r['first_screen_s']:.2f} s"
        )
    print("targets: CPU < 15 % (console alone), terminal < 20 kB/s, first screen < 2 s")


if __name__ == "__main__":
    main()

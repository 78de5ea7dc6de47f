"""A watcher in a process of its own, for the benchmarks: what arrives, and how late.

With ``--flood``, it floods instead: it declares and drops liveliness tokens under
the fleet's ``consoles/`` key as fast as it can (every one reaches the driving console's
callback, in the console's process) and puts on a robot's command key (which the
console does not accept), until stdin's EOF; it then prints ``{"flood": [tokens, puts]}``.

Usage: python benchmarks/bus_listener.py ENDPOINT [--flood]  (reads stdin; at EOF prints one
JSON line {kind: [messages, p50_ms, p99_ms, max_ms]} per key's last segment: telemetry,
command, formation, events). The latency is this process's CLOCK_MONOTONIC at arrival
minus the time the console stamped on the message (``t``; a snapshot's ``t_s``, the start
of its step): the same clock on one machine. Kinds without a time give NaN latencies.
"""

from __future__ import annotations

import json
import math
import sys
import time

import zenoh


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else math.nan


def flood(session) -> None:
    import threading

    done = threading.Event()
    counts = [0, 0]

    def run() -> None:
        payload = b"x" * 512
        while not done.is_set():
            token = session.liveliness().declare_token(f"emir/lab/consoles/flood-{counts[0]}.watch")
            token.undeclare()
            counts[0] += 1
            for _ in range(10):
                session.put("emir/lab/robots/e00/command", payload)
                counts[1] += 1

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    sys.stdin.read()
    done.set()
    thread.join(5.0)
    print(json.dumps({"flood": counts}), flush=True)
    session.close()


def main(endpoint: str, flooding: bool = False) -> None:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)
    if flooding:
        flood(session)
        return
    counts: dict[str, int] = {}
    late_ms: dict[str, list[float]] = {}

    def on_sample(sample) -> None:
        now = time.monotonic()
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        counts[kind] = counts.get(kind, 0) + 1
        stamp = json.loads(bytes(sample.payload)).get("t_s" if kind == "formation" else "t")
        if kind in ("telemetry", "formation") and isinstance(stamp, int | float):
            late_ms.setdefault(kind, []).append(1000.0 * (now - stamp))

    subscriber = session.declare_subscriber("emir/**", on_sample)
    sys.stdin.read()
    report = {}
    for kind, count in counts.items():
        values = late_ms.get(kind, [])
        report[kind] = [
            count,
            quantile(values, 0.5),
            quantile(values, 0.99),
            max(values, default=math.nan),
        ]
    print(json.dumps(report), flush=True)
    subscriber.undeclare()
    session.close()


if __name__ == "__main__":
    main(sys.argv[1], flooding="--flood" in sys.argv[2:])

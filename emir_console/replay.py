"""Reading a recorded run back: its figures, computed as a live run computes them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from emir_console.formation import FormationMode
from emir_console.metrics import FollowerMetrics
from emir_console.protocol import PacketError, Telemetry, decode_packet
from emir_console.record import LogError, read_log


def summarise_log(path: str | Path) -> dict[str, Any]:
    """The figures of a logged run: per follower, from its telemetry (and truth, if any)."""
    records = read_log(path)
    header = next(records, None)
    if header is None or header.get("type") != "header":
        raise LogError(f"{str(path)!r}: no header line; not an emir-console log")
    robots = [str(r) for r in header.get("robots", [])]
    followers = {name: FollowerMetrics(name) for name in robots[1:]}
    formation = FormationMode.OFF
    broken = None
    steps = 0
    events = 0
    first_t = last_t = None
    ended = False
    for number, record in enumerate(records, start=2):
        kind = record["type"]
        t = record.get("t")
        if kind in ("step", "telemetry") and isinstance(t, int | float):
            first_t = t if first_t is None else first_t
            last_t = t
        if kind == "step":
            steps += 1
            try:
                formation = FormationMode(record.get("formation", "off"))
            except ValueError:
                raise LogError(
                    f"{path}:{number}: unknown formation {record.get('formation')!r}"
                ) from None
            broken = record.get("broken")
        elif kind == "telemetry":
            metrics = followers.get(record.get("robot"))
            if metrics is None or formation is FormationMode.OFF or broken:
                continue
            try:
                frame = decode_packet(record["raw"], verify_checksum=False)
            except (KeyError, PacketError) as exc:
                raise LogError(f"{path}:{number}: unreadable telemetry: {exc}") from None
            if isinstance(frame, Telemetry):
                metrics.add_telemetry(frame, formation)
        elif kind == "truth":
            metrics = followers.get(record.get("robot"))
            if metrics is not None:
                try:
                    gap_cm, bearing_deg = float(record["gap_cm"]), float(record["bearing_deg"])
                except (KeyError, TypeError, ValueError):
                    raise LogError(
                        f"{path}:{number}: a truth record needs numbers gap_cm and bearing_deg"
                    ) from None
                metrics.add_truth(gap_cm, bearing_deg, bool(record.get("visible", True)))
        elif kind == "event":
            events += 1
        elif kind == "end":
            ended = True
    return {
        "log": str(path),
        "source": header.get("source"),
        "robots": robots,
        "config": header.get("config", {}),
        "duration_s": None if first_t is None else round(last_t - first_t, 3),
        "steps": steps,
        "events": events,
        "complete": ended,
        "followers": {name: m.summary() for name, m in followers.items()},
    }

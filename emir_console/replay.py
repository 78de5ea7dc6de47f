"""Reading a recorded run back: its figures, computed as a live run computes them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from emir_console.formation import FormationMode
from emir_console.metrics import RunFigures, TruthSample, moving_robots
from emir_console.protocol import PacketError, Telemetry, decode_packet
from emir_console.record import LogError, header_calibration, header_flip_rotation, read_log


def summarise_log(path: str | Path) -> dict[str, Any]:
    """The figures of a logged run: per follower, from its telemetry (and truth, if any)."""
    records = read_log(path)
    header = next(records, None)
    if header is None or header.get("type") != "header":
        raise LogError(f"{str(path)!r}: no header line; not an emir-console log")
    robots = [str(r) for r in header.get("robots", [])]
    figures = RunFigures(
        robots,
        header_calibration(header, path),
        flip_rotation=header_flip_rotation(header, path),
    )
    formation = FormationMode.OFF
    broken = None
    moving: frozenset[str] = frozenset()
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
            moving = moving_robots(record)
        elif kind == "telemetry":
            robot = str(record.get("robot"))
            if robot not in figures.robots:
                continue
            try:
                frame = decode_packet(record["raw"], verify_checksum=False)
            except (KeyError, PacketError) as exc:
                raise LogError(f"{path}:{number}: unreadable telemetry: {exc}") from None
            if isinstance(frame, Telemetry):
                figures.add_status(robot, frame, formation, bool(broken), robot in moving)
        elif kind == "truth":
            robot = str(record.get("robot"))
            if robot in figures.followers:
                try:
                    truth = _truth(record)
                except (KeyError, TypeError, ValueError):
                    raise LogError(
                        f"{path}:{number}: a truth record needs numbers gap_cm and bearing_deg"
                    ) from None
                figures.add_truth(robot, truth)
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
        "followers": figures.summary(),
    }


def _truth(record: dict[str, Any]) -> TruthSample:
    """A logged ``truth`` record (older logs lack the last three fields)."""

    def optional(key: str) -> float | None:
        value = record.get(key)
        return None if value is None else float(value)

    on_plate = record.get("on_plate")
    return TruthSample(
        gap_cm=float(record["gap_cm"]),
        bearing_deg=float(record["bearing_deg"]),
        visible=bool(record.get("visible", True)),
        heading_error_deg=optional("heading_error_deg"),
        pair_on_plate=None if on_plate is None else bool(on_plate),
        axis_gap_cm=optional("axis_gap_cm"),
    )

"""A run log as CSV files, one per record type, for spreadsheets and pandas.

``emir-console export LOG --csv DIR`` writes, each with a header row and the
unit in every column name that has one:

* ``telemetry.csv`` — every status packet, with a ``robot`` column;
* ``commands.csv`` — per step and robot, what was sent and what was asked for;
* ``terms.csv`` — per step and follower, the formation controller's terms;
* ``steps.csv`` — per step, the formation, the stick and the loop's timing;
* ``events.csv`` — what the operator was told;
* ``truth.csv`` and ``poses.csv`` — simulated runs only: ground truth.

Empty cells are values the log holds as null (a stop has no speed; the
30-digit status packet has no path counter).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from emir_console.lab.mcap_log import pair, step_messages
from emir_console.record import LogError

RANGERS = ("aa", "bb", "cc", "dd", "ee", "ff")
_PID = ("error", "p", "i", "d", "output")

COLUMNS: dict[str, tuple[str, ...]] = {
    "telemetry": (
        "t_s",
        "robot",
        *(f"{r}_cm" for r in RANGERS),
        "battery_v",
        "speed_pct",
        "rotation_pct",
        "pwm_left_pct",
        "pwm_right_pct",
        "mode",
        "digital_inputs",
        "azimuth_deg",
        "path_cm",
        "angle_deg",
        "raw",
    ),
    "commands": (
        "t_s",
        "robot",
        "command",
        "speed_pct",
        "rotation_pct",
        "requested_speed_pct",
        "requested_rotation_pct",
        "sent",
        "guard",
    ),
    "terms": (
        "t_s",
        "follower",
        "formation",
        "controller",
        "state",
        "reason",
        "gap_cm",
        "relative_heading_deg",
        "distance_error_cm",
        *(f"distance_{k}_pct" for k in _PID[1:]),
        "angle_error_deg",
        *(f"angle_{k}_pct" for k in _PID[1:]),
    ),
    "steps": (
        "t_s",
        "seq",
        "formation",
        "controller",
        "broken",
        "armed",
        "joystick_x_pct",
        "joystick_y_pct",
        "leader_request_speed_pct",
        "leader_request_rotation_pct",
        "governor",
        "period_s",
        "jitter_s",
    ),
    "events": ("t_s", "level", "message"),
    "truth": (
        "t_s",
        "robot",
        "gap_cm",
        "bearing_deg",
        "visible",
        "heading_error_deg",
        "on_plate",
        "axis_gap_cm",
    ),
    "poses": ("t_s", "robot", "x_cm", "y_cm", "heading_deg"),
}
ALWAYS = tuple(COLUMNS)
"""Every file is written, a header row alone where the log has no such records (a real
robots' run has no truth): a script finds every file, and an export into a folder used
before leaves nothing of the earlier run."""


def _rows(record: dict[str, Any]) -> Iterable[tuple[str, list[Any]]]:
    kind, t = record.get("type"), record.get("t")
    if kind == "telemetry":
        distances = list(record.get("distances_cm") or [None] * 6)
        left, right = pair(record.get("pwm_pct"))
        yield (
            "telemetry",
            [
                t,
                record.get("robot"),
                *distances[:6],
                record.get("battery_v"),
                record.get("speed_pct"),
                record.get("rotation_pct"),
                left,
                right,
                record.get("mode"),
                record.get("digital_inputs"),
                record.get("azimuth_deg"),
                record.get("path_cm"),
                record.get("angle_deg"),
                record.get("raw"),
            ],
        )
    elif kind == "step":
        x, y = pair(record.get("joystick"))
        speed, rotation = pair(record.get("leader_request"))
        yield (
            "steps",
            [
                t,
                record.get("seq"),
                record.get("formation"),
                record.get("controller"),
                record.get("broken"),
                record.get("armed"),
                x,
                y,
                speed,
                rotation,
                "; ".join(record.get("governor") or []),
                record.get("period_s"),
                record.get("jitter_s"),
            ],
        )
        for topic, _schema, message in step_messages(record):
            if topic.endswith("/command"):
                yield (
                    "commands",
                    [
                        t,
                        *(message[k] for k in COLUMNS["commands"][1:-1]),
                        "; ".join(message["guard"]),
                    ],
                )
            elif topic.endswith("/terms"):
                distance, angle = message["distance"], message["angle"]
                yield (
                    "terms",
                    [
                        t,
                        *(message[k] for k in COLUMNS["terms"][1:8]),
                        *(distance.get(k) for k in _PID),
                        *(angle.get(k) for k in _PID),
                    ],
                )
    elif kind == "event":
        yield "events", [t, record.get("level"), record.get("message")]
    elif kind == "truth":
        yield "truth", [t, *(record.get(k) for k in COLUMNS["truth"][1:])]
    elif kind == "pose":
        yield "poses", [t, *(record.get(k) for k in COLUMNS["poses"][1:])]


def write_csv(records: Iterable[dict[str, Any]], out_dir: str | Path) -> dict[str, int]:
    """Write the records' CSV files into ``out_dir``; returns data rows per file."""
    records = iter(records)
    header = next(records, None)
    if header is None or header.get("type") != "header":
        raise LogError("the log has no header record")
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"cannot write CSV files into {str(out_dir)!r}: {exc.strerror}") from None
    handles: dict[str, Any] = {}
    writers: dict[str, Any] = {}
    counts: dict[str, int] = {}

    def writer(name: str):
        if name not in writers:
            handle = (out_dir / f"{name}.csv").open("w", encoding="utf-8", newline="")
            handles[name] = handle
            writers[name] = csv.writer(handle)
            writers[name].writerow(COLUMNS[name])
            counts[name] = 0
        return writers[name]

    try:
        for name in ALWAYS:
            writer(name)
        for record in records:
            for name, row in _rows(record):
                writer(name).writerow(["" if v is None else v for v in row])
                counts[name] += 1
    finally:
        for handle in handles.values():
            handle.close()
    return counts

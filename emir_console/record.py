"""Run logs: JSON Lines of telemetry, commands, controller terms and events.

Schema ``emir-console-log/1`` (docs/log-format.md). One JSON object per line,
each with ``type`` and ``t`` (seconds on the run's clock):

* ``header`` — ``schema``, ``started`` (ISO time), ``robots`` (leader first), ``source``
  (``simulated`` or ``serial``), ``config``.
* ``telemetry`` — ``robot``, ``raw`` (the packet as received) and every decoded field.
* ``step`` — one control step: ``formation``, ``controller``, ``broken``, ``armed``,
  ``joystick`` [x, y] or null, ``commands`` {robot: [v, r] or null for stop},
  ``sent`` {robot: bool}, ``terms`` {follower: …}, ``period_s``, ``jitter_s``.
* ``event`` — ``level``, ``message``.
* ``truth`` — simulator ground truth per follower: ``robot``, ``gap_cm``, ``bearing_deg``,
  ``visible`` (a ranger of the pair truly sees the leader within 65 cm).
* ``pose`` — simulator ground truth per robot: ``robot``, ``x_cm``, ``y_cm``,
  ``heading_deg`` (the arena's frame; heading 0 = +x, counter-clockwise positive).
* ``end`` — ``reason``.

The file is flushed after every control step, so a crash loses at most one
step (well under the one second the product promises).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from emir_console.calibration import CalibrationError, RobotCalibration, calibration_from_table
from emir_console.control import LoopSnapshot
from emir_console.formation import ControlTerms
from emir_console.metrics import TruthSample
from emir_console.protocol import Frame, Telemetry

SCHEMA = "emir-console-log/1"


class LogError(ValueError):
    """A log that cannot be read; the message names the file and line."""


def telemetry_record(robot: str, t_s: float, t: Telemetry) -> dict[str, Any]:
    return {
        "type": "telemetry",
        "t": round(t_s, 4),
        "robot": robot,
        "raw": t.raw.decode("ascii", "replace"),
        "distances_cm": list(t.distances_cm),
        "battery_v": t.battery_v,
        "speed_pct": t.speed_pct,
        "rotation_pct": t.rotation_pct,
        "pwm_pct": [t.left_pwm_pct, t.right_pwm_pct],
        "mode": int(t.mode),
        "digital_inputs": t.digital_inputs,
        "azimuth_deg": t.azimuth_deg,
        "path_cm": t.path_cm,
        "angle_deg": t.angle_deg,
    }


def terms_record(terms: ControlTerms) -> dict[str, Any]:
    return {
        "gap_cm": terms.gap_cm,
        "relative_heading_deg": terms.relative_heading_deg,
        "state": str(terms.state),
        "reason": terms.reason,
        "distance": dataclasses.asdict(terms.distance),
        "angle": dataclasses.asdict(terms.angle),
    }


def step_record(s: LoopSnapshot) -> dict[str, Any]:
    return {
        "type": "step",
        "t": round(s.t_s, 4),
        "seq": s.seq,
        "formation": str(s.formation),
        "controller": s.controller,
        "broken": s.broken,
        "armed": s.armed,
        "joystick": None if s.joystick is None else [s.joystick.x, s.joystick.y],
        "commands": {r.name: None if r.command is None else list(r.command) for r in s.robots},
        # Before the guard (a follower: its controller's; the leader: the governor's).
        "requested": {r.name: None if r.requested is None else list(r.requested) for r in s.robots},
        "guard": {r.name: list(r.guard) for r in s.robots if r.guard},
        "shaped": {r.name: r.shaped for r in s.robots if r.shaped},
        "leader_request": list(s.leader_request),
        "governor": list(s.governor),
        "sent": {r.name: r.sent for r in s.robots},
        "terms": {r.name: terms_record(r.terms) for r in s.robots if r.terms is not None},
        "period_s": s.period_s,
        "jitter_s": s.jitter_s,
    }


class Recorder:
    """Writes a run log; thread-safe (telemetry comes from reader threads)."""

    def __init__(self, path: str | Path, robots: list[str], *, source: str, config: dict) -> None:
        self.path = Path(path)
        try:
            self._file: IO[str] | None = self.path.open("w", encoding="utf-8")
        except OSError as exc:
            raise LogError(f"cannot write log {str(self.path)!r}: {exc.strerror or exc}") from None
        self._lock = threading.Lock()
        self._events_seen = 0
        self._last_t = 0.0
        self.lines = 0
        self._write(
            {
                "type": "header",
                "t": 0.0,
                "schema": SCHEMA,
                "started": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                "robots": robots,
                "source": source,
                "config": config,
            },
            flush=True,
        )

    def _write(self, record: dict[str, Any], flush: bool = False) -> None:
        line = json.dumps(record, separators=(",", ":"), allow_nan=False, default=str)
        with self._lock:
            if self._file is None:
                return
            self._file.write(line + "\n")
            self.lines += 1
            self._last_t = max(self._last_t, record.get("t") or 0.0)
            if flush:
                self._file.flush()

    def frame_listener(self, robot: str):
        """A link listener that logs every status packet of ``robot``."""

        def listen(frame: Frame, t_s: float) -> None:
            if isinstance(frame, Telemetry):
                self._write(telemetry_record(robot, t_s, frame))

        return listen

    def on_snapshot(self, snapshot: LoopSnapshot) -> None:
        """A control-loop listener: logs the step and any new events, then flushes."""
        for event in snapshot.events:
            if event.seq > self._events_seen:
                self._write(
                    {
                        "type": "event",
                        "t": round(event.t_s, 4),
                        "level": event.level,
                        "message": event.message,
                    }
                )
                self._events_seen = event.seq
        self._write(json_safe(step_record(snapshot)), flush=True)

    def truth(self, t_s: float, robot: str, truth: TruthSample) -> None:
        self._write({"type": "truth", "t": round(t_s, 4), "robot": robot, **truth.record()})

    def pose(self, t_s: float, robot: str, x_cm: float, y_cm: float, heading_deg: float) -> None:
        self._write(
            {
                "type": "pose",
                "t": round(t_s, 4),
                "robot": robot,
                "x_cm": round(x_cm, 2),
                "y_cm": round(y_cm, 2),
                "heading_deg": round((heading_deg + 180.0) % 360.0 - 180.0, 2),
            }
        )

    def close(self, reason: str = "end of run") -> None:
        self._write({"type": "end", "t": self._last_t, "reason": reason}, flush=True)
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


def json_safe(record: dict[str, Any]) -> dict[str, Any]:
    """JSON has no NaN/inf: replace them with None, recursively."""

    def clean(value: Any) -> Any:
        if isinstance(value, float) and (value != value or value in (float("inf"), float("-inf"))):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    return clean(record)


def read_log(path: str | Path) -> Iterator[dict[str, Any]]:
    """The records of a log, in order; a truncated last line (a crash) is skipped.

    Raises :class:`LogError` naming the file and line for anything else. An MCAP
    export of a log (``emir-console export --mcap``) reads back as the log's records.
    """
    path = Path(path)
    from emir_console.lab.mcap_log import is_mcap, read_mcap

    if is_mcap(path):
        yield from read_mcap(path)
        return
    try:
        handle = path.open(encoding="utf-8")
    except OSError as exc:
        raise LogError(f"cannot read log {str(path)!r}: {exc.strerror or exc}") from None
    with handle:
        try:
            lines = handle.read().splitlines()
        except UnicodeDecodeError:
            raise LogError(f"{str(path)!r} is not a text log (not UTF-8)") from None
    if not any(line.strip() for line in lines):
        raise LogError(f"{str(path)!r} is empty; expected an emir-console log")
    header_seen = False
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if not header_seen:
                raise LogError(
                    f"{path!s}:{number}: not an emir-console log (expected a JSON header"
                    f" with schema {SCHEMA!r})"
                ) from None
            if number == len(lines):
                return  # the run was cut off mid-line: everything before is intact
            raise LogError(f"{path!s}:{number}: not a JSON object") from None
        if not header_seen and (not isinstance(record, dict) or record.get("schema") != SCHEMA):
            raise LogError(
                f"{path!s}:{number}: not an emir-console log (expected schema {SCHEMA!r})"
            )
        header_seen = True
        if not isinstance(record, dict) or "type" not in record:
            raise LogError(f"{path!s}:{number}: a record needs a 'type'")
        yield record


def read_header(records: Iterator[dict[str, Any]], path: str | Path) -> tuple[dict, list[str]]:
    """The first record of ``records`` (from :func:`read_log`), which must be a header
    naming the robots: (the header, the robots, leader first)."""
    header = next(records, None)
    if header is None or header.get("type") != "header":
        raise LogError(f"{str(path)!r}: no header line; not an emir-console log")
    robots = [str(r) for r in header.get("robots", [])]
    if not robots:
        raise LogError(f"{path}:1: the header names no robots")
    return header, robots


POSE_FIELDS = ("x_cm", "y_cm", "heading_deg")


def pose_is_complete(record: dict[str, Any]) -> bool:
    """A ``pose`` record with a finite number in each of its fields (one read back from a
    hand-edited log, or with a JSON null where the simulator had NaN, may lack one)."""
    return all(
        isinstance(value := record.get(k), int | float) and math.isfinite(value)
        for k in POSE_FIELDS
    )


def header_flip_rotation(header: dict[str, Any], path: str | Path) -> tuple[str, ...]:
    """The robots whose rotation (and azimuth) the logged run turned back."""
    names = (header.get("config") or {}).get("flip_rotation") or []
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise LogError(f"{path}:1: the header's flip_rotation must be a list of robot names")
    return tuple(names)


def header_calibration(header: dict[str, Any], path: str | Path) -> dict[str, RobotCalibration]:
    """The ranger calibration a logged run used (its header's config), validated."""
    tables = (header.get("config") or {}).get("calibration") or {}
    if not isinstance(tables, dict):
        raise LogError(f"{path}:1: the header's calibration must be a table per robot")
    try:
        return {
            str(robot): calibration_from_table(table, f"{path}:1: calibration.{robot}")
            for robot, table in tables.items()
        }
    except CalibrationError as exc:
        raise LogError(str(exc)) from None

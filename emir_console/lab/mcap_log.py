"""A run log as MCAP, for Foxglove and PlotJuggler, and back.

``emir-console export LOG --mcap OUT`` writes one channel per record stream,
JSON messages, each channel with a JSON Schema (PlotJuggler skips channels
without one):

======================================  ======================  ==============================
topic                                   schema                  message
======================================  ======================  ==============================
``/robots/<robot>/telemetry``           emir_console.Telemetry  the log's telemetry record
``/robots/<robot>/command``             emir_console.Command    per step: what was sent
``/formation/<follower>/terms``         emir_console.Terms      per step: the controller's terms
``/joystick``                           emir_console.Joystick   per step, while a stick drives
``/loop/step``                          emir_console.Step       the log's step record, whole
``/events``                             foxglove.Log            what the operator was told
``/truth/<robot>/pose``                 foxglove.PoseInFrame    simulated runs: the true pose
``/truth/<follower>/formation``         emir_console.Truth      simulated runs: the true figures
======================================  ======================  ==============================

Log times are the run's clock laid on the header's start time (UTC), so
Foxglove shows when the run happened. The header and the end reason travel as
MCAP metadata. :func:`read_mcap` gives back the log's records in their order,
so ``replay`` and ``report`` read an export as they read the log.

The recording itself stays JSON Lines, flushed every step: a run killed with
SIGKILL leaves a log that loads up to its last step, and exporting it then gives
a complete MCAP. The export writes to a temporary file and renames it, so a
killed export leaves no half file under the name asked for.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.lab import ExtraMissing, require
from emir_console.record import LogError, json_safe, pose_is_complete

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # JSON messages with JSON Schemas: no ROS profile
HEADER_METADATA = "emir-console-log"
END_METADATA = "emir-console-end"
ARENA_FRAME = "arena"

_NUMBER = {"type": "number"}
_NULLABLE_NUMBER = {"type": ["number", "null"]}
_STRING = {"type": "string"}
_PID = {
    "type": "object",
    "properties": {k: _NUMBER for k in ("error", "p", "i", "d", "output")},
}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_VECTOR3 = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {k: _NUMBER for k in "xyz"},
    "required": list("xyz"),
}
_QUATERNION = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {k: _NUMBER for k in "xyzw"},
    "required": list("xyzw"),
}


def _object(
    title: str, description: str, properties: dict[str, Any], required: list[str] | None = None
) -> dict[str, Any]:
    schema = {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
    }
    if required:
        schema["required"] = required
    return schema


SCHEMAS: dict[str, dict[str, Any]] = {
    "emir_console.Telemetry": _object(
        "emir_console.Telemetry",
        "One decoded status packet (docs/log-format.md, telemetry)",
        {
            "t": _NUMBER,
            "robot": _STRING,
            "raw": _STRING,
            "distances_cm": {"type": "array", "items": _NUMBER, "minItems": 6, "maxItems": 6},
            "battery_v": _NUMBER,
            "speed_pct": _NUMBER,
            "rotation_pct": _NUMBER,
            "pwm_pct": {"type": "array", "items": _NUMBER},
            "mode": {"type": "integer"},
            "digital_inputs": {"type": "integer"},
            "azimuth_deg": _NULLABLE_NUMBER,
            "path_cm": _NULLABLE_NUMBER,
            "angle_deg": _NULLABLE_NUMBER,
        },
    ),
    "emir_console.Command": _object(
        "emir_console.Command",
        "A robot's command at one control step: move (speed, rotation) or stop",
        {
            "t": _NUMBER,
            "robot": _STRING,
            "command": {"type": "string", "enum": ["move", "stop", "none"]},
            "speed_pct": _NULLABLE_NUMBER,
            "rotation_pct": _NULLABLE_NUMBER,
            "requested_speed_pct": _NULLABLE_NUMBER,
            "requested_rotation_pct": _NULLABLE_NUMBER,
            "sent": {"type": "boolean"},
            "guard": {"type": "array", "items": _STRING},
        },
    ),
    "emir_console.Terms": _object(
        "emir_console.Terms",
        "A follower's formation controller at one control step",
        {
            "t": _NUMBER,
            "follower": _STRING,
            "formation": _STRING,
            "controller": _STRING,
            "state": _STRING,
            "reason": _STRING,
            "gap_cm": _NULLABLE_NUMBER,
            "relative_heading_deg": _NULLABLE_NUMBER,
            "distance": _PID,
            "angle": _PID,
        },
    ),
    "emir_console.Joystick": _object(
        "emir_console.Joystick",
        "The leader's stick at one control step, -100..100: y speed, x turn (+ = left)",
        {"t": _NUMBER, "x": _NUMBER, "y": _NUMBER},
    ),
    "emir_console.Step": _object(
        "emir_console.Step",
        "One control step, as in the log (docs/log-format.md, step)",
        {
            "t": _NUMBER,
            "seq": {"type": "integer"},
            "formation": _STRING,
            "controller": _STRING,
            "period_s": _NULLABLE_NUMBER,
            "jitter_s": _NULLABLE_NUMBER,
            "commands": {"type": "object"},
            "terms": {"type": "object"},
        },
    ),
    "emir_console.Truth": _object(
        "emir_console.Truth",
        "Simulator ground truth for a follower (docs/log-format.md, truth)",
        {
            "t": _NUMBER,
            "robot": _STRING,
            "gap_cm": _NUMBER,
            "bearing_deg": _NUMBER,
            "visible": {"type": "boolean"},
            "heading_error_deg": _NULLABLE_NUMBER,
            "on_plate": {"type": ["boolean", "null"]},
            "axis_gap_cm": _NULLABLE_NUMBER,
        },
    ),
    "foxglove.Log": _object(
        "foxglove.Log",
        "A log message",  # the Foxglove SDK's schema, field for field
        {
            "timestamp": _TIME,
            "level": {
                "title": "foxglove.LogLevel",
                "oneOf": [
                    {"title": name, "const": value}
                    for value, name in enumerate(
                        ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
                    )
                ],
            },
            "message": _STRING,
            "name": _STRING,
            "file": _STRING,
            "line": {"type": "integer", "minimum": 0},
        },
        required=["timestamp", "level", "message", "name", "file", "line"],
    ),
    "foxglove.PoseInFrame": _object(
        "foxglove.PoseInFrame",
        "A timestamped pose for an object in a reference frame",
        {
            "timestamp": _TIME,
            "frame_id": _STRING,
            "pose": {
                "type": "object",
                "title": "foxglove.Pose",
                "properties": {"position": _VECTOR3, "orientation": _QUATERNION},
                "required": ["position", "orientation"],
            },
        },
        required=["timestamp", "frame_id", "pose"],
    ),
}

_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
_LEVEL_NAMES = {value: name for name, value in _LEVELS.items()} | {0: "unknown"}


@dataclass
class _Clock:
    """The run's clock (seconds) laid on the header's start time (ns since the epoch)."""

    start_ns: int
    t0_s: float

    def ns(self, t_s: float) -> int:
        return max(0, self.start_ns + round((t_s - self.t0_s) * 1e9))

    def stamp(self, t_s: float) -> dict[str, int]:
        sec, nsec = divmod(self.ns(t_s), 1_000_000_000)
        return {"sec": sec, "nsec": nsec}

    def seconds(self, ns: int) -> float:
        return round(self.t0_s + (ns - self.start_ns) / 1e9, 4)


def _start_ns(header: dict[str, Any]) -> int:
    try:
        started = dt.datetime.fromisoformat(str(header.get("started")))
    except ValueError:
        return 0
    if started.tzinfo is None:
        started = started.replace(tzinfo=dt.UTC)
    return round(started.timestamp() * 1e9)


@dataclass
class _Channels:
    writer: Any
    schema_ids: dict[str, int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, topic: str, schema: str, t_ns: int, message: dict[str, Any], seq: int) -> None:
        channel = self.channel_ids.get(topic)
        if channel is None:
            schema_id = self.schema_ids.get(schema)
            if schema_id is None:
                schema_id = self.writer.register_schema(
                    name=schema,
                    encoding="jsonschema",
                    data=json.dumps(SCHEMAS[schema]).encode(),
                )
                self.schema_ids[schema] = schema_id
            channel = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
            self.channel_ids[topic] = channel
        # JSON has no NaN: a log read back may hold one where a robot sent garbage.
        data = json.dumps(json_safe(message), separators=(",", ":"), allow_nan=False).encode()
        self.writer.add_message(
            channel_id=channel, log_time=t_ns, publish_time=t_ns, data=data, sequence=seq
        )
        self.counts[topic] = self.counts.get(topic, 0) + 1


def pair(value: Any) -> tuple[Any, Any]:
    """A logged [a, b] (a command, the stick, PWM) as two values; (None, None) if absent."""
    if isinstance(value, list | tuple) and len(value) == 2:
        return value[0], value[1]
    return None, None


def step_messages(step: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(topic, schema, message) for a step record's commands, terms and joystick."""
    t = step.get("t")
    requested = step.get("requested") or {}
    guard = step.get("guard") or {}
    sent = step.get("sent") or {}
    for robot, command in (step.get("commands") or {}).items():
        speed, rotation = pair(command)
        want_speed, want_rotation = pair(requested.get(robot))
        yield (
            f"/robots/{robot}/command",
            "emir_console.Command",
            {
                "t": t,
                "robot": robot,
                "command": "stop" if command is None else "move",
                "speed_pct": speed,
                "rotation_pct": rotation,
                "requested_speed_pct": want_speed,
                "requested_rotation_pct": want_rotation,
                "sent": bool(sent.get(robot, False)),
                "guard": [str(s) for s in guard.get(robot, [])],
            },
        )
    for follower, terms in (step.get("terms") or {}).items():
        yield (
            f"/formation/{follower}/terms",
            "emir_console.Terms",
            {
                "t": t,
                "follower": follower,
                "formation": step.get("formation"),
                "controller": step.get("controller"),
                "state": terms.get("state"),
                "reason": terms.get("reason", ""),
                "gap_cm": terms.get("gap_cm"),
                "relative_heading_deg": terms.get("relative_heading_deg", terms.get("bearing_deg")),
                "distance": terms.get("distance") or {},
                "angle": terms.get("angle") or {},
            },
        )
    x, y = pair(step.get("joystick"))
    if x is not None and y is not None:
        yield "/joystick", "emir_console.Joystick", {"t": t, "x": x, "y": y}


def _quaternion_z(heading_deg: float) -> dict[str, float]:
    half = math.radians(heading_deg) / 2
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


def write_mcap(records: Iterable[dict[str, Any]], out: str | Path) -> dict[str, int]:
    """Write a log's records (header first) to ``out``; returns messages per topic."""
    mcap_writer = require("mcap.writer", "export --mcap")
    records = iter(records)
    header = next(records, None)
    if header is None or header.get("type") != "header":
        raise LogError("the log has no header record")
    out = Path(out)
    tmp = out.with_name(out.name + ".part")
    clock: _Clock | None = None  # set on the first timed record: the run's t = 0 in MCAP
    end_reason: str | None = None
    try:
        stream_cm = tmp.open("wb")
    except OSError as exc:
        raise LogError(
            f"cannot write {str(out)!r}: {exc.strerror or exc} (does its folder exist?)"
        ) from None
    try:
        with stream_cm as stream:
            writer = mcap_writer.Writer(stream)
            writer.start(profile=PROFILE, library="emir-console")
            channels = _Channels(writer)
            for seq, record in enumerate(records, start=1):
                kind, t = record.get("type"), record.get("t")
                if kind == "end":
                    end_reason = str(record.get("reason", ""))
                    continue
                if not isinstance(t, int | float):
                    continue
                if clock is None:
                    clock = _Clock(_start_ns(header), float(t))
                t_ns = clock.ns(t)
                message = {k: v for k, v in record.items() if k != "type"}
                if kind == "telemetry":
                    topic = f"/robots/{record.get('robot')}/telemetry"
                    channels.add(topic, "emir_console.Telemetry", t_ns, message, seq)
                elif kind == "step":
                    channels.add("/loop/step", "emir_console.Step", t_ns, message, seq)
                    for topic, schema, part in step_messages(record):
                        channels.add(topic, schema, t_ns, part, seq)
                elif kind == "event":
                    log = {
                        "timestamp": clock.stamp(t),
                        "level": _LEVELS.get(str(record.get("level")), 0),
                        "message": str(record.get("message") or ""),
                        "name": "emir-console",
                        "file": "",
                        "line": 0,
                    }
                    channels.add("/events", "foxglove.Log", t_ns, log, seq)
                elif kind == "truth":
                    topic = f"/truth/{record.get('robot')}/formation"
                    channels.add(topic, "emir_console.Truth", t_ns, message, seq)
                elif kind == "pose" and pose_is_complete(record):
                    pose = {
                        "timestamp": clock.stamp(t),
                        "frame_id": ARENA_FRAME,
                        "pose": {
                            "position": {
                                "x": float(record["x_cm"]) / 100,
                                "y": float(record["y_cm"]) / 100,
                                "z": 0.0,
                            },
                            "orientation": _quaternion_z(float(record["heading_deg"])),
                        },
                    }
                    topic = f"/truth/{record.get('robot')}/pose"
                    channels.add(topic, "foxglove.PoseInFrame", t_ns, pose, seq)
            clock = clock or _Clock(_start_ns(header), 0.0)
            writer.add_metadata(
                HEADER_METADATA,
                {
                    "header": json.dumps(header, separators=(",", ":")),
                    "start_ns": str(clock.start_ns),
                    "t0_s": repr(clock.t0_s),
                },
            )
            if end_reason is not None:
                writer.add_metadata(END_METADATA, {"reason": end_reason})
            writer.finish()
        try:
            os.replace(tmp, out)
        except OSError as exc:
            raise LogError(f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return channels.counts


def is_mcap(path: str | Path) -> bool:
    try:
        with Path(path).open("rb") as handle:
            return handle.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def read_mcap(path: str | Path) -> Iterator[dict[str, Any]]:
    """The log records an export holds, header first, in the log's order."""
    try:
        reader_module = require("mcap.reader", "reading an MCAP run")
        exceptions = require("mcap.exceptions", "reading an MCAP run")
    except ExtraMissing as exc:
        raise LogError(str(exc)) from None
    path = Path(path)
    try:
        with path.open("rb") as stream:
            reader = reader_module.make_reader(stream)
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            # The export writes in the log's order (sequence = the record's number).
            found = [
                (message.sequence, channel.topic, message)
                for _schema, channel, message in reader.iter_messages(log_time_order=False)
            ]
    except OSError as exc:
        raise LogError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except (exceptions.McapError, ValueError, EOFError) as exc:
        raise LogError(f"{str(path)!r}: not a readable MCAP file ({exc})") from None
    meta = metadata.get(HEADER_METADATA)
    if meta is None:
        raise LogError(
            f"{str(path)!r}: an MCAP file without the {HEADER_METADATA!r} metadata;"
            " only files written by 'emir-console export --mcap' can be read back"
        )
    header = json.loads(meta["header"])
    header["type"] = "header"
    clock = _Clock(int(meta.get("start_ns", 0)), float(meta.get("t0_s", 0.0)))
    yield header
    found.sort(key=lambda item: item[0])
    for _seq, topic, message in found:
        record = _record(topic, json.loads(message.data), clock.seconds(message.log_time))
        if record is not None:
            yield record
    end = metadata.get(END_METADATA)
    if end is not None:
        last_t = clock.seconds(found[-1][2].log_time) if found else 0.0
        yield {"type": "end", "t": last_t, "reason": end.get("reason", "")}


def _record(topic: str, message: dict[str, Any], t_s: float) -> dict[str, Any] | None:
    parts = topic.strip("/").split("/")
    if parts[0] == "robots" and parts[-1] == "telemetry":
        return {"type": "telemetry", **message}
    if parts == ["loop", "step"]:
        return {"type": "step", **message}
    if parts == ["events"]:
        return {
            "type": "event",
            "t": t_s,
            "level": _LEVEL_NAMES.get(int(message.get("level", 0)), "info"),
            "message": message.get("message", ""),
        }
    if parts[0] == "truth" and parts[-1] == "formation":
        return {"type": "truth", **message}
    if parts[0] == "truth" and parts[-1] == "pose":
        pose = message["pose"]
        q = pose["orientation"]
        return {
            "type": "pose",
            "t": t_s,
            "robot": "/".join(parts[1:-1]),
            "x_cm": round(pose["position"]["x"] * 100, 2),
            "y_cm": round(pose["position"]["y"] * 100, 2),
            "heading_deg": round(math.degrees(2 * math.atan2(q["z"], q["w"])), 2),
        }
    return None  # the per-step views (commands, terms, joystick) are in /loop/step

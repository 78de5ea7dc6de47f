"""The bus's contract: key expressions and JSON payloads (docs/bus.md).

Pure: no Zenoh, no I/O, no clock. The driving console encodes with these
functions, ``watch`` decodes with them, and the tests hold both sides to
the same contract. A loop snapshot travels as JSON with its own field
names (cattrs unstructures the frozen dataclasses of snapshot.py and
structures them back), so a watcher draws exactly what the driver drew.
"""

from __future__ import annotations

import functools
import json
import math
import re
from dataclasses import dataclass, replace
from typing import Any

from emir_console.protocol import CommandPacket, Telemetry
from emir_console.snapshot import Event, LoopSnapshot

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the driving console listens and ``watch`` connects: loopback only."""
DEFAULT_FLEET = "lab"
FLEET_NAME_RULE = "a lowercase letter, then up to 31 lowercase letters, digits, '-' or '_'"
_FLEET = re.compile(r"[a-z][a-z0-9_-]{0,31}")
_ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/\S+")
SCHEMA = "emir-console-bus/1"
"""Every payload carries it, so a reader can refuse a contract it does not know."""


class BusError(ValueError):
    """A bus setting or payload that cannot be used; the message names the value and the fix."""


def fleet_name_problem(name: str) -> str | None:
    """Why ``name`` cannot be a fleet name (a key segment), or None."""
    if _FLEET.fullmatch(name):
        return None
    return f"fleet name {name!r} is not allowed: use {FLEET_NAME_RULE}"


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` is not a Zenoh endpoint such as tcp/127.0.0.1:7447, or None."""
    if _ENDPOINT.fullmatch(endpoint):
        return None
    return (
        f"bus endpoint {endpoint!r} is not a Zenoh endpoint: write it as"
        f" PROTOCOL/HOST:PORT, e.g. {DEFAULT_ENDPOINT}"
    )


@dataclass(frozen=True)
class BusKeys:
    """The key expressions of one fleet."""

    fleet: str = DEFAULT_FLEET

    def __post_init__(self) -> None:
        problem = fleet_name_problem(self.fleet)
        if problem:
            raise BusError(problem)

    @property
    def root(self) -> str:
        return f"emir/{self.fleet}"

    def telemetry(self, robot: str = "*") -> str:
        return f"{self.root}/robots/{robot}/telemetry"

    def command(self, robot: str = "*") -> str:
        return f"{self.root}/robots/{robot}/command"

    @property
    def formation(self) -> str:
        return f"{self.root}/formation"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    def console(self, console_id: str = "*") -> str:
        return f"{self.root}/consoles/{console_id}"

    @property
    def estop(self) -> str:
        return f"{self.root}/estop"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    def robot_of(self, key: str) -> str | None:
        """The robot named in a telemetry or command key (None for any other key)."""
        parts = str(key).split("/")
        if len(parts) == 5 and parts[:3] == ["emir", self.fleet, "robots"]:
            return parts[3]
        return None


# ---------------------------------------------------------------- encoding


FLEET_EXTRA_HINT = "the bus needs the fleet extra: pip install 'emir-console[fleet]'"


@functools.cache
def _converter():
    try:
        from cattrs.preconf.json import make_converter
    except ImportError:
        raise BusError(FLEET_EXTRA_HINT) from None
    converter = make_converter()
    # A raw packet is ASCII on the wire: keep it readable in the JSON.
    converter.register_unstructure_hook(bytes, lambda b: b.decode("ascii", "replace"))
    converter.register_structure_hook(bytes, lambda v, _: str(v).encode("ascii", "replace"))
    return converter


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: they travel as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _dumps(payload: dict[str, Any]) -> bytes:
    try:
        text = json.dumps(payload, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:  # a NaN or an infinity somewhere: rare, so walk only then
        text = json.dumps(_finite(payload), separators=(",", ":"), allow_nan=False, default=str)
    return text.encode("utf-8")


def _loads(data: bytes | str, what: str) -> dict[str, Any]:
    try:
        payload = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BusError(f"{what}: not JSON ({exc})") from None
    if not isinstance(payload, dict):
        raise BusError(f"{what}: expected a JSON object")
    if payload.get("schema") != SCHEMA:
        raise BusError(
            f"{what}: schema {payload.get('schema')!r}, expected {SCHEMA!r}"
            " (the driving console runs another version of emir-console)"
        )
    return payload


def telemetry_payload(robot: str, t_s: float, telemetry: Telemetry) -> bytes:
    """One decoded status packet: the log's telemetry record (docs/log-format.md)."""
    from emir_console.record import telemetry_record  # record.py imports the loop

    return _dumps({"schema": SCHEMA, **telemetry_record(robot, t_s, telemetry)})


def command_payload(robot: str, t_s: float, packet: CommandPacket) -> bytes:
    """One command sent to ``robot``: its name and its arguments in their units."""
    return _dumps(
        {
            "schema": SCHEMA,
            "type": "command",
            "t": round(t_s, 4),
            "robot": robot,
            "name": packet.name,
            "args": list(packet.args()),
            "raw": packet.raw.decode("ascii", "replace"),
        }
    )


def snapshot_payload(snapshot: LoopSnapshot) -> bytes:
    """One loop step, whole (without its events: they go to the events key)."""
    body = _converter().unstructure(replace(snapshot, events=()))
    # "mode": the formation mode under the contract's name (the snapshot's own field is
    # "formation"); a reader may use either.
    return _dumps({"schema": SCHEMA, "type": "formation", "mode": body["formation"], **body})


def decode_snapshot(data: bytes | str) -> LoopSnapshot:
    """A snapshot from :func:`snapshot_payload`; :class:`BusError` if it is not one."""
    payload = _loads(data, "formation payload")
    payload.pop("schema", None)
    payload.pop("type", None)
    payload.pop("mode", None)
    try:
        return _converter().structure(payload, LoopSnapshot)
    except Exception as exc:  # cattrs raises its own exception groups
        raise BusError(f"formation payload does not match the contract: {exc}") from None


def event_payload(event: Event, console_id: str) -> bytes:
    return _dumps(
        {
            "schema": SCHEMA,
            "type": "event",
            "t": round(event.t_s, 4),
            "seq": event.seq,
            "level": event.level,
            "message": event.message,
            "console": console_id,
        }
    )


def decode_event(data: bytes | str) -> Event:
    payload = _loads(data, "event payload")
    try:
        return Event(
            t_s=float(payload["t"]),
            level=str(payload["level"]),
            message=str(payload["message"]),
            seq=int(payload.get("seq", 0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise BusError(f"event payload lacks a field: {exc}") from None


@dataclass(frozen=True)
class ConsoleInfo:
    """What a console's liveliness token says about it (its key's last segment is the id)."""

    console_id: str
    drives: bool
    host: str = ""
    robots: tuple[str, ...] = ()


def console_id_problem(console_id: str) -> str | None:
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", console_id):
        return None
    return f"console id {console_id!r} must be letters, digits, '.', '-' or '_' (at most 64)"


def console_key_segment(info: ConsoleInfo) -> str:
    """The token's key segment: the id, then what it says (a token carries no payload).

    ``<id>.drives`` or ``<id>.watches``: a watcher learns both from the key alone.
    """
    return f"{info.console_id}.{'drives' if info.drives else 'watches'}"


def parse_console_key(key: str) -> ConsoleInfo | None:
    """The console a token's key names, or None if the key is not a console token."""
    last = str(key).rsplit("/", 1)[-1]
    console_id, _, role = last.rpartition(".")
    if role not in ("drives", "watches") or not console_id:
        return None
    return ConsoleInfo(console_id=console_id, drives=role == "drives")


def estop_payload(sender: str, reason: str = "e-stop") -> bytes:
    return _dumps({"schema": SCHEMA, "type": "estop", "sender": sender, "reason": reason})


def estop_sender(data: bytes | str) -> str:
    """Who put the e-stop: any put on the key stops the fleet, readable or not."""
    try:
        payload = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return "unknown sender (payload not JSON)"
    if isinstance(payload, dict) and payload.get("sender"):
        return str(payload["sender"])[:80]
    return "unknown sender"

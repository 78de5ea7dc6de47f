"""The eMIR serial protocol: command packets, status packets, and a frame parser.

Pure: no I/O, no threads, no clock. Every constant the robot's documentation
leaves open lives in :data:`DECISIONS` or in :class:`Scales`, so a field
correction is a one-line change (see ``docs/emir-robot.md`` in shared docs).

Command packet (console → robot), exactly 10 ASCII bytes::

    #  NN  AA  BB  CS  /

Status packet (robot → console): ``*`` + 30 or 34 hex digits + ``/``.
Checksum rule for both: the data bytes plus CS sum to 0 mod 256.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable
from dataclasses import dataclass, field

# --------------------------------------------------------------------------
# Constants and decisions (one table, so a field correction is one line)
# --------------------------------------------------------------------------

COMMAND_START = ord("#")
STATUS_START = ord("*")
END = ord("/")

COMMAND_HEX_DIGITS = 8
"""NN AA BB CS."""
STATUS_HEX_DIGITS_SHORT = 30
"""The manual's form: 14 data bytes + CS (ends after the azimuth ``kk``)."""
STATUS_HEX_DIGITS_LONG = 34
"""The host library's form: 16 data bytes + CS (adds path ``pp`` and angle ``ss``)."""

IR_MIN_CM = 10
"""Sharp GP2Y0A21YK0F: readings below this are unreliable (the curve folds back)."""
IR_MAX_CM = 80
"""Readings above this mean "nothing seen"."""

DECISIONS: dict[str, str] = {
    "checksum": "CS = (256 - (sum of data bytes mod 256)) mod 256, for commands and status alike",
    "0x11-0x13": "set min distance / max speed / max rotation use 0x11, 0x12, 0x13 with a correct"
    " checksum (the thesis library wrote 0B, 0C, 0D with a checksum for 11, 12, 13)",
    "battery": "uu is tenths of a volt (0x7E = 12.6 V); scale in Scales.battery_v_per_unit",
    "rotation sign": "left wheel = v - r, right wheel = v + r: positive r turns left (CCW)",
    "translate": "AA is the path in cm as a signed byte (negative drives backwards), BB the"
    " speed 0..100 %",
    "rotate": "AA is angle / 2 truncated toward zero as C does (-91 -> -45), BB the speed 0..100 %",
    "status length": "both the 30- and 34-digit status forms are accepted",
}


@dataclass(frozen=True, slots=True)
class Scales:
    """Scale factors for status fields the documentation gives only approximately."""

    battery_v_per_unit: float = 0.1
    """Volts per unit of ``uu``."""
    azimuth_deg_per_unit: float = 2.0
    """Degrees per unit of ``kk``."""
    path_cm_per_unit: float = 1.03
    """Centimetres per unit of the path counter ``pp``."""
    angle_deg_per_unit: float = 2.14
    """Degrees per unit of the angle counter ``ss``."""


DEFAULT_SCALES = Scales()


class Mode(enum.IntEnum):
    """The robot's work mode: the number of the command it is executing."""

    STOPPED = 0
    MOVE = 1
    TRANSLATE = 2
    ROTATE = 3

    @classmethod
    def _missing_(cls, value: object) -> Mode | None:
        # Firmware may report modes the manual does not list; keep the number.
        if isinstance(value, int) and 0 <= value <= 255:
            member = int.__new__(cls, value)
            member._name_ = f"MODE_{value:02X}"
            member._value_ = value
            return member
        return None

    @property
    def label(self) -> str:
        """Lower-case name for display, e.g. ``"move"``."""
        return self.name.lower()


class ProtocolError(ValueError):
    """A command argument or a packet that does not follow the protocol."""


class ArgumentError(ProtocolError):
    """A command argument outside its allowed range."""


# --------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ArgSpec:
    """One command argument: its name, unit, allowed range and byte encoding."""

    name: str
    low: int
    high: int
    unit: str = ""
    halved: bool = False
    """Sent as value / 2 truncated toward zero (rotate's angle)."""

    def encode(self, command: str, value: int) -> int:
        """The argument's byte, or :class:`ArgumentError` naming the value and range."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise ArgumentError(f"{command}: {self.name} must be a whole number, got {value!r}")
        if not self.low <= value <= self.high:
            unit = f" {self.unit}" if self.unit else ""
            raise ArgumentError(
                f"{command}: {self.name} = {value}{unit} is out of range;"
                f" allowed {self.low}..{self.high}{unit}"
            )
        if self.halved:
            value = int(value / 2)  # truncates toward zero, as C's integer division
        return value & 0xFF

    def decode(self, byte: int) -> int:
        """The argument's value from its byte (halved arguments come back doubled)."""
        value = byte - 256 if self.low < 0 and byte > 127 else byte
        return value * 2 if self.halved else value


@dataclass(frozen=True, slots=True)
class CommandSpec:
    """A command in the table: name (kebab-case), number and arguments."""

    name: str
    code: int
    args: tuple[ArgSpec, ...] = ()
    summary: str = ""


_PCT = "%"
COMMANDS: tuple[CommandSpec, ...] = (
    CommandSpec("stop", 0x00, (), "stop and abort the current job"),
    CommandSpec(
        "move",
        0x01,
        (ArgSpec("speed", -100, 100, _PCT), ArgSpec("rotation", -100, 100, _PCT)),
        "continuous velocity command (repeat within 1 s); positive rotation turns left",
    ),
    CommandSpec(
        "translate",
        0x02,
        (ArgSpec("path", -128, 127, "cm"), ArgSpec("speed", 0, 100, _PCT)),
        "drive a set distance",
    ),
    CommandSpec(
        "rotate",
        0x03,
        (ArgSpec("angle", -257, 255, "deg", halved=True), ArgSpec("speed", 0, 100, _PCT)),
        "turn a set angle (sent halved, truncating toward zero)",
    ),
    CommandSpec("beep", 0x04, (ArgSpec("duration", 0, 255, "tenths of a second"),), "beep"),
    CommandSpec("sensors", 0x05, (ArgSpec("on", 0, 1),), "IR sensors and camera power on/off"),
    CommandSpec(
        "digital-output",
        0x06,
        (ArgSpec("output", 0, 255), ArgSpec("state", 0, 1)),
        "set a digital output",
    ),
    CommandSpec("telemetry", 0x10, (ArgSpec("on", 0, 1),), "start/stop status packets"),
    CommandSpec(
        "set-min-distance", 0x11, (ArgSpec("distance", 0, 255, "cm"),), "obstacle stop distance"
    ),
    CommandSpec("set-max-speed", 0x12, (ArgSpec("speed", 0, 100, _PCT),), "maximum speed"),
    CommandSpec("set-max-rotation", 0x13, (ArgSpec("rotation", 0, 100, _PCT),), "maximum rotation"),
    CommandSpec("set-azimuth", 0x14, (), "zero the heading"),
    CommandSpec("reset-counters", 0x15, (), "zero the path and angle counters"),
    CommandSpec("turn-off", 0xFF, (), "switch the robot off"),
)

COMMANDS_BY_NAME: dict[str, CommandSpec] = {spec.name: spec for spec in COMMANDS}
COMMANDS_BY_CODE: dict[int, CommandSpec] = {spec.code: spec for spec in COMMANDS}


def checksum(data: Iterable[int]) -> int:
    """The byte that makes ``sum(data) + CS`` a multiple of 256."""
    return (256 - (sum(data) % 256)) % 256


def command(name: str, *args: int) -> bytes:
    """The 10-byte packet for command ``name`` (kebab-case) with ``args``.

    >>> command("turn-off")
    b'#FF000001/'
    """
    spec = COMMANDS_BY_NAME.get(name)
    if spec is None:
        known = ", ".join(COMMANDS_BY_NAME)
        raise ArgumentError(f"unknown command {name!r}; known commands: {known}")
    if len(args) != len(spec.args):
        wanted = " ".join(a.name.upper() for a in spec.args) or "no arguments"
        raise ArgumentError(
            f"{name}: takes {len(spec.args)} argument(s) ({wanted}), got {len(args)}"
        )
    encoded = [a.encode(name, v) for a, v in zip(spec.args, args, strict=True)]
    encoded += [0] * (2 - len(encoded))
    return _frame_command(spec.code, encoded[0], encoded[1])


def _frame_command(code: int, a: int, b: int) -> bytes:
    return b"#%02X%02X%02X%02X/" % (code, a, b, checksum((code, a, b)))


def stop() -> bytes:
    """Stop and abort the current job: ``#00000000/``."""
    return STOP_PACKET


def move(speed_pct: int, rotation_pct: int) -> bytes:
    """Continuous velocity command; positive rotation turns left."""
    return command("move", speed_pct, rotation_pct)


def translate(path_cm: int, speed_pct: int) -> bytes:
    """Drive ``path_cm`` (negative: backwards) at ``speed_pct``."""
    return command("translate", path_cm, speed_pct)


def rotate(angle_deg: int, speed_pct: int) -> bytes:
    """Turn ``angle_deg`` (sent halved, truncating toward zero) at ``speed_pct``."""
    return command("rotate", angle_deg, speed_pct)


def beep(duration_ds: int) -> bytes:
    """Beep for ``duration_ds`` tenths of a second."""
    return command("beep", duration_ds)


def sensors(on: bool) -> bytes:
    """Switch the IR sensors (and camera) on or off."""
    return command("sensors", int(bool(on)))


def digital_output(output: int, state: int) -> bytes:
    """Set digital output ``output`` to ``state`` (0 or 1)."""
    return command("digital-output", output, state)


def telemetry(on: bool) -> bytes:
    """Start or stop the status packet stream."""
    return command("telemetry", int(bool(on)))


def set_min_distance(distance_cm: int) -> bytes:
    """Obstacle stop distance."""
    return command("set-min-distance", distance_cm)


def set_max_speed(speed_pct: int) -> bytes:
    """Maximum translational speed."""
    return command("set-max-speed", speed_pct)


def set_max_rotation(rotation_pct: int) -> bytes:
    """Maximum rotational speed."""
    return command("set-max-rotation", rotation_pct)


def set_azimuth() -> bytes:
    """Zero the heading."""
    return command("set-azimuth")


def reset_counters() -> bytes:
    """Zero the path and angle counters."""
    return command("reset-counters")


def turn_off() -> bytes:
    """Switch the robot off: ``#FF000001/``."""
    return command("turn-off")


STOP_PACKET = _frame_command(0x00, 0, 0)


# --------------------------------------------------------------------------
# Decoded frames
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CommandPacket:
    """A decoded command packet, as a robot (or a sniffer) sees it."""

    code: int
    a: int
    b: int
    raw: bytes = field(default=b"", compare=False)

    @property
    def spec(self) -> CommandSpec | None:
        """The command's table entry, or None for a number the table does not list."""
        return COMMANDS_BY_CODE.get(self.code)

    @property
    def name(self) -> str:
        spec = self.spec
        return spec.name if spec else f"unknown-{self.code:02X}"

    def args(self) -> tuple[int, ...]:
        """The arguments in their units (signed, rotate's angle doubled back)."""
        spec = self.spec
        if spec is None:
            return (self.a, self.b)
        return tuple(
            arg.decode(byte) for arg, byte in zip(spec.args, (self.a, self.b), strict=False)
        )

    @property
    def signed_a(self) -> int:
        return self.a - 256 if self.a > 127 else self.a

    @property
    def signed_b(self) -> int:
        return self.b - 256 if self.b > 127 else self.b


@dataclass(frozen=True, slots=True)
class Telemetry:
    """A decoded status packet: one snapshot of the robot's state."""

    distances_cm: tuple[float, float, float, float, float, float]
    """The six IR rangers aa..ff: whole centimetres as the robot sends them; the
    control loop's calibrated copy carries fractions (:mod:`emir_console.calibration`)."""
    battery_v: float
    speed_pct: int
    rotation_pct: int
    left_pwm_pct: int
    right_pwm_pct: int
    mode: Mode
    digital_inputs: int
    """Bit field of the digital inputs."""
    azimuth_deg: float
    path_cm: float | None = None
    """Path counter in cm; None in the 30-digit form."""
    angle_deg: float | None = None
    """Angle counter in degrees; None in the 30-digit form."""
    path_count: int | None = None
    """The raw signed path counter ``pp``."""
    angle_count: int | None = None
    """The raw signed angle counter ``ss``."""
    raw: bytes = field(default=b"", compare=False)

    @property
    def long_form(self) -> bool:
        """True for the 34-digit form (with path and angle counters)."""
        return self.path_count is not None

    @staticmethod
    def in_range(distance_cm: int) -> bool:
        """True if a reading lies in the rangers' useful 10..80 cm band."""
        return IR_MIN_CM <= distance_cm <= IR_MAX_CM


def _signed(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def encode_status(
    distances_cm: Iterable[int],
    battery_v: float,
    speed_pct: int,
    rotation_pct: int,
    left_pwm_pct: int,
    right_pwm_pct: int,
    mode: int,
    digital_inputs: int = 0,
    azimuth_deg: float = 0.0,
    path_count: int | None = 0,
    angle_count: int | None = 0,
    *,
    scales: Scales = DEFAULT_SCALES,
) -> bytes:
    """A status packet as a robot sends it (34 digits, or 30 with counters None).

    Values are clamped into their byte the way firmware would saturate them;
    this is the robot's side, used by the simulator and tests.
    """

    def unsigned(v: float) -> int:
        return max(0, min(255, round(v)))

    def signed(v: float) -> int:
        return max(-128, min(127, round(v))) & 0xFF

    dist = [unsigned(d) for d in distances_cm]
    if len(dist) != 6:
        raise ProtocolError(f"a status packet carries 6 distances, got {len(dist)}")
    data = [
        *dist,
        unsigned(battery_v / scales.battery_v_per_unit),
        signed(speed_pct),
        signed(rotation_pct),
        signed(left_pwm_pct),
        signed(right_pwm_pct),
        unsigned(mode),
        unsigned(digital_inputs),
        unsigned((azimuth_deg % 360.0) / scales.azimuth_deg_per_unit)
        % round(360.0 / scales.azimuth_deg_per_unit),
    ]
    if (path_count is None) != (angle_count is None):
        raise ProtocolError("path_count and angle_count come together (34-digit form) or not")
    if path_count is not None and angle_count is not None:
        data += [signed(path_count), signed(angle_count)]
    data.append(checksum(data))
    return b"*" + bytes(data).hex().upper().encode("ascii") + b"/"


def decode_status(data: bytes, *, scales: Scales = DEFAULT_SCALES, raw: bytes = b"") -> Telemetry:
    """Telemetry from the data bytes of a status packet (checksum included, 15 or 17)."""
    long_form = len(data) == STATUS_HEX_DIGITS_LONG // 2
    path_count = _signed(data[14]) if long_form else None
    angle_count = _signed(data[15]) if long_form else None
    return Telemetry(
        distances_cm=(data[0], data[1], data[2], data[3], data[4], data[5]),
        battery_v=round(data[6] * scales.battery_v_per_unit, 3),
        speed_pct=_signed(data[7]),
        rotation_pct=_signed(data[8]),
        left_pwm_pct=_signed(data[9]),
        right_pwm_pct=_signed(data[10]),
        mode=Mode(data[11]),
        digital_inputs=data[12],
        azimuth_deg=data[13] * scales.azimuth_deg_per_unit,
        path_cm=None if path_count is None else round(path_count * scales.path_cm_per_unit, 3),
        angle_deg=None
        if angle_count is None
        else round(angle_count * scales.angle_deg_per_unit, 3),
        path_count=path_count,
        angle_count=angle_count,
        raw=raw,
    )


# --------------------------------------------------------------------------
# Frame validation, shared by the one-shot decoder and the incremental parser
# --------------------------------------------------------------------------


class Reason(enum.StrEnum):
    """Why a frame was dropped."""

    BAD_CHECKSUM = "bad_checksum"
    BAD_LENGTH = "bad_length"
    NON_HEX = "non_hex"
    OVERLONG = "overlong"
    STRAY = "stray"


@dataclass(frozen=True, slots=True)
class FrameError:
    """A dropped frame (or run of stray bytes): why, in words, and the bytes."""

    reason: Reason
    message: str
    raw: bytes


class PacketError(ProtocolError):
    """A single packet that could not be decoded; ``error`` says exactly why."""

    def __init__(self, error: FrameError) -> None:
        super().__init__(error.message)
        self.error = error


_HEX = re.compile(rb"[0-9A-Fa-f]*")
Frame = Telemetry | CommandPacket


def _check_frame(
    start: int, body: bytes, raw: bytes, scales: Scales, verify_checksum: bool
) -> Frame | FrameError:
    """Decode one framed body (between start and end byte) or say what is wrong."""
    if _HEX.fullmatch(body) is None:
        bad = next(i for i, c in enumerate(body) if chr(c) not in "0123456789ABCDEFabcdef")
        return FrameError(
            Reason.NON_HEX,
            f"non-hex character {chr(body[bad])!r} at position {bad + 1} of the packet",
            raw,
        )
    n = len(body)
    if start == COMMAND_START:
        if n != COMMAND_HEX_DIGITS:
            return FrameError(
                Reason.BAD_LENGTH,
                f"command packet has {n} hex digits, expected {COMMAND_HEX_DIGITS}",
                raw,
            )
    elif n not in (STATUS_HEX_DIGITS_SHORT, STATUS_HEX_DIGITS_LONG):
        return FrameError(
            Reason.BAD_LENGTH,
            f"status packet has {n} hex digits, expected {STATUS_HEX_DIGITS_SHORT}"
            f" or {STATUS_HEX_DIGITS_LONG}",
            raw,
        )
    data = bytes.fromhex(body.decode("ascii"))
    if verify_checksum and sum(data) % 256:
        expected = checksum(data[:-1])
        return FrameError(
            Reason.BAD_CHECKSUM,
            f"checksum is {data[-1]:02X}, expected {expected:02X}",
            raw,
        )
    if start == COMMAND_START:
        return CommandPacket(data[0], data[1], data[2], raw=raw)
    return decode_status(data, scales=scales, raw=raw)


def decode_packet(
    packet: bytes | str, *, scales: Scales = DEFAULT_SCALES, verify_checksum: bool = True
) -> Frame:
    """Decode exactly one packet (surrounding white space allowed).

    Raises :class:`PacketError` saying exactly what is wrong.
    """
    raw = packet.encode("latin-1") if isinstance(packet, str) else bytes(packet)
    raw = raw.strip()

    def fail(reason: Reason, message: str) -> PacketError:
        return PacketError(FrameError(reason, message, raw))

    if not raw:
        raise fail(Reason.BAD_LENGTH, "empty packet")
    if raw[0] not in (COMMAND_START, STATUS_START):
        raise fail(
            Reason.STRAY,
            f"packet starts with {chr(raw[0])!r}; a command starts with '#', a status with '*'",
        )
    if raw[-1] != END:
        raise fail(Reason.BAD_LENGTH, "packet does not end with '/' (truncated?)")
    result = _check_frame(raw[0], raw[1:-1], raw, scales, verify_checksum)
    if isinstance(result, FrameError):
        raise PacketError(result)
    return result


# --------------------------------------------------------------------------
# Incremental parser
# --------------------------------------------------------------------------

_DELIMITER = re.compile(rb"[#*/]")
_START = re.compile(rb"[#*]")
_MAX_BODY = STATUS_HEX_DIGITS_LONG


class FrameParser:
    """Incremental parser for command and status frames.

    Feed it any bytes, in any chunks; it returns the frames it completed and
    counts what it dropped in :attr:`errors`, by :class:`Reason`. It never
    raises on line noise: a bad frame is dropped, and parsing resumes at the
    next start byte (``#`` or ``*``), so one bad frame never corrupts the next.
    """

    __slots__ = (
        "_buf",
        "_in_stray",
        "errors",
        "frames_ok",
        "last_error",
        "scales",
        "stray_bytes",
        "verify_checksum",
    )

    def __init__(self, *, scales: Scales = DEFAULT_SCALES, verify_checksum: bool = True) -> None:
        self.scales = scales
        self.verify_checksum = verify_checksum
        self._buf = bytearray()
        self._in_stray = False
        self.errors: dict[Reason, int] = dict.fromkeys(Reason, 0)
        """Dropped frames by reason (stray counts runs of bytes outside any frame)."""
        self.frames_ok = 0
        self.stray_bytes = 0
        self.last_error: FrameError | None = None

    @property
    def error_total(self) -> int:
        return sum(self.errors.values())

    def reset(self) -> None:
        """Forget any partial frame (after a reconnect); the counters stay."""
        self._buf.clear()
        self._in_stray = False

    def _error(self, reason: Reason, message: str, raw: bytes) -> None:
        self.errors[reason] += 1
        self.last_error = FrameError(reason, message, raw)

    def _stray(self, chunk: bytes) -> None:
        # Line ends and padding between frames are not noise worth counting;
        # a run of noise split across reads counts once.
        if chunk.strip(b" \t\r\n\x00"):
            self.stray_bytes += len(chunk)
            if not self._in_stray:
                self._error(Reason.STRAY, f"stray byte(s) outside a frame: {chunk[:16]!r}", chunk)
            self._in_stray = True

    def feed(self, data: bytes) -> list[Frame]:
        """Consume ``data``; return the frames completed by it, in order."""
        buf = self._buf
        buf += data
        frames: list[Frame] = []
        pos = 0
        n = len(buf)
        while pos < n:
            start = _START.search(buf, pos)
            if start is None:
                # No frame begins in what is left: stray bytes (incl. a lone '/').
                self._stray(bytes(buf[pos:]))
                pos = n
                break
            s = start.start()
            if s > pos:
                self._stray(bytes(buf[pos:s]))
            self._in_stray = False
            delim = _DELIMITER.search(buf, s + 1, min(n, s + 2 + _MAX_BODY))
            if delim is None:
                if n - (s + 1) > _MAX_BODY:
                    raw = bytes(buf[s : s + 1 + _MAX_BODY])
                    self._error(
                        Reason.OVERLONG,
                        f"no end byte '/' within {_MAX_BODY} characters of the start byte",
                        raw,
                    )
                    pos = s + 1 + _MAX_BODY
                    continue
                pos = s  # incomplete: wait for more bytes
                break
            d = delim.start()
            if buf[d] != END:
                # A new start byte before this frame ended: it was cut short.
                raw = bytes(buf[s:d])
                body = raw[1:]
                if _HEX.fullmatch(body) is None:
                    self._error(Reason.NON_HEX, "non-hex character in a truncated frame", raw)
                else:
                    self._error(
                        Reason.BAD_LENGTH,
                        f"frame cut short after {len(body)} hex digits by a new start byte",
                        raw,
                    )
                pos = d
                continue
            raw = bytes(buf[s : d + 1])
            result = _check_frame(buf[s], raw[1:-1], raw, self.scales, self.verify_checksum)
            if isinstance(result, FrameError):
                self.errors[result.reason] += 1
                self.last_error = result
            else:
                self.frames_ok += 1
                frames.append(result)
            pos = d + 1
        del buf[:pos]
        return frames

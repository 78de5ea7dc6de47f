"""Joystick sources for the leader: a scripted timeline, the keyboard, the phone app.

Every source answers ``read(now_s)`` with a :class:`JoystickReading` (X turn,
Y speed, each −100…100) or ``None`` when it has no fresh operator input, in
which case the leader stops. The leader mapping (``v = Y``,
``r = clamp(X · turn_gain, ±turn_limit)``) is :class:`LeaderMapping`.

The gamepad source lives in :mod:`emir_console.gamepad` (it needs pygame).
"""

from __future__ import annotations

import bisect
import contextlib
import csv
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from emir_console.snapshot import JoystickReading  # plain data, shared with snapshots


class JoystickSource(Protocol):
    """Anything that can say where the operator's stick is."""

    name: str

    def read(self, now_s: float) -> JoystickReading | None:
        """The current stick, or None if there is no fresh operator input."""
        ...


def clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


@dataclass(frozen=True, slots=True)
class LeaderMapping:
    """Joystick to the leader's ``move``: ``v = Y``, ``r = clamp(X · turn_gain, ±turn_limit)``.

    The thesis's 0.5 and 10 % are the defaults: the turn is deliberately gentle
    so a follower keeps the leader in sight.
    """

    turn_gain: float = 0.5
    turn_limit_pct: float = 10.0
    speed_limit_pct: float = 100.0

    def command(self, reading: JoystickReading | None) -> tuple[int, int]:
        """``(speed_pct, rotation_pct)`` for the leader; (0, 0) without input."""
        if reading is None:
            return (0, 0)
        v = clamp(reading.y, self.speed_limit_pct)
        r = clamp(reading.x * self.turn_gain, self.turn_limit_pct)
        return (int(v), int(r))  # C-style truncation, as the thesis's integer code


# ---------------------------------------------------------------- script


class ScriptError(ValueError):
    """A joystick script that cannot be used; the message names the file and line."""


@dataclass(frozen=True, slots=True)
class ScriptRow:
    t_s: float
    x: int
    y: int


def parse_script(text: str, source: str = "<script>") -> list[ScriptRow]:
    """Parse a CSV joystick timeline with header ``t,x,y``.

    Each row is held until the next; times must increase; X and Y in −100…100.
    Blank lines and lines starting with ``#`` are skipped.
    """
    lines = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise ScriptError(f"{source}: empty script; expected a header 't,x,y' and rows")
    header_no, header = lines[0]
    columns = [c.strip().lower() for c in next(csv.reader([header]))]
    if columns != ["t", "x", "y"]:
        raise ScriptError(f"{source}:{header_no}: header is {header.strip()!r}; expected 't,x,y'")
    rows: list[ScriptRow] = []
    for number, line in lines[1:]:
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != 3:
            raise ScriptError(f"{source}:{number}: expected 3 values t,x,y, got {len(cells)}")
        try:
            t_s = float(cells[0])
            x = float(cells[1])
            y = float(cells[2])
        except ValueError:
            raise ScriptError(f"{source}:{number}: {line.strip()!r} is not three numbers") from None
        if not math.isfinite(t_s) or t_s < 0:
            raise ScriptError(f"{source}:{number}: time {cells[0]} must be a number >= 0")
        for axis, value in (("x", x), ("y", y)):
            if not -100 <= value <= 100 or value != int(value):
                raise ScriptError(
                    f"{source}:{number}: {axis} = {cells[1 if axis == 'x' else 2]} is out of"
                    " range; use a whole number in -100..100"
                )
        if rows and t_s <= rows[-1].t_s:
            raise ScriptError(
                f"{source}:{number}: time {t_s:g} s does not come after {rows[-1].t_s:g} s;"
                " rows must be in increasing time"
            )
        rows.append(ScriptRow(t_s, int(x), int(y)))
    if len(rows) < 2:
        raise ScriptError(
            f"{source}: the script has {len(rows)} row(s); it needs at least two, the last"
            " marking its end (e.g. a final row 't,0,0')"
        )
    return rows


def load_script(path: str | Path) -> list[ScriptRow]:
    """Read and parse a script file; errors name the file and the line."""
    try:
        # utf-8-sig: spreadsheets save "CSV UTF-8" with a byte-order mark.
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise ScriptError(f"cannot read script {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScriptError(f"script {str(path)!r} is not a UTF-8 text file") from None
    return parse_script(text, str(path))


class ScriptedJoystick:
    """Plays a timeline: each row held until the next; from the last row on, stop.

    The last row's time is the script's length (its X and Y are never held).
    """

    name = "script"

    def __init__(self, rows: Sequence[ScriptRow], start_s: float = 0.0) -> None:
        if len(rows) < 2:
            raise ScriptError("a script needs at least two rows: the last one marks its end")
        self.rows = list(rows)
        self.start_s = start_s
        self._times = [row.t_s for row in self.rows]

    @property
    def duration_s(self) -> float:
        return self.rows[-1].t_s

    def read(self, now_s: float) -> JoystickReading | None:
        t = now_s - self.start_s
        if t < self._times[0] or t >= self._times[-1]:
            return None
        row = self.rows[bisect.bisect_right(self._times, t) - 1]
        return JoystickReading(row.x, row.y, self.name)


class AnsweringScript:
    """A scripted operator who answers when the loop waits for one: while ``armed()``
    says the leader is disarmed, the stick reads neutral (as an operator told "stick to
    neutral" brings it back), then the script plays on. For benchmarks and tests that
    drive on past what the loop leaves to the operator (the end of a switch's move)."""

    name = "script"

    def __init__(self, script: ScriptedJoystick, armed: Callable[[], bool]) -> None:
        self.script = script
        self.armed = armed

    def read(self, now_s: float) -> JoystickReading | None:
        if not self.armed():
            return JoystickReading(0, 0, self.name)
        return self.script.read(now_s)


# ---------------------------------------------------------------- keyboard


@dataclass(frozen=True, slots=True)
class KeyScheme:
    """Latched set-points stepped by keys (as TurtleBot teleop): they stay until changed."""

    speed_step: int = 10
    """Y change per press of W/S or Up/Down."""
    turn_step: int = 20
    """X change per press of A/D or Left/Right."""


class KeyboardJoystick:
    """The keyboard as a joystick: latched X/Y stepped by keys, Space or X zeroes.

    Thread-safe: the UI thread presses, the control loop reads.
    """

    name = "keyboard"

    def __init__(self, scheme: KeyScheme = KeyScheme()) -> None:
        self.scheme = scheme
        self._lock = threading.Lock()
        self._x = 0
        self._y = 0

    def step(self, dx: int = 0, dy: int = 0) -> tuple[int, int]:
        """Step the set-point by whole key presses; returns the new (X, Y)."""
        with self._lock:
            self._x = int(clamp(self._x + dx * self.scheme.turn_step, 100))
            self._y = int(clamp(self._y + dy * self.scheme.speed_step, 100))
            return (self._x, self._y)

    def zero(self) -> None:
        with self._lock:
            self._x = self._y = 0

    def zero_turn(self) -> None:
        with self._lock:
            self._x = 0

    @property
    def setpoint(self) -> tuple[int, int]:
        with self._lock:
            return (self._x, self._y)

    def read(self, now_s: float) -> JoystickReading | None:
        x, y = self.setpoint
        return JoystickReading(x, y, self.name)


# ---------------------------------------------------------------- phone app


def phone_axis(byte: int) -> int | None:
    """The eMIR App's byte to an axis value: 220 → −100, 140 → 0, 60 → +100.

    Valid only strictly between 60 and 220; otherwise None (axis unchanged).
    Integer arithmetic truncating toward zero, as the thesis's code.
    """
    if not 60 < byte < 220:
        return None
    return int((140 - byte) * 100 / 80)


class PhoneDecoder:
    """Decodes the eMIR App's unframed X, Y byte pairs (pure; time comes in).

    With no framing, one lost byte swaps X and Y; the decoder resynchronises
    on a pause in the stream: after ``pause_s`` of silence the next byte is X.
    """

    def __init__(self, pause_s: float = 0.05, timeout_s: float = 1.0) -> None:
        self.pause_s = pause_s
        self.timeout_s = timeout_s
        self.x = 0
        self.y = 0
        self.pairs = 0
        self.invalid_bytes = 0
        self._expect_x = True
        self._last_byte_s: float | None = None
        self._last_pair_s: float | None = None
        self._x_valid = False

    def feed(self, data: bytes, now_s: float) -> None:
        if self._last_byte_s is not None and now_s - self._last_byte_s >= self.pause_s:
            self._expect_x = True
        for byte in data:
            value = phone_axis(byte)
            if value is None:
                self.invalid_bytes += 1
            elif self._expect_x:
                self.x = value
                self._x_valid = True
            else:
                self.y = value
            if not self._expect_x:
                # Only a pair with a valid byte is fresh input: line noise made of
                # out-of-range bytes must not keep the last stick alive.
                if value is not None or self._x_valid:
                    self.pairs += 1
                    self._last_pair_s = now_s
                self._x_valid = False
            self._expect_x = not self._expect_x
        if data:
            self._last_byte_s = now_s

    def reading(self, now_s: float) -> JoystickReading | None:
        if self._last_pair_s is None or now_s - self._last_pair_s > self.timeout_s:
            return None
        return JoystickReading(self.x, self.y, "phone")


class PhoneJoystick:
    """The lab's eMIR App on a serial URL (Bluetooth SPP), read by a thread."""

    name = "phone"

    def __init__(
        self,
        url: str,
        *,
        clock: Callable[[], float],
        opener: Callable[[str], object] | None = None,
        timeout_s: float = 1.0,
        retry_s: float = 1.0,
    ) -> None:
        from emir_console.link import open_port

        self.retry_s = retry_s
        """Wait before reopening a port that failed to open or to read."""

        self.url = url
        self._clock = clock
        self._opener = opener or open_port
        self._decoder = PhoneDecoder(timeout_s=timeout_s)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None

    def start(self) -> PhoneJoystick:
        self._thread = threading.Thread(target=self._run, name="phone-joystick", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def read(self, now_s: float) -> JoystickReading | None:
        with self._lock:
            return self._decoder.reading(self._clock())

    def _run(self) -> None:
        port = None
        while not self._stop.is_set():
            if port is None:
                try:
                    port = self._opener(self.url)
                except Exception as exc:
                    self.last_error = str(exc)
                    self._stop.wait(self.retry_s)
                    continue
            try:
                data = port.read(64)  # type: ignore[attr-defined]
            except Exception as exc:
                self.last_error = f"read failed: {exc}"
                with contextlib.suppress(Exception):  # never leak the descriptor
                    port.close()  # type: ignore[attr-defined]
                port = None
                self._stop.wait(self.retry_s)  # a failing port is not reopened in a spin
                continue
            if data:
                with self._lock:
                    self._decoder.feed(data, self._clock())
        if port is not None:
            port.close()  # type: ignore[attr-defined]


class JoystickMux:
    """Several sources, first one with fresh input wins (e.g. gamepad, phone, keyboard)."""

    name = "mux"

    def __init__(self, sources: Sequence[JoystickSource]) -> None:
        self.sources = list(sources)

    def read(self, now_s: float) -> JoystickReading | None:
        for source in self.sources:
            reading = source.read(now_s)
            if reading is not None:
                return reading
        return None

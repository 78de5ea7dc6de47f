"""Joystick sources: scripts, the leader mapping, the keyboard, the phone app, the mux."""

from __future__ import annotations

import contextlib
import os
import re
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from emir_console.joystick import (
    JoystickMux,
    JoystickReading,
    KeyboardJoystick,
    KeyScheme,
    LeaderMapping,
    PhoneDecoder,
    PhoneJoystick,
    ScriptedJoystick,
    ScriptError,
    ScriptRow,
    load_script,
    parse_script,
    phone_axis,
)
from tests.conftest import wait_for

# ---------------------------------------------------------------- script parsing


def test_script_parses_with_comments_blank_lines_and_spaces() -> None:
    text = "# a course\n\n T , X , Y \n0, 0, 40\n# turn\n1.5,-30,40\n3,0,0\n"
    assert parse_script(text) == [
        ScriptRow(0.0, 0, 40),
        ScriptRow(1.5, -30, 40),
        ScriptRow(3.0, 0, 0),
    ]


def test_script_accepts_whole_numbers_written_as_floats_and_crlf() -> None:
    assert parse_script("t,x,y\r\n0,10.0,-100\r\n2,0,0\r\n")[0] == ScriptRow(0.0, 10, -100)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "<script>: empty script; expected a header 't,x,y'"),
        ("# only a comment\n", "empty script"),
        ("time,x,y\n0,0,0\n1,0,0\n", "<script>:1: header is 'time,x,y'; expected 't,x,y'"),
        ("# c\nt,y,x\n0,0,0\n1,0,0\n", "<script>:2: header is 't,y,x'"),
        ("t,x,y\n0,0,0\n1,0\n2,0,0\n", "<script>:3: expected 3 values t,x,y, got 2"),
        ("t,x,y\n0,0,0,9\n1,0,0\n", "<script>:2: expected 3 values t,x,y, got 4"),
        ("t,x,y\n0,0,0\n\n# c\nsoon,0,0\n", "<script>:5: 'soon,0,0' is not three numbers"),
        ("t,x,y\n-1,0,0\n1,0,0\n", "<script>:2: time -1 must be a number >= 0"),
        ("t,x,y\n0,0,0\nnan,0,0\n", "<script>:3: time nan must be a number >= 0"),
        ("t,x,y\n0,101,0\n1,0,0\n", "<script>:2: x = 101 is out of range; use a whole number"),
        ("t,x,y\n0,0,-100.5\n1,0,0\n", "<script>:2: y = -100.5 is out of range"),
        ("t,x,y\n0,12.5,0\n1,0,0\n", "<script>:2: x = 12.5 is out of range"),
        ("t,x,y\n0,inf,0\n1,0,0\n", "<script>:2: x = inf is out of range"),
        ("t,x,y\n0,0,0\n2,0,0\n2,0,0\n", "<script>:4: time 2 s does not come after 2 s"),
        ("t,x,y\n0,0,0\n2,0,0\n1,0,0\n", "<script>:4: time 1 s does not come after 2 s"),
        ("t,x,y\n", "the script has 0 row(s); it needs at least two"),
        ("t,x,y\n0,0,40\n", "the script has 1 row(s); it needs at least two"),
    ],
)
def test_bad_scripts_name_the_line_and_the_fix(text: str, needle: str) -> None:
    with pytest.raises(ScriptError) as info:
        parse_script(text)
    assert needle in str(info.value)


def test_load_script_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "course.csv"
    path.write_text("t,x,y\n0,0,40\n1,0,500\n2,0,0\n", encoding="utf-8")
    with pytest.raises(ScriptError, match=f"^{re.escape(str(path))}:3: y = 500 is out of range"):
        load_script(path)


def test_missing_script_says_so(tmp_path: Path) -> None:
    path = tmp_path / "nope.csv"
    with pytest.raises(
        ScriptError, match=f"cannot read script '{re.escape(str(path))}': No such file"
    ):
        load_script(path)


def test_directory_as_script_says_so(tmp_path: Path) -> None:
    with pytest.raises(ScriptError, match=r"cannot read script .*Is a directory"):
        load_script(tmp_path)


def test_non_utf8_script_says_so(tmp_path: Path) -> None:
    path = tmp_path / "course.csv"
    path.write_bytes(b"t,x,y\n0,0,40\n\xff\xfe,0,0\n")
    with pytest.raises(
        ScriptError, match=f"script '{re.escape(str(path))}' is not a UTF-8 text file"
    ):
        load_script(path)


def test_spreadsheet_csv_with_byte_order_mark_loads(tmp_path: Path) -> None:
    """Regression: a script saved as "CSV UTF-8" by a spreadsheet starts with a BOM and
    was refused with "header is '\\ufefft,x,y'; expected 't,x,y'"."""
    path = tmp_path / "course.csv"
    path.write_bytes("t,x,y\r\n0,0,40\r\n2,0,0\r\n".encode("utf-8-sig"))
    assert load_script(path) == [ScriptRow(0.0, 0, 40), ScriptRow(2.0, 0, 0)]


# ---------------------------------------------------------------- ScriptedJoystick


def test_scripted_joystick_holds_each_row_until_the_next_then_stops() -> None:
    rows = parse_script("t,x,y\n1,0,40\n2,-20,30\n4,50,50\n")
    stick = ScriptedJoystick(rows, start_s=100.0)
    assert stick.duration_s == 4.0
    assert stick.read(100.5) is None  # before the first row: no input
    assert stick.read(101.0) == JoystickReading(0, 40, "script")
    assert stick.read(101.999) == JoystickReading(0, 40, "script")
    assert stick.read(102.0) == JoystickReading(-20, 30, "script")
    assert stick.read(103.9) == JoystickReading(-20, 30, "script")
    # The last row marks the end: its X/Y are never held; the leader stops.
    assert stick.read(104.0) is None
    assert stick.read(1000.0) is None


def test_scripted_joystick_needs_two_rows() -> None:
    with pytest.raises(ScriptError, match="at least two rows"):
        ScriptedJoystick([ScriptRow(0.0, 0, 40)])


# ---------------------------------------------------------------- leader mapping


@pytest.mark.parametrize(
    ("x", "y", "command"),
    [
        (100, 80, (80, 10)),  # X/2 = 50, clamped to the thesis's 10 %
        (-100, -80, (-80, -10)),
        (-15, 50, (50, -7)),  # -7.5 truncates toward zero, as C does
        (15, 50, (50, 7)),
        (19, 0, (0, 9)),
        (0, 0, (0, 0)),
    ],
)
def test_thesis_leader_mapping(x: int, y: int, command: tuple[int, int]) -> None:
    assert LeaderMapping().command(JoystickReading(x, y, "test")) == command


def test_no_input_stops_the_leader() -> None:
    assert LeaderMapping().command(None) == (0, 0)


def test_custom_turn_limit() -> None:
    mapping = LeaderMapping(turn_limit_pct=30)
    assert mapping.command(JoystickReading(100, 0, "t")) == (0, 30)
    assert mapping.command(JoystickReading(-50, 0, "t")) == (0, -25)
    assert mapping.command(JoystickReading(-100, 0, "t")) == (0, -30)


def test_speed_limit() -> None:
    assert LeaderMapping(speed_limit_pct=60).command(JoystickReading(0, -90, "t")) == (-60, 0)


# ---------------------------------------------------------------- keyboard


def test_keyboard_latches_steps_and_zeroes() -> None:
    keys = KeyboardJoystick(KeyScheme(speed_step=10, turn_step=20))
    assert keys.read(0.0) == JoystickReading(0, 0, "keyboard")
    assert keys.step(dy=3) == (0, 30)
    assert keys.step(dx=-1) == (-20, 30)
    assert keys.read(99.0) == JoystickReading(-20, 30, "keyboard")  # latched: no timeout
    keys.zero_turn()
    assert keys.setpoint == (0, 30)
    assert keys.step(dx=9, dy=20) == (100, 100)  # clamped to the stick's range
    keys.zero()
    assert keys.setpoint == (0, 0)


# ---------------------------------------------------------------- phone app


@pytest.mark.parametrize(
    ("byte", "value"),
    [
        (220, None),
        (219, -98),  # -98.75 truncated toward zero
        (180, -50),
        (141, -1),
        (140, 0),
        (139, 1),
        (100, 50),
        (61, 98),
        (60, None),
        (0, None),
        (255, None),
    ],
)
def test_phone_axis(byte: int, value: int | None) -> None:
    assert phone_axis(byte) == value


def test_phone_axis_end_points_of_the_linear_map() -> None:
    # 220 -> -100 and 60 -> +100 are the map's ends, just outside the valid bytes.
    assert phone_axis(219) < 0 < phone_axis(61)
    assert all(-100 < phone_axis(b) < 100 for b in range(61, 220))


def test_phone_decoder_pairs_x_then_y() -> None:
    dec = PhoneDecoder(pause_s=0.05, timeout_s=1.0)
    assert dec.reading(0.0) is None  # nothing yet
    dec.feed(bytes([100, 180]), 0.0)
    assert dec.reading(0.0) == JoystickReading(50, -50, "phone")
    dec.feed(bytes([140]), 0.01)  # half a pair: X only
    dec.feed(bytes([100]), 0.02)
    assert dec.reading(0.02) == JoystickReading(0, 50, "phone")
    assert dec.pairs == 2


def test_phone_decoder_invalid_byte_leaves_its_axis_unchanged() -> None:
    dec = PhoneDecoder()
    dec.feed(bytes([100, 180]), 0.0)
    dec.feed(bytes([60, 120]), 0.01)  # X invalid, Y valid
    assert dec.reading(0.01) == JoystickReading(50, 25, "phone")
    dec.feed(bytes([120, 220]), 0.02)  # Y invalid
    assert dec.reading(0.02) == JoystickReading(25, 25, "phone")
    dec.feed(bytes([0, 255]), 0.03)
    assert dec.reading(0.03) == JoystickReading(25, 25, "phone")
    assert dec.invalid_bytes == 4


def test_phone_decoder_lost_byte_swaps_axes_until_a_pause() -> None:
    dec = PhoneDecoder(pause_s=0.05)
    x_byte, y_byte = 100, 180  # X = 50, Y = -50
    dec.feed(bytes([x_byte, y_byte]), 0.00)
    dec.feed(bytes([x_byte]), 0.02)  # its Y is lost on the radio
    dec.feed(bytes([x_byte, y_byte]), 0.04)  # now read as Y, X
    assert dec.reading(0.04) == JoystickReading(-50, 50, "phone")
    dec.feed(bytes([x_byte, y_byte]), 0.06)  # still swapped: no framing
    assert dec.reading(0.06) == JoystickReading(-50, 50, "phone")
    # A pause in the stream: the next byte is X again.
    dec.feed(bytes([x_byte, y_byte]), 0.06 + 0.05)
    assert dec.reading(0.11) == JoystickReading(50, -50, "phone")
    dec.feed(bytes([x_byte, y_byte]), 0.13)
    assert dec.reading(0.13) == JoystickReading(50, -50, "phone")


def test_phone_decoder_times_out_so_the_leader_stops() -> None:
    dec = PhoneDecoder(timeout_s=0.5)
    dec.feed(bytes([100, 100]), 10.0)
    assert dec.reading(10.5) == JoystickReading(50, 50, "phone")
    assert dec.reading(10.51) is None
    assert LeaderMapping().command(dec.reading(10.51)) == (0, 0)
    dec.feed(bytes([140, 100]), 11.0)  # the app is back
    assert dec.reading(11.0) == JoystickReading(0, 50, "phone")


def test_phone_decoder_half_pair_is_not_fresh_input() -> None:
    dec = PhoneDecoder(timeout_s=0.5)
    dec.feed(bytes([100, 100]), 0.0)
    dec.feed(bytes([120]), 0.4)  # an X alone does not refresh the reading
    assert dec.reading(0.6) is None


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    yield master, path
    for fd in (master, slave):
        with contextlib.suppress(OSError):
            os.close(fd)


def test_phone_joystick_over_a_real_pty(pty_pair: tuple[int, str]) -> None:
    master, path = pty_pair
    phone = PhoneJoystick(path, clock=time.monotonic, timeout_s=0.3).start()
    try:
        # The app streams its stick until the reader has it (the port opens asynchronously).
        def streamed(pair: bytes, expected: JoystickReading) -> bool:
            def check() -> bool:
                os.write(master, pair)
                time.sleep(0.06)  # pairs a little apart, as the app sends them
                return phone.read(0.0) == expected

            return wait_for(check, 3.0)

        assert streamed(bytes([100, 180]), JoystickReading(50, -50, "phone"))
        assert streamed(bytes([180, 139]), JoystickReading(-50, 1, "phone"))
        assert phone.last_error is None
        # The app goes quiet (phone locked, out of range): no input, the leader stops.
        assert wait_for(lambda: phone.read(0.0) is None, 2.0)
    finally:
        phone.close()
    assert phone._thread is not None and not phone._thread.is_alive()


def test_phone_joystick_retries_a_port_that_does_not_exist(tmp_path: Path) -> None:
    phone = PhoneJoystick(str(tmp_path / "rfcomm9"), clock=time.monotonic).start()
    try:
        assert wait_for(lambda: phone.last_error is not None, 2.0)
        assert "no such port" in phone.last_error
        assert phone.read(0.0) is None
    finally:
        phone.close()
    assert phone._thread is not None and not phone._thread.is_alive()


class FlakyPort:
    """A port whose reads fail (the Bluetooth link dropped)."""

    def __init__(self, opened: list[FlakyPort]) -> None:
        self.closed = False
        opened.append(self)

    def read(self, size: int) -> bytes:
        time.sleep(0.01)
        raise OSError(5, "Input/output error")

    def close(self) -> None:
        self.closed = True


def test_phone_joystick_closes_a_port_whose_read_failed() -> None:
    """Regression: after a failed read the port was dropped without close(), leaking a
    file descriptor on every reconnection while the phone's link was flapping."""
    opened: list[FlakyPort] = []
    phone = PhoneJoystick(
        "/dev/rfcomm7",
        clock=time.monotonic,
        opener=lambda _url: FlakyPort(opened),
        retry_s=0.05,
    )
    phone.start()
    try:
        assert wait_for(lambda: len(opened) >= 3, 2.0)  # it keeps reopening ...
        assert "read failed" in (phone.last_error or "")
        assert phone.read(0.0) is None  # ... and gives no input meanwhile
    finally:
        phone.close()
    assert all(port.closed for port in opened)


# ---------------------------------------------------------------- mux


class FakeSource:
    def __init__(self, name: str) -> None:
        self.name = name
        self.reading: JoystickReading | None = None

    def read(self, now_s: float) -> JoystickReading | None:
        return self.reading


def test_mux_first_source_with_fresh_input_wins() -> None:
    gamepad, phone = FakeSource("gamepad"), FakeSource("phone")
    keys = KeyboardJoystick()
    mux = JoystickMux([gamepad, phone, keys])
    assert mux.read(0.0) == JoystickReading(0, 0, "keyboard")  # the keyboard is always there
    keys.step(dy=2)
    phone.reading = JoystickReading(10, 10, "phone")
    assert mux.read(0.0) == JoystickReading(10, 10, "phone")
    gamepad.reading = JoystickReading(-5, 70, "gamepad")
    assert mux.read(0.0) == JoystickReading(-5, 70, "gamepad")
    gamepad.reading = None  # gamepad unplugged: the phone takes over
    assert mux.read(0.0) == JoystickReading(10, 10, "phone")


def test_mux_without_input_stops_the_leader() -> None:
    mux = JoystickMux([FakeSource("gamepad"), FakeSource("phone")])
    assert mux.read(0.0) is None
    assert LeaderMapping().command(mux.read(0.0)) == (0, 0)


def test_phone_noise_of_invalid_bytes_does_not_keep_the_stick_alive() -> None:
    """Regression: pairs of out-of-range bytes used to refresh the timeout."""
    decoder = PhoneDecoder(timeout_s=1.0)
    decoder.feed(bytes([100, 60 + 1]), 0.0)  # a real pair: X forward-left, Y full
    assert decoder.reading(0.5) is not None
    for i in range(1, 20):  # then only noise outside 61..219, every 0.1 s
        decoder.feed(bytes([0, 255]), 0.1 * i)
    assert decoder.reading(1.9) is None  # the leader stops

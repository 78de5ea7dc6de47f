"""The eMIR protocol codec: golden command bytes, status decoding, the frame parser."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emir_console import protocol as p
from emir_console.protocol import Mode, Reason

# ---------------------------------------------------------------- commands

GOLDEN = [
    # The doc's own examples.
    (p.stop(), b"#00000000/"),
    (p.turn_off(), b"#FF000001/"),
    # move: signed arguments as two's-complement low bytes; 0x01+0x32+0xEC = 0x11F.
    (p.move(50, -20), b"#0132ECE1/"),
    (p.move(-50, 0), b"#01CE0031/"),
    (p.move(100, 100), b"#01646437/"),
    (p.move(-100, -100), b"#019C9CC7/"),
    (p.move(0, 0), b"#010000FF/"),
    (p.translate(50, 30), b"#02321EAE/"),
    (p.translate(-20, 30), b"#02EC1EF4/"),
    # rotate: angle halved, truncating toward zero as C does.
    (p.rotate(90, 50), b"#032D329E/"),
    (p.rotate(-91, 50), b"#03D332F8/"),  # -91 / 2 -> -45 (0xD3), not -46
    (p.rotate(-1, 10), b"#03000AF3/"),  # -1 / 2 -> 0
    (p.rotate(255, 10), b"#037F0A74/"),
    (p.rotate(-257, 10), b"#03800A73/"),
    (p.beep(5), b"#040500F7/"),
    (p.sensors(True), b"#050100FA/"),
    (p.sensors(False), b"#050000FB/"),
    (p.digital_output(3, 1), b"#060301F6/"),
    (p.telemetry(True), b"#100100EF/"),
    (p.telemetry(False), b"#100000F0/"),
    # 0x11-0x13 with a correct checksum (the thesis library's 0B/0C/0D were wrong).
    (p.set_min_distance(20), b"#111400DB/"),
    (p.set_max_speed(50), b"#123200BC/"),
    (p.set_max_rotation(30), b"#131E00CF/"),
    (p.set_azimuth(), b"#140000EC/"),
    (p.reset_counters(), b"#150000EB/"),
]


@pytest.mark.parametrize(("packet", "expected"), GOLDEN, ids=[g[1].decode() for g in GOLDEN])
def test_golden_command_bytes(packet: bytes, expected: bytes) -> None:
    assert packet == expected
    assert len(packet) == 10
    data = bytes.fromhex(packet[1:9].decode())
    assert sum(data) % 256 == 0


def test_every_table_command_has_a_constructor_by_name() -> None:
    for spec in p.COMMANDS:
        args = [max(a.low, min(a.high, 1)) for a in spec.args]
        packet = p.command(spec.name, *args)
        decoded = p.decode_packet(packet)
        assert isinstance(decoded, p.CommandPacket)
        assert decoded.code == spec.code
        assert decoded.name == spec.name


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda: p.move(101, 0), "speed = 101 % is out of range; allowed -100..100 %"),
        (lambda: p.move(0, -101), "rotation = -101 %"),
        (lambda: p.rotate(256, 10), "angle = 256 deg is out of range; allowed -257..255"),
        (lambda: p.beep(256), "duration = 256"),
        (lambda: p.beep(-1), "duration = -1"),
        (lambda: p.set_max_speed(101), "set-max-speed: speed = 101"),
        (lambda: p.digital_output(1, 2), "state = 2"),
        (lambda: p.translate(200, 10), "path = 200 cm"),
        (lambda: p.command("move", 1), "takes 2 argument(s) (SPEED ROTATION), got 1"),
        (lambda: p.command("fly"), "unknown command 'fly'"),
        (lambda: p.command("move", 1.5, 0), "speed must be a whole number, got 1.5"),
    ],
)
def test_bad_arguments_are_named_never_truncated(call, needle: str) -> None:
    with pytest.raises(p.ArgumentError) as info:
        call()
    assert needle in str(info.value)


def test_command_packet_args_decode_to_units() -> None:
    decoded = p.decode_packet(p.move(-50, 20))
    assert decoded.args() == (-50, 20)
    assert p.decode_packet(p.rotate(-91, 40)).args() == (-90, 40)


# ------------------------------------------------------------------ status

# Hand-built: 17,18,19,80,81,255 cm; 12.4 V; v 50, r -10; pwm 40/60; mode 1;
# inputs 3; kk 0x2D (90 deg); pp 10; ss -5.
LONG = b"*1112135051FF7C32F6283C01032D0AFBEC/"
SHORT_DATA = [0x11, 0x12, 0x13, 0x50, 0x51, 0xFF, 0x7E, 0x9C, 0x0A, 0x88, 0xB0, 0x03, 0x80, 0xB4]


def _short() -> bytes:
    data = [*SHORT_DATA, p.checksum(SHORT_DATA)]
    return b"*" + bytes(data).hex().upper().encode() + b"/"


def test_long_status_every_field() -> None:
    t = p.decode_packet(LONG)
    assert isinstance(t, p.Telemetry)
    assert t.distances_cm == (17, 18, 19, 80, 81, 255)
    assert t.battery_v == pytest.approx(12.4)
    assert (t.speed_pct, t.rotation_pct) == (50, -10)
    assert (t.left_pwm_pct, t.right_pwm_pct) == (40, 60)
    assert t.mode is Mode.MOVE and t.mode.label == "move"
    assert t.digital_inputs == 3
    assert t.azimuth_deg == 90.0
    assert t.path_count == 10 and t.path_cm == pytest.approx(10.3)
    assert t.angle_count == -5 and t.angle_deg == pytest.approx(-10.7)
    assert t.long_form


def test_short_status_every_field() -> None:
    packet = _short()
    assert len(packet) == 32
    t = p.decode_packet(packet)
    assert t.distances_cm == (17, 18, 19, 80, 81, 255)
    assert t.battery_v == pytest.approx(12.6)
    assert (t.speed_pct, t.rotation_pct) == (-100, 10)
    assert (t.left_pwm_pct, t.right_pwm_pct) == (-120, -80)
    assert t.mode is Mode.ROTATE
    assert t.digital_inputs == 0x80
    assert t.azimuth_deg == 360.0
    assert t.path_cm is None and t.angle_deg is None and not t.long_form


def test_unknown_mode_keeps_its_number() -> None:
    data = [*SHORT_DATA[:11], 0x07, *SHORT_DATA[12:]]
    data.append(p.checksum(data))
    t = p.decode_packet(b"*" + bytes(data).hex().encode() + b"/")  # lower-case hex too
    assert int(t.mode) == 7 and t.mode.name == "MODE_07"


def test_scales_are_configurable() -> None:
    t = p.decode_packet(LONG, scales=p.Scales(battery_v_per_unit=0.05, path_cm_per_unit=1.0))
    assert t.battery_v == pytest.approx(6.2)
    assert t.path_cm == 10.0


def test_encode_status_round_trips() -> None:
    packet = p.encode_status([10, 20, 30, 40, 50, 60], 11.9, -30, 15, -45, -15, 2, 5, 270, -7, 100)
    t = p.decode_packet(packet)
    assert t.distances_cm == (10, 20, 30, 40, 50, 60)
    assert t.battery_v == pytest.approx(11.9)
    assert (t.speed_pct, t.rotation_pct, t.left_pwm_pct, t.right_pwm_pct) == (-30, 15, -45, -15)
    assert t.mode is Mode.TRANSLATE and t.azimuth_deg == 270
    assert (t.path_count, t.angle_count) == (-7, 100)
    short = p.encode_status([10] * 6, 12.0, 0, 0, 0, 0, 0, path_count=None, angle_count=None)
    assert len(short) == 32 and not p.decode_packet(short).long_form


@pytest.mark.parametrize(
    ("packet", "reason", "message"),
    [
        (b"#0132ECE2/", Reason.BAD_CHECKSUM, "checksum is E2, expected E1"),
        (LONG.replace(b"EC/", b"ED/"), Reason.BAD_CHECKSUM, "checksum is ED, expected EC"),
        (b"#0132ECE/", Reason.BAD_LENGTH, "command packet has 7 hex digits, expected 8"),
        (LONG[:-3] + b"/", Reason.BAD_LENGTH, "status packet has 32 hex digits, expected 30 or 34"),
        (b"#0132GCE1/", Reason.NON_HEX, "non-hex character 'G' at position 5"),
        (b"#0132ECE1", Reason.BAD_LENGTH, "does not end with '/'"),
        (b"0132ECE1/", Reason.STRAY, "a command starts with '#'"),
        (b"", Reason.BAD_LENGTH, "empty packet"),
    ],
)
def test_decode_says_exactly_what_is_wrong(packet: bytes, reason: Reason, message: str) -> None:
    with pytest.raises(p.PacketError) as info:
        p.decode_packet(packet)
    assert info.value.error.reason is reason
    assert message in str(info.value)


def test_checksum_verification_can_be_turned_off() -> None:
    bad = LONG.replace(b"EC/", b"00/")
    assert p.decode_packet(bad, verify_checksum=False).distances_cm[0] == 17
    parser = p.FrameParser(verify_checksum=False)
    assert len(parser.feed(bad)) == 1


# ------------------------------------------------------------------ parser


def test_parser_counts_every_reason_and_resynchronises() -> None:
    parser = p.FrameParser()
    stream = (
        b"noise"  # stray
        + b"#0132ECE2/"  # bad checksum
        + b"*123"  # cut short by the next start byte
        + LONG
        + b"#01ZZECE1/"  # non-hex
        + b"#0132/"  # bad length
        + b"*"
        + b"0" * 40  # overlong (no end byte)
        + b"\r\n"  # line end: not counted
        + p.stop()
    )
    frames = parser.feed(stream)
    assert [type(f).__name__ for f in frames] == ["Telemetry", "CommandPacket"]
    assert frames[0].raw == LONG and frames[1].raw == b"#00000000/"
    e = parser.errors
    assert e[Reason.BAD_CHECKSUM] == 1
    assert e[Reason.NON_HEX] == 1
    assert e[Reason.BAD_LENGTH] == 2
    assert e[Reason.OVERLONG] == 1
    assert e[Reason.STRAY] == 2  # "noise" and the 6 zeros left after the overlong frame
    assert parser.frames_ok == 2


def test_parser_handles_any_split() -> None:
    stream = LONG + b"xx" + p.move(10, 10) + _short()
    for size in range(1, len(stream) + 1):
        parser = p.FrameParser()
        frames = []
        for i in range(0, len(stream), size):
            frames += parser.feed(stream[i : i + size])
        assert [f.raw for f in frames] == [LONG, p.move(10, 10), _short()], size


def test_partial_frame_waits_then_reset_forgets_it() -> None:
    parser = p.FrameParser()
    assert parser.feed(LONG[:20]) == []
    assert parser.error_total == 0
    parser.reset()
    assert parser.feed(LONG[20:]) == []  # the tail alone is stray bytes
    assert parser.errors[Reason.STRAY] == 1
    assert parser.feed(LONG)[0].raw == LONG


_counters = st.one_of(
    st.just((None, None)), st.tuples(st.integers(-128, 127), st.integers(-128, 127))
)
_status = st.builds(
    lambda dist, volts, v, r, lp, rp, mode, inputs, az, counters: p.encode_status(
        dist, volts, v, r, lp, rp, mode, inputs, az, *counters
    ),
    st.lists(st.integers(0, 255), min_size=6, max_size=6),
    st.floats(9.0, 13.0),
    *[st.integers(-100, 100)] * 4,
    st.integers(0, 3),
    st.integers(0, 255),
    st.floats(0, 359),
    _counters,
)
_packets = st.one_of(
    st.builds(p.move, st.integers(-100, 100), st.integers(-100, 100)),
    st.builds(p.rotate, st.integers(-257, 255), st.integers(0, 100)),
    st.builds(p.beep, st.integers(0, 255)),
    _status,
)
_noise = st.binary(max_size=40) | st.sampled_from(
    [b"#", b"*", b"/", b"#12", b"*ABCDEF", b"\x00\xff", b"#0132ECE2/", b"////"]
)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(_noise, _packets), max_size=25),
    st.lists(st.integers(1, 64), min_size=1, max_size=10),
)
def test_garbage_never_raises_and_every_intact_packet_survives(pieces, chunk_sizes) -> None:
    stream = b"".join(noise + packet for noise, packet in pieces)
    parser = p.FrameParser()
    frames = []
    i = 0
    k = 0
    while i < len(stream):
        size = chunk_sizes[k % len(chunk_sizes)]
        frames += parser.feed(stream[i : i + size])
        i += size
        k += 1
    got = iter(f.raw for f in frames)
    for _noise_bytes, packet in pieces:
        # Every valid packet comes out intact, in order (garbage may add frames).
        assert any(raw == packet for raw in got), packet


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=500))
def test_pure_noise_never_raises(data: bytes) -> None:
    parser = p.FrameParser()
    parser.feed(data)
    parser.feed(LONG)
    # After any noise, the next whole packet is decoded.
    assert parser.frames_ok >= 1

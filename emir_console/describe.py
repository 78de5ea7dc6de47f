"""Human-readable text for decoded frames, shared by `decode`, `monitor` and logs."""

from __future__ import annotations

from emir_console.link import LinkStats
from emir_console.protocol import COMMANDS_BY_CODE, CommandPacket, Frame, Telemetry

SENSOR_NAMES = ("aa", "bb", "cc", "dd", "ee", "ff")


def distance_text(distance_cm: int) -> str:
    """A range reading, with out-of-range readings shown as such."""
    if Telemetry.in_range(distance_cm):
        return f"{distance_cm:3.0f}"
    return " >80" if distance_cm > 80 else " <10"


def telemetry_fields(t: Telemetry) -> list[tuple[str, str]]:
    """Every field of a status packet as (label, value with unit)."""
    rows = [
        (f"distance {name}", f"{d} cm" + ("" if Telemetry.in_range(d) else " (out of range)"))
        for name, d in zip(SENSOR_NAMES, t.distances_cm, strict=True)
    ]
    rows += [
        ("battery", f"{t.battery_v:.1f} V"),
        ("speed", f"{t.speed_pct:+d} %"),
        ("rotation", f"{t.rotation_pct:+d} %"),
        ("left PWM", f"{t.left_pwm_pct:+d} %"),
        ("right PWM", f"{t.right_pwm_pct:+d} %"),
        ("mode", f"{int(t.mode)} ({t.mode.label})"),
        ("digital inputs", f"{t.digital_inputs:08b}"),
        ("azimuth", f"{t.azimuth_deg:g} deg"),
    ]
    if t.long_form:
        rows += [
            ("path", f"{t.path_cm:g} cm (counter {t.path_count})"),
            ("angle", f"{t.angle_deg:g} deg (counter {t.angle_count})"),
        ]
    rows.append(("form", "34 hex digits" if t.long_form else "30 hex digits (no counters)"))
    return rows


def command_fields(c: CommandPacket) -> list[tuple[str, str]]:
    """Every field of a command packet as (label, value with unit)."""
    spec = COMMANDS_BY_CODE.get(c.code)
    rows = [("command", f"{c.code:02X} ({c.name})")]
    if spec is None:
        rows += [("AA", f"{c.a:02X}"), ("BB", f"{c.b:02X}")]
        return rows
    for arg, value in zip(spec.args, c.args(), strict=False):
        unit = f" {arg.unit}" if arg.unit else ""
        rows.append((arg.name, f"{value}{unit}"))
    if spec.summary:
        rows.append(("meaning", spec.summary))
    return rows


def frame_fields(frame: Frame) -> list[tuple[str, str]]:
    if isinstance(frame, Telemetry):
        return telemetry_fields(frame)
    return command_fields(frame)


def telemetry_line(t: Telemetry) -> str:
    """One compact line per status packet, for the monitor."""
    ir = " ".join(distance_text(d) for d in t.distances_cm)
    line = (
        f"IR {ir} cm  {t.battery_v:4.1f} V  v {t.speed_pct:+4d} r {t.rotation_pct:+4d} %"
        f"  pwm {t.left_pwm_pct:+4d}/{t.right_pwm_pct:+4d}  {t.mode.label:9s}"
        f"  in {t.digital_inputs:08b}  az {t.azimuth_deg:5.1f}"
    )
    if t.long_form:
        line += f"  path {t.path_cm:7.1f} cm  angle {t.angle_deg:7.1f}"
    return line


def stats_line(s: LinkStats) -> str:
    """One line of link statistics."""
    age = "never" if s.telemetry_age_s is None else f"{s.telemetry_age_s:.2f} s"
    bad = ", ".join(f"{k} {v}" for k, v in s.bad_frames.items() if v)
    line = (
        f"-- {s.name}: {s.state}  {s.packets_per_s:4.1f} pkt/s  rx {s.bytes_rx} B"
        f"  tx {s.bytes_tx} B  bad {s.bad_total}{f' ({bad})' if bad else ''}  age {age}"
    )
    if s.reconnects:
        line += f"  reconnects {s.reconnects}"
    if s.last_error and not s.connected:
        line += f"  last error: {s.last_error}"
    if s.checksum_suspect:
        line += "  WARNING: every packet fails the checksum (firmware may use another rule;"
        line += " try --no-verify-checksum)"
    return line

"""One robot's live state: link, six IR bars, battery, speeds, PWM, mode, inputs."""

from __future__ import annotations

from rich.text import Text

from emir_console.describe import SENSOR_NAMES
from emir_console.formation import FormationMode, SensorPairs
from emir_console.link import LinkState
from emir_console.protocol import IR_MAX_CM, Telemetry
from emir_console.snapshot import STALE_AFTER_S, RobotView
from emir_console.widgets._lines import LinesWidget
from emir_console.widgets._text import bar, robot_colour, robot_label
from emir_console.widgets._text import clip as _clip

BAR_CELLS = 8


class RobotPanel(LinesWidget):
    """A robot's panel, redrawn from each snapshot's :class:`RobotView`.

    Compact mode (``set_compact``, for small terminals with many robots)
    keeps the link, battery, speeds and the formation pair on three lines;
    row mode (``set_row``, for more robots than compact panels leave room
    for) puts the robot on one borderless line.
    """

    DEFAULT_CSS = """
    RobotPanel {
        text-wrap: nowrap;
        text-overflow: ellipsis;
        height: auto;
        border: round $panel-lighten-2;
        border-title-color: $foreground;
        padding: 0 1;
    }
    RobotPanel.-lost { border: round $error; }
    RobotPanel.-warning { border: round $warning; }
    RobotPanel.-row { border: none; padding: 0 0; }
    RobotPanel.-row.-lost { background: $error 25%; }
    RobotPanel.-row.-warning { background: $warning 20%; }
    """

    def __init__(self, name: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.robot = name
        """The robot's name (``red``)."""
        self.view: RobotView | None = None
        """The latest view; None until the first snapshot."""
        self.formation = FormationMode.OFF
        self.pairs = SensorPairs()
        self.row = False
        """One borderless line (many robots): see :meth:`set_row`."""

    def on_mount(self) -> None:
        self.border_title = self.robot

    def show(self, view: RobotView, formation: FormationMode) -> None:
        """Take a new snapshot of this robot and redraw."""
        self.view = view
        self.formation = formation
        lost = view.link.state is not LinkState.CONNECTED or (
            view.telemetry_age_s is not None and view.telemetry_age_s > STALE_AFTER_S
        )
        self.set_class(lost, "-lost")
        self.set_class(not lost and (view.battery != "ok" or bool(view.guard)), "-warning")
        title = f"{self.robot} · {view.role}{_calibration_word(view)}"
        if self.border_title != title:
            self.border_title = title
        subtitle = self._link_word(view)
        if self.border_subtitle != subtitle:
            self.border_subtitle = subtitle
        self.redraw()

    def set_row(self, row: bool) -> None:
        """One line per robot: name, link, battery, speeds, command, the pair, the guard."""
        if row != self.row:
            self.row = row
            self.set_class(row, "-row")
            self.redraw()

    def get_content_height(self, container, viewport, width: int) -> int:
        if self.row:
            return 1
        return 3 if self.compact else 6

    # ---------------------------------------------------------------- render

    def _link_word(self, view: RobotView) -> str:
        state = view.link.state
        if state is LinkState.CONNECTED:
            age = view.telemetry_age_s
            if age is None:
                return "connected, no telemetry yet"
            return "connected" if age <= STALE_AFTER_S else f"silent {age:.1f} s"
        return str(state)

    def build(self) -> Text:
        view = self.view
        if view is None:
            return Text.assemble(robot_label(self.robot), "  waiting for the first snapshot…")
        if self.row:
            return _clip(self._row_line(view))
        lines = [self._link_line(view)]
        t = view.telemetry
        if t is None:
            lines.append(Text("no telemetry yet", style="dim"))
            return _clip(Text("\n").join(lines))
        if self.compact:
            lines += [self._battery_line(view, t), self._pair_line(t)]
        else:
            lines += self._ir_lines(t)
            lines += [self._battery_line(view, t), self._mode_line(view, t)]
        return _clip(Text("\n").join(lines))

    def _row_line(self, view: RobotView) -> Text:
        """The robot on one line, most urgent first: its name and role, the link if it
        is not well, the command, the formation pair, the battery, the reported speeds
        (what a 40-column half of 80 × 24 cuts is the least needed)."""
        role = "lead" if view.role == "leader" else view.role.replace("follower ", "f")
        line = Text.assemble(robot_label(self.robot), (f" {role:<4}", "dim"))
        word = self._link_word(view)
        if word != "connected":
            line.append(f" {word}", style=f"bold {self.colour('error', 'red')}")
        t = view.telemetry
        if t is None:
            return line
        cmd = "stop" if view.command is None else f"{view.command[0]:+d}/{view.command[1]:+d}"
        line.append(f" {cmd + ('' if view.sent else ' (not sent)'):<7}", style="bold")
        if view.guard:
            line.append(f" GUARD {view.guard[0]}", style=f"bold {self.colour('warning', 'yellow')}")
        for i in self._pair() or (1, 2):
            d = t.distances_cm[i]
            shown = f"{d:2.0f}" if Telemetry.in_range(d) else (">80" if d > IR_MAX_CM else "<10")
            line.append(f" {SENSOR_NAMES[i]}", style="dim")
            line.append(shown)
        battery = f"bold {self.colour('warning', 'yellow')}" if view.battery != "ok" else ""
        line.append(f" {t.battery_v:4.1f}V", style=battery)
        line.append(f" v{t.speed_pct:+d} r{t.rotation_pct:+d}", style="dim")
        return line

    def _link_line(self, view: RobotView) -> Text:
        s = view.link
        age_s = view.telemetry_age_s
        # Fresh ages flicker every snapshot; only a late packet is worth a number.
        age = "—" if age_s is None else ("≤0.2 s" if age_s <= 0.2 else f"{age_s:.1f} s")
        style = "" if s.state is LinkState.CONNECTED else f"bold {self.colour('error', 'red')}"
        text = Text.assemble(
            ("●", robot_colour(self.robot)),
            f" {s.packets_per_s:3.0f} pkt/s  age {age}  bad {s.bad_total}",
        )
        if s.state is not LinkState.CONNECTED:
            text.append(f"  {s.state}", style=style)
        if s.checksum_suspect:
            text.append("  checksums all fail!", style=f"bold {self.colour('error', 'red')}")
        elif s.state is not LinkState.CONNECTED and s.last_error:
            text.append(f"  {s.last_error}", style="dim")
        return text

    def _pair(self) -> tuple[int, ...]:
        if self.formation is FormationMode.OFF:
            return ()
        return self.pairs.pair(self.formation)

    def _ir_cell(self, index: int, distance_cm: int) -> Text:
        highlight = index in self._pair()
        label_style = f"bold {self.colour('accent', 'yellow')}" if highlight else "dim"
        cell = Text(SENSOR_NAMES[index], style=label_style)
        if Telemetry.in_range(distance_cm):
            cell.append(" " + bar(distance_cm / IR_MAX_CM, BAR_CELLS))
            cell.append(f" {distance_cm:3.0f}")
        else:
            word = ">80" if distance_cm > IR_MAX_CM else "<10"
            cell.append(" " + "·" * BAR_CELLS, style="dim")
            cell.append(f" {word}", style="dim italic")
        return cell

    def _ir_lines(self, t: Telemetry) -> list[Text]:
        d = t.distances_cm
        # Left column: front-left corner, front-left, front-right; right: sides and rear.
        return [
            Text.assemble(self._ir_cell(i, d[i]), "  ", self._ir_cell(i + 3, d[i + 3]))
            for i in range(3)
        ]

    def _pair_line(self, t: Telemetry) -> Text:
        pair = self._pair() or (1, 2)
        return Text("  ").join(self._ir_cell(i, t.distances_cm[i]) for i in pair)

    def _battery_line(self, view: RobotView, t: Telemetry) -> Text:
        if view.battery == "critical":  # the loop's band (snapshot.battery_band)
            style = f"bold reverse {self.colour('error', 'red')}"
        elif view.battery == "warning":
            style = f"bold {self.colour('warning', 'yellow')}"
        else:
            style = ""
        cmd = "stop" if view.command is None else f"{view.command[0]:+d}/{view.command[1]:+d}"
        if not view.sent:
            cmd += " (not sent)"
        line = Text.assemble(
            (f"{t.battery_v:4.1f} V", style),
            f"  v {t.speed_pct:+4d} r {t.rotation_pct:+4d} %",
            "  cmd ",
            (cmd, "bold"),
        )
        if view.guard:
            # The guard overrode what was asked: say so where the command is read.
            line.append(
                f"  GUARD {view.guard[0]}", style=f"bold {self.colour('warning', 'yellow')}"
            )
        return line

    def _mode_line(self, view: RobotView, t: Telemetry) -> Text:
        return Text.assemble(
            (f"{t.mode.label:<9}", "bold"),
            (" pwm ", "dim"),
            f"{t.left_pwm_pct:+4d}/{t.right_pwm_pct:+4d}",
            ("  in ", "dim"),
            f"{t.digital_inputs:08b}",
        )


def _calibration_word(view: RobotView) -> str:
    """The title's word: " · calibrated", or for a follower " · uncalibrated": its
    pair's own offsets are then a gap error no ranger of the pair sees, up to 3 cm
    (README, "Calibrate the rangers first"). The leader holds no gap of its own."""
    if view.calibrated:
        return " · calibrated"
    return "" if view.role == "leader" else " · uncalibrated"

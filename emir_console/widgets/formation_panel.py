"""The formation at a glance: mode, controller, measured gap and plate angle, the
estimate's relative heading, time in formation, PID terms, state, loop rate."""

from __future__ import annotations

from rich.text import Text

from emir_console.formation import (
    REFERENCE_GAP_CM,
    ControlState,
    ControlTerms,
    FormationMode,
    PidTerms,
)
from emir_console.metrics import MeasuredView
from emir_console.snapshot import LoopSnapshot
from emir_console.widgets._lines import LinesWidget
from emir_console.widgets._text import clip as _clip
from emir_console.widgets._text import number, robot_label


class FormationPanel(LinesWidget):
    """Shows each follower's controller terms from the snapshot."""

    DEFAULT_CSS = """
    FormationPanel {
        text-wrap: nowrap;
        text-overflow: ellipsis;
        height: auto;
        border: round $primary;
        border-title-color: $foreground;
        border-title-style: bold;
        padding: 0 1;
    }
    FormationPanel.-broken { border: heavy $error; }
    FormationPanel.-off { border: round $panel-lighten-2; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.snapshot: LoopSnapshot | None = None
        self.row = False
        """One line per follower (many robots): see :meth:`set_row`."""

    def show(self, snapshot: LoopSnapshot) -> None:
        self.snapshot = snapshot
        self.set_class(snapshot.broken is not None, "-broken")
        self.set_class(snapshot.formation is FormationMode.OFF, "-off")
        title = f"formation {snapshot.formation} · {snapshot.controller}"
        if self.border_title != title:
            self.border_title = title
        self.redraw()

    def get_content_height(self, container, viewport, width: int) -> int:
        snap = self.snapshot
        followers = 1 if snap is None else max(1, len(snap.robots) - 1)
        return 1 + self._per_follower * followers

    def set_row(self, row: bool) -> None:
        """One line per follower: its name, state, gap, plate angle and heading."""
        if row != self.row:
            self.row = row
            self.redraw()

    @property
    def _per_follower(self) -> int:
        if self.row:
            return 1
        return 2 if self.compact else 5

    def build(self) -> Text:
        snap = self.snapshot
        if snap is None:
            return Text("starting…", style="dim")
        lines = [self._status_line(snap)]
        for view in snap.robots[1:]:
            lines += self._follower_lines(view.name, view.terms, view.measured)
        return _clip(Text("\n").join(lines))

    def _status_line(self, snap: LoopSnapshot) -> Text:
        line = self._status_words(snap)
        if snap.period_s:
            jitter_ms = (snap.jitter_s or 0.0) * 1000
            line.append(f"  loop {1 / snap.period_s:3.1f} Hz ±{jitter_ms:.0f} ms", style="dim")
        return line

    def _status_words(self, snap: LoopSnapshot) -> Text:
        if snap.broken:
            return Text(snap.broken, style=f"bold {self.colour('error', 'red')}")
        if snap.holding:
            return Text(snap.holding, style=f"bold {self.colour('warning', 'yellow')}")
        if snap.formation is FormationMode.OFF:
            return Text("off: followers hold still · b behind  n beside", style="dim")
        return Text.assemble(("on", "bold"), f" · ref {REFERENCE_GAP_CM:g} cm")

    def _state_style(self, state: ControlState) -> str:
        return {
            ControlState.TRACKING: f"bold {self.colour('success', 'green')}",
            ControlState.CORRECTING: f"bold {self.colour('accent', 'yellow')}",
            ControlState.LEADER_LOST: f"bold reverse {self.colour('error', 'red')}",
            ControlState.MOVING: f"bold {self.colour('accent', 'yellow')}",
            ControlState.STOPPED: "bold",
        }.get(state, "")

    def _follower_lines(
        self, name: str, terms: ControlTerms | None, measured: MeasuredView | None
    ) -> list[Text]:
        head = robot_label(name)
        per = self._per_follower
        if terms is None:
            head.append("  stopped", style="dim")
            return [head] + [Text("")] * (per - 1)
        head.append("  ")
        head.append(str(terms.state), style=self._state_style(terms.state))
        if terms.reason and terms.state is not ControlState.TRACKING:
            head.append(f"  {terms.reason}", style="dim")
        measures = self._measures_line(terms, measured)
        if self.row:
            row = robot_label(name)
            row.append(" ")
            row.append(str(terms.state), style=self._state_style(terms.state))
            row.append(" ")
            return [row + measures]
        if self.compact:
            return [head, measures]
        return [
            head,
            measures,
            self._figures_line(measured),
            self._terms_line("dist ", terms.distance),
            self._terms_line("angle", terms.angle),
        ]

    @staticmethod
    def _measures_line(terms: ControlTerms, measured: MeasuredView | None) -> Text:
        """The rangers' filtered gap and plate angle, and the estimate's relative heading."""
        sample = None if measured is None else measured.latest
        line = Text("gap ", style="dim")
        if sample is not None and sample.valid:
            line.append(number(sample.gap_cm, 4, 1))
            line.append(" cm")
            line.append(" plate ", style="dim")
            line.append(_degrees(sample.plate_angle_deg))
        else:
            why = "no reading" if sample is None else sample.why
            line.append(f" —  ({why})", style="dim italic")
        line.append(" heading ", style="dim")
        line.append(_degrees(terms.relative_heading_deg))
        return line

    @staticmethod
    def _figures_line(measured: MeasuredView | None) -> Text:
        """Time in formation, the gap's RMS error and losses so far, from the rangers."""
        if measured is None or measured.in_formation_pct is None:
            return Text("in formation —  (no valid reading yet)", style="dim")
        rms = measured.gap_rms_cm
        line = Text.assemble(
            ("in formation ", "dim"),
            (f"{measured.in_formation_pct:3.0f}%", "bold"),
            ("  rms ", "dim"),
            f"{rms:.1f} cm" if rms is not None else "—",
        )
        if measured.loss_events:
            line.append(f"  lost {measured.loss_events}×", style="bold")
        return line

    @staticmethod
    def _terms_line(label: str, t: PidTerms) -> Text:
        """The output first, then its terms: at 80 columns the line is cut at about 36
        characters, and after the terms it was the output that was cut."""
        return Text.assemble(
            (label, "dim"),
            (" →", "dim"),
            (f"{t.output:+4.0f} %", "bold"),
            (" ", ""),
            (f" e{t.error:+.1f} P{t.p:+.0f} I{t.i:+.0f} D{t.d:+.0f}", "dim"),
        )


def _degrees(value: float | None) -> str:
    """Whole degrees with a sign: the rangers' noise is a few degrees."""
    return "  —" if value is None else f"{value:+3.0f}°"

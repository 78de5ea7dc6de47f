"""A light live time plot: one signal against a reference line or tolerance band.

Drawn with braille dots (2 × 4 per cell) over the last ``window_s`` seconds,
downsampled to the widget's width, redrawn only when asked. This costs a
fraction of a general plotting widget (see field-notes, "Plots"), which
matters over SSH.
"""

from __future__ import annotations

import math
from collections import deque

from rich.text import Text

from emir_console.widgets._lines import LinesWidget

_BRAILLE_BASE = 0x2800
# Dot bits by (row 0..3, column 0..1) inside one braille cell.
_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))


class TimePlot(LinesWidget):
    """The last ``window_s`` of a signal, with a reference line and a band."""

    DEFAULT_CSS = """
    TimePlot {
        height: 6;
        border: round $panel-lighten-2;
        border-title-color: $foreground;
    }
    """

    def __init__(
        self,
        title: str,
        *,
        unit: str,
        reference: float,
        band: float,
        span: tuple[float, float],
        window_s: float = 30.0,
        id: str | None = None,
    ) -> None:
        super().__init__(id=id)
        self.title = title
        self.unit = unit
        self.reference = reference
        """Drawn as a line (the gap's 17 cm, the bearing's 0°)."""
        self.band = band
        """Half-width of the tolerance band around the reference (shaded)."""
        self.span = span
        """The y range shown (values beyond are drawn on the edge)."""
        self.window_s = window_s
        self.samples: deque[tuple[float, float | None]] = deque(maxlen=2000)

    def on_mount(self) -> None:
        self.border_title = self.title
        band = f" ±{self.band:g}" if self.band else ""
        self.border_subtitle = (
            f"ref {self.reference:g}{band} {self.unit} · last {self.window_s:.0f} s"
        )

    def add(self, t_s: float, value: float | None) -> None:
        """Append a sample (None: no measurement, drawn as a gap)."""
        self.samples.append((t_s, value))
        while self.samples and t_s - self.samples[0][0] > self.window_s:
            self.samples.popleft()

    def clear(self) -> None:
        self.samples.clear()
        self.redraw()

    def build(self) -> Text:
        return self._draw(max(4, self.size.width), max(1, self.size.height))

    def _row_of(self, value: float, dots_high: int) -> int:
        low, high = self.span
        fraction = (min(high, max(low, value)) - low) / (high - low)
        return round((1.0 - fraction) * (dots_high - 1))

    def _draw(self, width: int, height: int) -> Text:
        dots_wide, dots_high = width * 2, height * 4
        cells = [[0] * width for _ in range(height)]
        if self.samples:
            t_end = self.samples[-1][0]
            t_start = t_end - self.window_s
            columns: list[list[float]] = [[] for _ in range(dots_wide)]
            for t_s, value in self.samples:
                if value is None or not math.isfinite(value):
                    continue
                col = int((t_s - t_start) / self.window_s * (dots_wide - 1))
                if 0 <= col < dots_wide:
                    columns[col].append(value)
            previous: int | None = None
            for col, values in enumerate(columns):
                if not values:
                    previous = None
                    continue
                # Min and max of the column keep spikes visible after downsampling.
                rows = [self._row_of(min(values), dots_high), self._row_of(max(values), dots_high)]
                if previous is not None:
                    rows.append(previous)
                top, bottom = min(rows), max(rows)
                for row in range(top, bottom + 1):
                    cells[row // 4][col // 2] |= _DOTS[row % 4][col % 2]
                previous = self._row_of(values[-1], dots_high)
        ref_row = self._row_of(self.reference, dots_high) // 4
        band_rows = {
            self._row_of(self.reference + self.band, dots_high) // 4,
            self._row_of(self.reference - self.band, dots_high) // 4,
        }
        theme = self.app.current_theme
        line_colour = theme.primary or "cyan"
        band_style = f"on {theme.panel or '#303030'}" if theme.panel else ""
        text = Text()
        line_style = f"bold {line_colour}"
        for y, row in enumerate(cells):
            in_band = min(band_rows) <= y <= max(band_rows)
            blank = ("·", "dim") if y == ref_row else (" ", band_style if in_band else "")
            # One span per run of same-styled cells: far fewer escape codes to send.
            run, run_style = [], None
            for cell in row:
                char, style = (chr(_BRAILLE_BASE + cell), line_style) if cell else blank
                if style != run_style and run:
                    text.append("".join(run), style=run_style)
                    run = []
                run_style = style
                run.append(char)
            if run:
                text.append("".join(run), style=run_style)
            if y < height - 1:
                text.append("\n")
        return text

"""A widget drawn as lines of text that repaints only the lines that changed."""

from __future__ import annotations

from rich.text import Text
from textual.geometry import Region
from textual.widget import Widget

from emir_console.widgets._text import ChangedLines


class LinesWidget(Widget):
    """Subclasses build their whole text in :meth:`build`; :meth:`redraw` sends the changes.

    A plain widget refresh re-sends every line of the widget; most of a panel
    does not change between two snapshots, and over SSH that difference is
    most of the bandwidth (see benchmarks/console_load.py).
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self._text: Text | None = None
        self._lines = ChangedLines()
        self.compact = False
        """Fewer lines, for small terminals (what that means is the subclass's)."""

    def build(self) -> Text:
        """The widget's full text now."""
        raise NotImplementedError

    def redraw(self) -> None:
        """Rebuild the text; repaint only the lines that changed (all if their count did)."""
        self._text = self.build()
        changed = self._lines.changed(self._text)
        if changed is None:
            self.refresh(layout=True)
        elif changed:
            width = self.size.width
            self.refresh(*(Region(0, y, width, 1) for y in changed))

    def set_compact(self, compact: bool) -> None:
        if compact != self.compact:
            self.compact = compact
            self.redraw()

    def on_resize(self) -> None:
        self._text = None
        self._lines = ChangedLines()

    def render(self) -> Text:
        if self._text is None:
            self._text = self.build()
            self._lines.changed(self._text)
        return self._text

    def colour(self, attribute: str, fallback: str) -> str:
        """A colour of the current theme (``error``, ``warning``…), or ``fallback``."""
        return getattr(self.app.current_theme, attribute, None) or fallback

"""Small text-drawing helpers shared by the widgets (bars, signed numbers, colours)."""

from __future__ import annotations

from rich.text import Text

from emir_console.robots import robot_colour

_EIGHTHS = " ▏▎▍▌▋▊▉"


def bar(fraction: float, width: int) -> str:
    """A horizontal bar of ``width`` cells filled to ``fraction`` (eighth-cell steps)."""
    fraction = max(0.0, min(1.0, fraction))
    eighths = round(fraction * width * 8)
    full, part = divmod(eighths, 8)
    text = "█" * full + (_EIGHTHS[part] if part and full < width else "")
    return text.ljust(width)


def robot_label(name: str) -> Text:
    """The robot's name with a dot in its plate colour."""
    return Text.assemble(("● ", robot_colour(name)), (name, "bold"))


def signed(value: float | None, width: int = 4, digits: int = 0) -> str:
    if value is None:
        return "—".rjust(width)
    return f"{value:+{width}.{digits}f}"


def number(value: float | None, width: int = 5, digits: int = 1) -> str:
    if value is None:
        return "—".rjust(width)
    return f"{value:{width}.{digits}f}"


def clip(text: Text) -> Text:
    """Lines end in an ellipsis rather than wrap: panels keep their shape on small screens."""
    text.no_wrap = True
    text.overflow = "ellipsis"
    return text


def line_keys(text: Text) -> list[tuple]:
    """A comparable key per line of ``text`` (its characters and styles)."""
    return [
        (line.plain, tuple((s.start, s.end, str(s.style)) for s in line.spans))
        for line in text.split("\n", allow_blank=True)
    ]


class ChangedLines:
    """Remembers a widget's last lines; says which lines a new text changes.

    Refreshing only those lines is what keeps the console within what an SSH
    link carries: a widget refresh re-sends every line of the widget, though
    most of a panel (labels, a far sensor) does not change between snapshots.
    """

    def __init__(self) -> None:
        self.keys: list[tuple] = []

    def changed(self, text: Text) -> list[int] | None:
        """Indices of changed lines, or None if the line count changed (full refresh)."""
        keys = line_keys(text)
        old, self.keys = self.keys, keys
        if len(old) != len(keys):
            return None
        return [y for y, (a, b) in enumerate(zip(old, keys, strict=True)) if a != b]

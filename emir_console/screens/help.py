"""The help screen: the key table, generated from the app's own bindings.

Each binding that an operator should know carries its help text as its
``tooltip``; the table is built from those, so the keys on screen are the keys
that work. The prose around it explains latching, the gamepad and the warnings.
"""

from __future__ import annotations

from collections.abc import Iterable

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Markdown

from emir_console.snapshot import (
    BATTERY_CRITICAL_V,
    BATTERY_CUTOUT_V,
    BATTERY_WARNING_V,
    STALE_AFTER_S,
)

KEY_NAMES = {
    "up": "↑",
    "down": "↓",
    "left": "←",
    "right": "→",
    "space": "Space",
    "question_mark": "?",
    "escape": "Esc",
    "f1": "F1",
}

INTRO = """\
# emir-console keys

**Driving the leader** — terminals send no key-release events, so the keys
*latch* a set-point (as TurtleBot teleop): each press steps it and it stays
until changed. The current X/Y and the leader's `v`/`r` are always shown in
the bottom line. After any stop — Space, a broken formation, a lost link, the
end of a switch's move — the leader moves again only once the stick or
set-point has come back to neutral.

A gamepad's left stick (or the eMIR phone app, `--joystick URL`) takes over
while it is off-centre; letting go stops the leader. Gamepad buttons: A stop,
B behind, X beside, Y beep, Back formation off, Start turn off (asks first).
"""

WARNINGS = """\
**Warnings**: a red panel border means the robot's link is down or its
telemetry is older than {stale:g} s; yellow, its battery is below {warn:.1f} V
(at {crit:.1f} V it turns red: the robot cuts out at {cut:.1f} V). "formation
broken" means a member went silent or unreachable: every robot was stopped; fix
the cause, then press b or n (or o to drive the leader alone).
"""


def key_label(key: str) -> str:
    """How a Textual key name is written for people: ``ctrl+c`` → ``Ctrl+C``."""
    if key.startswith("ctrl+"):
        return "Ctrl+" + key_label(key.removeprefix("ctrl+")).upper()
    return KEY_NAMES.get(key, key)


def key_rows(bindings: Iterable[Binding]) -> list[tuple[str, str]]:
    """(keys, help) for each action with help text, in binding order; bindings of the
    same action (q and Ctrl+C) share a row."""
    rows: dict[str, tuple[list[str], str]] = {}
    for binding in bindings:
        if not binding.tooltip:
            continue
        keys, _ = rows.setdefault(binding.action, ([], binding.tooltip))
        keys += [key_label(k.strip()) for k in binding.key.split(",")]
    return [(" / ".join(keys), text) for keys, text in rows.values()]


def help_markdown(bindings: Iterable[Binding]) -> str:
    """The whole help page for these bindings."""
    table = ["| key | does |", "| --- | --- |"]
    table += [f"| {keys} | {text} |" for keys, text in key_rows(bindings)]
    # Textual's own binding, not in the console's list: its row, said here.
    table.append(
        "| Ctrl+P | the command palette: every action above by name, the turn limit,"
        " the theme; type without spaces (over it and every dialog the keys do not drive,"
        " and Space stops) |"
    )
    warnings = WARNINGS.format(
        stale=STALE_AFTER_S, warn=BATTERY_WARNING_V, crit=BATTERY_CRITICAL_V, cut=BATTERY_CUTOUT_V
    )
    return "\n".join([INTRO, *table, "", warnings])


class HelpScreen(ModalScreen[None]):
    """The key scheme and what each warning means."""

    DEFAULT_CSS = """
    HelpScreen { align: center top; }
    HelpScreen > VerticalScroll {
        width: 90%; max-width: 100; height: 80%; margin-top: 1;
        border: round $primary; background: $surface; padding: 0 1;
    }
    """
    BINDINGS = [Binding("escape,q,question_mark,f1", "dismiss", "Close")]

    def __init__(self, bindings: Iterable[Binding]) -> None:
        super().__init__()
        self.text = help_markdown(bindings)

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Markdown(self.text)

    def action_dismiss(self) -> None:  # type: ignore[override]
        self.dismiss(None)

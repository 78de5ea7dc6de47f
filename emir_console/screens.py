"""Modal screens: confirm turn-off, the help screen, live gain tuning."""

from __future__ import annotations

from typing import Any

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Markdown

from emir_console.gains import GainError, tunable, with_value
from emir_console.snapshot import (
    BATTERY_CRITICAL_V,
    BATTERY_CUTOUT_V,
    BATTERY_WARNING_V,
    STALE_AFTER_S,
)

HELP = """\
# emir-console keys

**Driving the leader** — terminals send no key-release events, so the keys
*latch* a set-point (as TurtleBot teleop): each press steps it and it stays
until changed. The current X/Y and the leader's `v`/`r` are always shown in
the bottom line.

| key | does |
| --- | --- |
| ↑ / w, ↓ / s | speed Y ± 10 % |
| ← / a, → / d | turn X ± 20 (left is +) |
| c | turn back to straight (X = 0) |
| Space | **stop everything**: set-point to zero, every robot stopped, formation off |

A gamepad's left stick (or the eMIR phone app, `--joystick URL`) takes over
while it is off-centre; letting go stops the leader. Gamepad buttons: A stop,
B behind, X beside, Y beep, Back formation off, Start turn off (asks first).

After any stop — Space, a broken formation, a lost link — the leader moves
again only once the stick or set-point has come back to neutral.

| key | does |
| --- | --- |
| b / n / o | formation behind / beside / off (b or n also re-arms a broken formation) |
| t | switch controller (default ↔ thesis) |
| g | tune the controller's gains live (and save them to the config) |
| h | every robot beeps |
| x | turn every robot off (asks first) |
| r | start / stop recording a log (`emir-console replay FILE`) |
| v | arena view (simulator only) |
| Ctrl+P | command palette: every action, themes |
| q | quit: every robot is stopped first |

**Warnings**: a red panel border means the robot's link is down or its
telemetry is older than {stale:g} s; yellow, its battery is below {warn:.1f} V (at {crit:.1f} V
it turns red: the robot cuts out at {cut:.1f} V). "formation broken" means a
member went silent or unreachable: every robot was stopped; fix the cause,
then press b or n (or o to drive the leader alone).
"""


class ConfirmScreen(ModalScreen[bool]):
    """A yes/no question; Enter or y confirms, Escape or n cancels."""

    DEFAULT_CSS = """
    ConfirmScreen { align: center middle; }
    ConfirmScreen > Vertical {
        width: 60; height: auto; padding: 1 2;
        border: heavy $error; background: $surface;
    }
    ConfirmScreen Horizontal { height: auto; align: center middle; margin-top: 1; }
    ConfirmScreen Button { margin: 0 2; }
    """
    BINDINGS = [
        Binding("y", "answer(True)", "Yes"),
        Binding("n,escape", "answer(False)", "No"),
    ]

    def __init__(self, question: str, yes: str = "Yes") -> None:
        super().__init__()
        self.question = question
        self.yes = yes

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.question)
            with Horizontal():
                yield Button(f"{self.yes} (y)", variant="error", id="yes")
                yield Button("Cancel (n)", variant="primary", id="no")

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")

    def action_answer(self, answer: bool) -> None:
        self.dismiss(answer)


class HelpScreen(ModalScreen[None]):
    """The key scheme and what each warning means."""

    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > VerticalScroll {
        width: 90%; max-width: 100; height: 90%;
        border: round $primary; background: $surface; padding: 0 1;
    }
    """
    BINDINGS = [Binding("escape,q,question_mark,f1", "dismiss", "Close")]

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Markdown(
                HELP.format(
                    stale=STALE_AFTER_S,
                    warn=BATTERY_WARNING_V,
                    crit=BATTERY_CRITICAL_V,
                    cut=BATTERY_CUTOUT_V,
                )
            )

    def action_dismiss(self) -> None:  # type: ignore[override]
        self.dismiss(None)


class GainsScreen(ModalScreen[tuple[str, Any] | None]):
    """Edit the current controller's numbers; Apply returns ("apply"|"save", config)."""

    DEFAULT_CSS = """
    GainsScreen { align: center middle; }
    GainsScreen > Vertical {
        width: 90%; max-width: 90; height: 90%;
        border: round $primary; background: $surface; padding: 0 1;
    }
    GainsScreen Grid { grid-size: 2; grid-columns: 1fr 16; height: auto; grid-gutter: 0 1; }
    GainsScreen Grid Label { padding: 1 0 0 0; }
    GainsScreen Horizontal { height: auto; align: center middle; }
    GainsScreen #error { color: $error; height: auto; }
    """
    BINDINGS = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, controller: str, config: Any) -> None:
        super().__init__()
        self.controller = controller
        self.config = config
        self.values = tunable(config)

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(
                f"[b]{self.controller}[/b] gains — applied live; Save also writes the config"
            )
            with VerticalScroll(), Grid():
                for path, value in self.values.items():
                    yield Label(path)
                    yield Input(str(value), id=f"gain-{path.replace('.', '--')}")
            yield Label("", id="error")
            with Horizontal():
                yield Button("Apply", variant="primary", id="apply")
                yield Button("Apply + save", variant="success", id="save")
                yield Button("Cancel", id="cancel")

    def _collect(self) -> Any:
        config = self.config
        for path, old in self.values.items():
            text = self.query_one(f"#gain-{path.replace('.', '--')}", Input).value.strip()
            try:
                value = float(text)
            except ValueError:
                raise GainError(f"{path} = {text!r} is not a number") from None
            if value != old:
                config = with_value(config, path, value)
        return config

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "cancel":
            self.dismiss(None)
            return
        try:
            config = self._collect()
        except GainError as exc:
            self.query_one("#error", Label).update(str(exc))
            return
        self.dismiss((event.button.id or "apply", config))

    def action_cancel(self) -> None:
        self.dismiss(None)

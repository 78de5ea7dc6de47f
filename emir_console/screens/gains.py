"""Tune the current controller's numbers live, and save them to the config file."""

from __future__ import annotations

from typing import Any

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Collapsible, Input, Label

from emir_console.gains import GainError, split_tuning, tunable, with_value


class GainsScreen(ModalScreen[tuple[str, Any] | None]):
    """Edit the current controller's numbers; Apply returns ("apply"|"save", config)."""

    DEFAULT_CSS = """
    /* Top-aligned, 80 % high: the bottom rows stay free for toasts. */
    GainsScreen { align: center top; }
    GainsScreen > Vertical {
        width: 90%; max-width: 90; height: 80%; margin-top: 1;
        border: round $primary; background: $surface; padding: 0 1;
    }
    GainsScreen Grid { grid-size: 2; grid-columns: 1fr 16; height: auto; grid-gutter: 0 1; }
    GainsScreen Grid Label { padding: 1 0 0 0; }
    GainsScreen Horizontal { height: auto; align: center middle; }
    GainsScreen #error { color: $error; height: auto; }
    GainsScreen Collapsible { padding: 0; border-top: none; }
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
            tuning, advanced = split_tuning(self.values)
            with VerticalScroll():
                with Grid(id="tuning"):
                    yield from self._rows(tuning)
                with (
                    Collapsible(
                        title=f"Advanced: geometry, noise models, thresholds ({len(advanced)})",
                        collapsed=True,
                        id="advanced",
                    ),
                    Grid(),
                ):
                    yield from self._rows(advanced)
            yield Label("", id="error")
            with Horizontal():
                yield Button("Apply", variant="primary", id="apply")
                yield Button("Apply + save", variant="success", id="save")
                yield Button("Cancel", id="cancel")

    @staticmethod
    def _rows(values: dict[str, float]):
        for path, value in values.items():
            yield Label(path)
            yield Input(str(value), id=f"gain-{path.replace('.', '--')}")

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

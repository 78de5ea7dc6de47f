"""Tune the current controller's numbers live, and save them to the config file."""

from __future__ import annotations

from typing import Any

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Collapsible, Input, Label

from emir_console.gains import GainError, split_tuning, tunable, with_value


class GainInput(Input):
    """A gain's field: numbers only, and Space is never part of one, so Space stays the
    console's stop key while a field has the focus (an Input takes every printable key,
    and a field that took the space kept the robots driving under the dialog)."""

    def __init__(self, value: str, *, id: str) -> None:
        super().__init__(value, type="number", id=id)

    def check_consume_key(self, key: str, character: str | None) -> bool:
        return key != "space" and super().check_consume_key(key, character)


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
        self._advanced: dict[str, float] = {}
        """The advanced numbers, whose fields are made when their section is first opened
        (a field per number, ~200 of them, made the dialog take seconds to open)."""

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(
                f"[b]{self.controller}[/b] gains — applied live; Save also writes the config"
            )
            tuning, self._advanced = split_tuning(self.values)
            with VerticalScroll():
                with Grid(id="tuning"):
                    yield from self._rows(tuning)
                with Collapsible(
                    title=f"Advanced: geometry, noise models, thresholds ({len(self._advanced)})",
                    collapsed=True,
                    id="advanced",
                ):
                    yield Grid(id="advanced-fields")
            yield Label("", id="error")
            with Horizontal():
                yield Button("Apply", variant="primary", id="apply")
                yield Button("Apply + save", variant="success", id="save")
                yield Button("Cancel", id="cancel")

    @staticmethod
    def _rows(values: dict[str, float]):
        for path, value in values.items():
            yield Label(path)
            yield GainInput(str(value), id=_field_id(path))

    def on_collapsible_expanded(self, event: Collapsible.Expanded) -> None:
        grid = self.query_one("#advanced-fields", Grid)
        if event.collapsible.id == "advanced" and not grid.children:
            grid.mount_all(list(self._rows(self._advanced)))

    def _collect(self) -> Any:
        config = self.config
        for path, old in self.values.items():
            fields = self.query(f"#{_field_id(path)}").results(Input)
            field = next(fields, None)
            if field is None:  # in the advanced section, never opened: as it was
                continue
            text = field.value.strip()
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


def _field_id(path: str) -> str:
    """The widget id of a number's field (``noise.range_sigma_cm`` → ``gain-noise--…``)."""
    return f"gain-{path.replace('.', '--')}"

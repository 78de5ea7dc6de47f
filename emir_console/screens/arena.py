"""The simulated arena from above (simulator only)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import Footer

from emir_console.widgets.arena import ArenaView, world_source

if TYPE_CHECKING:
    from emir_console.session import Session

ARENA_REFRESH_HZ = 5.0
"""How often the arena view redraws."""


class ArenaScreen(Screen[None]):
    """The simulated arena from above, full screen."""

    BINDINGS = [Binding("v,escape", "app.pop_screen", "Back")]

    def __init__(self, session: Session) -> None:
        super().__init__()
        self.session = session

    def compose(self) -> ComposeResult:
        yield ArenaView(world_source(self.session.server), id="arena")
        yield Footer()

    def on_mount(self) -> None:
        self.set_interval(1 / ARENA_REFRESH_HZ, self.query_one(ArenaView).refresh)

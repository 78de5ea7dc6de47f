"""The console's screens, one per module."""

from __future__ import annotations

from emir_console.screens.arena import ArenaScreen
from emir_console.screens.confirm import ConfirmScreen
from emir_console.screens.gains import GainsScreen
from emir_console.screens.help import HelpScreen

__all__ = ["ArenaScreen", "ConfirmScreen", "GainsScreen", "HelpScreen"]

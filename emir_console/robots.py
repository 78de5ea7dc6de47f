"""The robots by name: which ones the lab owns, and the colour each is drawn in.

Pure: one table for the console's panels, the arena view and the simulator.
"""

from __future__ import annotations

LAB_ROBOTS: tuple[str, ...] = ("red", "blue", "yellow")
"""The lab's three eMIRs, the names the console and its config file accept."""

ROBOT_COLOURS: dict[str, str] = {
    "red": "#d8363a",
    "blue": "#3a6fd8",
    "yellow": "#e8c21c",
    "green": "#2ca02c",
    "orange": "#ff7f0e",
    "purple": "#9467bd",
    "white": "#f0f0f0",
    "black": "#303030",
}
"""Every robot name the simulator knows, and its top-plate colour (the lab's three
first)."""

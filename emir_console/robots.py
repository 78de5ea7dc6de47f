"""The robots by name: which ones the lab owns, and the colour each is drawn in.

Pure: one table for the console's panels, the arena view and the simulator.
"""

from __future__ import annotations

import re
import zlib

LAB_ROBOTS: tuple[str, ...] = ("red", "blue", "yellow")
"""The lab's three eMIRs (the simulator's and the console's defaults draw on them)."""

ROBOT_NAME_RULE = "a lowercase letter, then up to 15 lowercase letters, digits, '-' or '_'"
"""What a robot name may be: any such name, any number of robots. The name is a
config-file key, a log field and a bus key segment, so nothing else is allowed."""
_NAME = re.compile(r"[a-z][a-z0-9_-]{0,15}")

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
"""Robots named for a colour are drawn in it (the lab's three first)."""

PALETTE: tuple[str, ...] = (
    "#17becf",
    "#e377c2",
    "#bcbd22",
    "#8c564b",
    "#7f7fff",
    "#ff9896",
    "#98df8a",
    "#c5b0d5",
    "#f7b6d2",
    "#9edae5",
    "#dbdb8d",
    "#c49c94",
)
"""Colours for every other name, distinct from the named ones."""


def robot_name_problem(name: str) -> str | None:
    """Why ``name`` is not a robot name (None: it is one)."""
    if _NAME.fullmatch(name):
        return None
    return f"robot name {name!r} is not {ROBOT_NAME_RULE}"


_NUMBERED = re.compile(r"(.*?)(\d+)")


def robot_colour(name: str) -> str:
    """The colour a robot is drawn in: its own for a colour name, else one from the
    palette chosen by the name alone, so every console and watcher agrees on it.

    A numbered fleet (``e00``…``e09``, ``robot1``…``robot12``) is a lab's usual naming,
    and a hash of each whole name gives ten such robots only six or seven colours: a
    name ending in a number takes the colour its number steps to from its prefix's,
    so up to twelve robots numbered in a row are all told apart."""
    known = ROBOT_COLOURS.get(name)
    if known is not None:
        return known
    numbered = _NUMBERED.fullmatch(name)
    if numbered is not None:
        prefix, number = numbered.groups()
        return PALETTE[(zlib.crc32(prefix.encode()) + int(number)) % len(PALETTE)]
    return PALETTE[zlib.crc32(name.encode()) % len(PALETTE)]

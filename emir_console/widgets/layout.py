"""How the console's panels shrink with the terminal and the number of robots.

One rule for the driving console and ``watch``, so both degrade the same way:
full panels while they fit, compact ones (three lines) when not, and one line
per robot when even those would not fit (80 × 24 with many robots).
"""

from __future__ import annotations

from textual.dom import DOMNode

from emir_console.widgets.formation_panel import FormationPanel
from emir_console.widgets.robot_panel import RobotPanel


def fit_panels(node: DOMNode, count: int, height: int) -> None:
    """Set every RobotPanel and the FormationPanel under ``node`` for ``count`` robots."""
    many = count > 2
    rows = height - 2  # the drive line and the footer
    # More robots than compact panels (three lines and a border) leave room for:
    # one line each, and the formation panel one line per follower.
    row = count > 3 and count * 5 > rows
    full_fits = count * 8 <= rows  # six lines and a border each
    for panel in node.query(RobotPanel):
        panel.set_compact((height < 30 and many) or height < 20 or not full_fits)
        panel.set_row(row)
    for formation in node.query(FormationPanel):
        formation.set_compact((height < 28 and many) or height < 22 or count > 3)
        formation.set_row(count > 3 and 1 + (count - 1) * 2 + 2 > rows // 2)

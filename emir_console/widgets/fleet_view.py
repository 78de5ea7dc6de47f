"""What every view of a fleet draws from a snapshot: the panels and the two plots.

The driving console, its replay and ``watch`` show a :class:`LoopSnapshot` the
same way: a RobotPanel per robot, the FormationPanel, and the first
follower's gap and relative heading over the last 30 s. They share this.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from textual.dom import DOMNode
from textual.widget import Widget

from emir_console.formation import REFERENCE_GAP_CM
from emir_console.metrics import IN_FORMATION_GAP_CM
from emir_console.snapshot import LoopSnapshot
from emir_console.widgets.formation_panel import FormationPanel
from emir_console.widgets.plot import TimePlot
from emir_console.widgets.robot_panel import RobotPanel

PLOT_PERIOD_S = 0.5
"""The plots scroll slowly; redrawing them at 2 Hz halves what SSH must carry
(30 s across ~90 dot columns: a column every 0.3 s)."""


def robot_panels(names: Sequence[str]) -> list[RobotPanel]:
    return [RobotPanel(name, id=f"robot-{name}") for name in names]


def plot_titles(names: Sequence[str]) -> tuple[str, str]:
    """The plots' titles: the first follower and its leader (generic until known)."""
    if len(names) < 2:
        return "gap (rangers)", "relative heading (estimate)"
    return f"gap {names[1]} → {names[0]} (rangers)", f"relative heading {names[1]} (estimate)"


def side_column(names: Sequence[str]) -> Iterator[Widget]:
    """The formation panel and the two plots, for ``compose`` to yield."""
    gap_title, heading_title = plot_titles(names)
    yield FormationPanel(id="formation")
    yield TimePlot(
        gap_title,
        unit="cm",
        reference=REFERENCE_GAP_CM,
        band=IN_FORMATION_GAP_CM,
        span=(0.0, 40.0),
        id="gap-plot",
    )
    yield TimePlot(
        heading_title,
        unit="°",
        reference=0.0,
        band=0.0,  # on a curve the heading is large by design: no error band
        span=(-45.0, 45.0),
        id="heading-plot",
    )


def retitle_plots(node: DOMNode, names: Sequence[str]) -> None:
    gap_title, heading_title = plot_titles(names)
    node.query_one("#gap-plot", TimePlot).border_title = gap_title
    node.query_one("#heading-plot", TimePlot).border_title = heading_title


def show_snapshot(node: DOMNode, snap: LoopSnapshot, plots_drawn_s: float) -> float:
    """Draw ``snap`` into the panels and plots under ``node``; returns when the plots
    were last redrawn (they redraw at 2 Hz, and at once when the clock goes back)."""
    for view in snap.robots:
        node.query_one(f"#robot-{view.name}", RobotPanel).show(view, snap.formation)
    node.query_one(FormationPanel).show(snap)
    follower = snap.robots[1] if len(snap.robots) > 1 else None
    gap_plot = node.query_one("#gap-plot", TimePlot)
    heading_plot = node.query_one("#heading-plot", TimePlot)
    gap_plot.add(snap.t_s, None if follower is None else follower.measured_gap_cm)
    heading_plot.add(snap.t_s, None if follower is None else follower.relative_heading_deg)
    if snap.t_s - plots_drawn_s >= PLOT_PERIOD_S or snap.t_s < plots_drawn_s:
        gap_plot.redraw()
        heading_plot.redraw()
        return snap.t_s
    return plots_drawn_s

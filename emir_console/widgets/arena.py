"""A top-down view of the simulated arena: robots, headings and IR rays (truth).

Drawn on a braille canvas (2 × 4 dots per cell), following the robots with
an automatic zoom. Only the simulator knows true poses, so the view exists
only for simulated sessions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rich.text import Text
from textual.widget import Widget

from emir_console.widgets._text import robot_colour

_BRAILLE = 0x2800
_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))


@dataclass(frozen=True)
class ArenaRobot:
    """What the arena draws of one robot (metres, radians)."""

    name: str
    corners: Sequence[tuple[float, float]]
    centre: tuple[float, float]
    heading_rad: float
    rays: Sequence[tuple[tuple[float, float], tuple[float, float], bool]]
    """(origin, end, hit) per ranger."""


class BrailleCanvas:
    """A dot canvas with one colour per character cell (the last drawn wins)."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.bits = [[0] * width for _ in range(height)]
        self.colours: list[list[str | None]] = [[None] * width for _ in range(height)]

    def dot(self, x: int, y: int, colour: str) -> None:
        if 0 <= x < self.width * 2 and 0 <= y < self.height * 4:
            self.bits[y // 4][x // 2] |= _DOTS[y % 4][x % 2]
            self.colours[y // 4][x // 2] = colour

    def line(self, a: tuple[float, float], b: tuple[float, float], colour: str, step: int = 1):
        (x0, y0), (x1, y1) = a, b
        n = max(1, int(max(abs(x1 - x0), abs(y1 - y0))))
        for i in range(0, n + 1, step):
            f = i / n
            self.dot(round(x0 + (x1 - x0) * f), round(y0 + (y1 - y0) * f), colour)

    def text(self) -> Text:
        out = Text()
        for y in range(self.height):
            for x in range(self.width):
                bits = self.bits[y][x]
                out.append(chr(_BRAILLE + bits) if bits else " ", style=self.colours[y][x] or "")
            if y < self.height - 1:
                out.append("\n")
        return out


class ArenaView(Widget):
    """Robots from above; ``source()`` returns what to draw (under the simulator's lock)."""

    DEFAULT_CSS = """
    ArenaView {
        border: round $panel-lighten-2;
        border-title-color: $foreground;
        height: 1fr;
    }
    """

    def __init__(
        self,
        source: Callable[[], list[ArenaRobot]],
        *,
        min_span_m: float = 1.5,
        id: str | None = None,
    ) -> None:
        super().__init__(id=id)
        self.source = source
        self.min_span_m = min_span_m
        self.border_title = "arena (simulated truth)"

    def render(self) -> Text:
        width, height = max(4, self.size.width), max(2, self.size.height)
        canvas = BrailleCanvas(width, height)
        robots = self.source()
        if not robots:
            return Text("no simulated robots", style="dim")
        xs = [x for r in robots for x, _ in r.corners]
        ys = [y for r in robots for _, y in r.corners]
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        # Terminal cells are about twice as tall as wide: a braille dot is square-ish.
        span = max(self.min_span_m, (max(xs) - min(xs)) * 1.6, (max(ys) - min(ys)) * 1.6)
        scale = min(width * 2, height * 4) / span  # dots per metre

        def to_dots(p: tuple[float, float]) -> tuple[float, float]:
            return (width + (p[0] - cx) * scale, height * 2 - (p[1] - cy) * scale)

        dim = self.app.current_theme.panel or "#505050"
        for robot in robots:
            colour = robot_colour(robot.name)
            for origin, end, hit in robot.rays:
                canvas.line(to_dots(origin), to_dots(end), colour if hit else dim, step=2)
            corners = [to_dots(c) for c in robot.corners]
            for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
                canvas.line(a, b, colour)
            nose = (
                robot.centre[0] + 0.15 * math.cos(robot.heading_rad),
                robot.centre[1] + 0.15 * math.sin(robot.heading_rad),
            )
            canvas.line(to_dots(robot.centre), to_dots(nose), colour)
        self.border_subtitle = f"{span:.1f} m across"
        return canvas.text()


def world_source(server) -> Callable[[], list[ArenaRobot]]:
    """An arena source reading a running SimServer's world under its lock."""
    from emir_console.sim.model import body_corners

    world = server.world

    def read() -> list[ArenaRobot]:
        with server.lock:
            robots = []
            for name in world.names:
                pose = world.pose(name)
                params = world.params(name)
                rays = [
                    (ray.origin_xy, ray.end_xy, math.isfinite(ray.length_m))
                    for ray in world.rays(name)
                ]
                robots.append(
                    ArenaRobot(
                        name,
                        body_corners(pose, params.length_m, params.width_m),
                        (pose.x_m, pose.y_m),
                        pose.heading_rad,
                        rays,
                    )
                )
            return robots

    return read

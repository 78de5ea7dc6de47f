"""A run's report: one self-contained HTML page of its figures and plots.

``emir-console report LOG [-o FILE.html] [--png DIR]`` reads a run log (or its
MCAP export) and writes a page that opens offline: its styles are inline and its
plots are SVG drawn by matplotlib inside the page, so it loads nothing from
anywhere. The summary table holds the figures ``replay --summary`` prints (the
same code computes them: :func:`emir_console.replay.summarise_log`). ``--png``
writes each plot as a PNG file too, for a thesis or a lab report.

The plots, each with axes in units and a legend:

* per follower, the gap against its 17 cm reference and the ±3 cm band of
  "in formation", as measured (the filtered pair), as the controller estimated
  it and, for simulated runs, as it truly was;
* per follower, the bearing against its ±10° band (truth only: the rangers
  cannot measure it), with the measured plate angle and the controller's
  relative heading, which on a curve are large by design;
* per robot, the commanded speed and rotation against the reported ones;
* per follower, the PID terms of both channels;
* every robot's battery;
* for simulated runs, the x–y tracks from ground truth.
"""

from __future__ import annotations

import html
import io
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from emir_console.formation import REFERENCE_GAP_CM, FormationMode
from emir_console.lab import require
from emir_console.metrics import (
    IN_FORMATION_BEARING_DEG,
    IN_FORMATION_GAP_CM,
    RunFigures,
    moving_robots,
)
from emir_console.protocol import PacketError, Telemetry, decode_packet
from emir_console.record import (
    LogError,
    header_calibration,
    header_flip_rotation,
    pose_is_complete,
    read_header,
    read_log,
)
from emir_console.replay import summarise_log
from emir_console.robots import robot_colour

_Series = tuple[list[float], list[float | None]]
TIME_LABEL = "time from the recording's start (s)"


def _series() -> _Series:
    return ([], [])


@dataclass
class RunSeries:
    """A run's records as time series, per robot and per follower."""

    robots: list[str]
    header: dict[str, Any]
    reported_speed: dict[str, _Series] = field(default_factory=dict)
    reported_rotation: dict[str, _Series] = field(default_factory=dict)
    battery: dict[str, _Series] = field(default_factory=dict)
    commanded_speed: dict[str, _Series] = field(default_factory=dict)
    commanded_rotation: dict[str, _Series] = field(default_factory=dict)
    measured_gap: dict[str, _Series] = field(default_factory=dict)
    measured_plate: dict[str, _Series] = field(default_factory=dict)
    estimated_gap: dict[str, _Series] = field(default_factory=dict)
    relative_heading: dict[str, _Series] = field(default_factory=dict)
    pid: dict[str, dict[str, _Series]] = field(default_factory=dict)
    """Per follower, ``distance.p``, ``distance.i``, … ``angle.output``."""
    true_gap: dict[str, _Series] = field(default_factory=dict)
    true_bearing: dict[str, _Series] = field(default_factory=dict)
    tracks: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    formation_off: list[tuple[float, float]] = field(default_factory=list)
    """Spans of the run's clock with the formation off or broken."""
    events: list[tuple[float, str, str]] = field(default_factory=list)

    @property
    def followers(self) -> list[str]:
        return self.robots[1:]

    @classmethod
    def from_records(cls, records: Iterable[dict[str, Any]], path: str | Path) -> RunSeries:
        records = iter(records)
        header, robots = read_header(records, path)
        run = cls(robots, header)
        figures = RunFigures(
            robots,
            header_calibration(header, path),
            flip_rotation=header_flip_rotation(header, path),
        )
        formation, broken = FormationMode.OFF, False
        moving: frozenset[str] = frozenset()
        off_since: float | None = None
        last_t = 0.0
        t0: float | None = None
        for number, record in enumerate(records, start=2):
            kind, t = record.get("type"), record.get("t")
            if not isinstance(t, int | float) or kind == "end":
                continue
            # Time from the recording's start: a console's log runs on the monotonic clock.
            t0 = float(t) if t0 is None else t0
            t = float(t) - t0
            last_t = max(last_t, t)
            if kind == "telemetry":
                robot = str(record.get("robot"))
                if robot not in robots:
                    continue
                _add(run.reported_speed, robot, t, record.get("speed_pct"))
                _add(run.reported_rotation, robot, t, record.get("rotation_pct"))
                _add(run.battery, robot, t, record.get("battery_v"))
                try:
                    frame = decode_packet(record["raw"], verify_checksum=False)
                except (KeyError, PacketError) as exc:
                    raise LogError(f"{path}:{number}: unreadable telemetry: {exc}") from None
                if isinstance(frame, Telemetry):
                    sample = figures.add_status(robot, frame, formation, broken, robot in moving)
                    if sample is not None and sample.valid:
                        _add(run.measured_gap, robot, t, sample.gap_cm)
                        _add(run.measured_plate, robot, t, sample.plate_angle_deg)
            elif kind == "step":
                try:
                    formation = FormationMode(record.get("formation", "off"))
                except ValueError:
                    formation = FormationMode.OFF
                broken = bool(record.get("broken"))
                moving = moving_robots(record)
                off = formation is FormationMode.OFF or broken
                if off and off_since is None:
                    off_since = float(t)
                elif not off and off_since is not None:
                    run.formation_off.append((off_since, float(t)))
                    off_since = None
                for robot, command in (record.get("commands") or {}).items():
                    speed, rotation = command if command else (0, 0)
                    _add(run.commanded_speed, robot, t, speed)
                    _add(run.commanded_rotation, robot, t, rotation)
                for follower, terms in (record.get("terms") or {}).items():
                    _add(run.estimated_gap, follower, t, terms.get("gap_cm"))
                    heading = terms.get("relative_heading_deg", terms.get("bearing_deg"))
                    _add(run.relative_heading, follower, t, heading)
                    channels = run.pid.setdefault(follower, {})
                    for channel in ("distance", "angle"):
                        part = terms.get(channel) or {}
                        for term in ("p", "i", "d", "output"):
                            key = f"{channel}.{term}"
                            series = channels.setdefault(key, _series())
                            series[0].append(float(t))
                            series[1].append(part.get(term))
            elif kind == "truth":
                robot = str(record.get("robot"))
                gap = record.get("axis_gap_cm", record.get("gap_cm"))
                _add(run.true_gap, robot, t, gap)
                _add(run.true_bearing, robot, t, record.get("bearing_deg"))
            elif kind == "pose" and pose_is_complete(record):
                xs, ys = run.tracks.setdefault(str(record.get("robot")), ([], []))
                xs.append(float(record["x_cm"]))
                ys.append(float(record["y_cm"]))
            elif kind == "event":
                run.events.append((float(t), str(record.get("level")), str(record.get("message"))))
        if off_since is not None:
            run.formation_off.append((off_since, last_t))
        return run


def _add(table: dict[str, _Series], key: str, t: float, value: Any) -> None:
    times, values = table.setdefault(key, _series())
    times.append(float(t))
    values.append(None if value is None else float(value))


# ------------------------------------------------------------------- figures


def _colour(name: str) -> str:
    """The robot's colour, darkened where it would vanish on a white page."""
    colour = robot_colour(name)
    r, g, b = (int(colour[i : i + 2], 16) for i in (1, 3, 5))
    return "#7a7a7a" if 0.299 * r + 0.587 * g + 0.114 * b > 200 else colour


def _stem(name: str) -> str:
    """A robot's name as part of a file name and an HTML id (a hand-made log's names
    are not checked as the console checks them)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)


@dataclass
class Plot:
    name: str
    """File stem for --png and the figure's id, e.g. ``gap`` or ``commands_red``."""
    title: str
    caption: str
    figure: Any


def _shade_off(ax, run: RunSeries) -> None:
    for start, end in run.formation_off:
        ax.axvspan(start, end, color="#000000", alpha=0.06, lw=0)


def _figure(rows: int, *, width_in: float = 9.0, row_in: float = 2.6):
    figure_module = require("matplotlib.figure", "report")
    fig = figure_module.Figure(figsize=(width_in, 0.6 + row_in * rows), layout="constrained")
    axes = fig.subplots(rows, 1, squeeze=False, sharex=True)[:, 0]
    return fig, list(axes)


def _line(ax, series: _Series | None, **style) -> bool:
    if not series or not series[0]:
        return False
    times, values = series
    ax.plot(times, [float("nan") if v is None else v for v in values], **style)
    return True


def _dress(ax, ylabel: str, cols: int = 1, loc: str = "upper right") -> None:
    """Every axis alike: its quantity and unit, a light grid, a small legend."""
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc=loc, fontsize=7, ncols=cols)


def gap_plot(run: RunSeries) -> Plot | None:
    if not run.followers:
        return None
    fig, axes = _figure(len(run.followers))
    for ax, follower in zip(axes, run.followers, strict=True):
        _shade_off(ax, run)
        ax.axhspan(
            REFERENCE_GAP_CM - IN_FORMATION_GAP_CM,
            REFERENCE_GAP_CM + IN_FORMATION_GAP_CM,
            color="#2ca02c",
            alpha=0.12,
            lw=0,
            label=f"in formation (±{IN_FORMATION_GAP_CM:g} cm)",
        )
        ax.axhline(
            REFERENCE_GAP_CM, color="#2ca02c", lw=1, label=f"reference {REFERENCE_GAP_CM:g} cm"
        )
        colour = _colour(follower)
        _line(
            ax, run.true_gap.get(follower), color="black", lw=1, ls="--", label="true (simulator)"
        )
        _line(
            ax,
            run.estimated_gap.get(follower),
            color=colour,
            lw=1,
            alpha=0.6,
            label="controller's estimate",
        )
        if run.measured_gap.get(follower):
            times, values = run.measured_gap[follower]
            ax.plot(times, values, ".", ms=2.5, color=colour, label="measured (valid samples)")
        _dress(ax, f"{follower}: gap (cm)", cols=3)
    axes[-1].set_xlabel(TIME_LABEL)
    return Plot(
        "gap",
        "Gap to the robot ahead",
        "The distance from each follower's face to the plate of the robot ahead, along its"
        " centre line. Shaded grey: formation off or broken.",
        fig,
    )


def bearing_plot(run: RunSeries) -> Plot | None:
    if not run.followers:
        return None
    fig, axes = _figure(len(run.followers))
    for ax, follower in zip(axes, run.followers, strict=True):
        _shade_off(ax, run)
        band = IN_FORMATION_BEARING_DEG
        ax.axhspan(
            -band, band, color="#2ca02c", alpha=0.12, lw=0, label=f"bearing band (±{band:g}°)"
        )
        ax.axhline(0, color="#2ca02c", lw=1)
        colour = _colour(follower)
        _line(
            ax,
            run.true_bearing.get(follower),
            color="black",
            lw=1.2,
            label="bearing, true (simulator)",
        )
        if run.measured_plate.get(follower):
            times, values = run.measured_plate[follower]
            ax.plot(times, values, ".", ms=2.5, color=colour, label="plate angle, measured")
        _line(
            ax,
            run.relative_heading.get(follower),
            color=colour,
            lw=1,
            alpha=0.5,
            label="relative heading, controller",
        )
        _dress(ax, f"{follower}: angle (°)", cols=2)
    axes[-1].set_xlabel(TIME_LABEL)
    return Plot(
        "bearing",
        "Bearing, plate angle and relative heading",
        "The bearing is the direction of the plate's centre from the follower's face: the"
        " rangers cannot measure it (two parallel rays give the plate's line, not its"
        " centre), so only the simulator's truth draws it. The plate angle and the relative"
        " heading are large on a curve by design; they are not errors.",
        fig,
    )


def command_plot(run: RunSeries, robot: str) -> Plot:
    fig, axes = _figure(2, row_in=2.2)
    colour = _colour(robot)
    for ax, commanded, reported, label in (
        (axes[0], run.commanded_speed, run.reported_speed, "speed (%)"),
        (axes[1], run.commanded_rotation, run.reported_rotation, "rotation (%)"),
    ):
        _shade_off(ax, run)
        _line(
            ax, commanded.get(robot), color="black", lw=1, drawstyle="steps-post", label="commanded"
        )
        _line(ax, reported.get(robot), color=colour, lw=1.2, label="reported by the robot")
        _dress(ax, label)
    axes[-1].set_xlabel(TIME_LABEL)
    return Plot(
        f"commands_{_stem(robot)}",
        f"{robot}: commanded and reported speed and rotation",
        "What the console sent (a stop drawn as 0) against what the robot's status packets"
        " reported.",
        fig,
    )


def pid_plot(run: RunSeries, follower: str) -> Plot | None:
    channels = run.pid.get(follower)
    if not channels:
        return None
    fig, axes = _figure(2, row_in=2.2)
    styles = {"p": "-", "i": "--", "d": ":", "output": "-"}
    for ax, channel, label in (
        (axes[0], "distance", "speed channel (%)"),
        (axes[1], "angle", "rotation channel (%)"),
    ):
        _shade_off(ax, run)
        for term, ls in styles.items():
            _line(
                ax,
                channels.get(f"{channel}.{term}"),
                ls=ls,
                lw=1.6 if term == "output" else 1,
                color="black" if term == "output" else None,
                label=term,
            )
        _dress(ax, label, cols=4)
    axes[-1].set_xlabel(TIME_LABEL)
    return Plot(
        f"pid_{_stem(follower)}",
        f"{follower}: the formation controller's terms",
        "P, I and D of each channel and its output (for the default controller the output"
        " also holds the feed-forward: output − P − I − D).",
        fig,
    )


def battery_plot(run: RunSeries) -> Plot | None:
    if not run.battery:
        return None
    fig, axes = _figure(1, row_in=2.4)
    ax = axes[0]
    for robot in run.robots:
        _line(ax, run.battery.get(robot), color=_colour(robot), lw=1.2, label=robot)
    ax.set_ylabel("battery (V)")
    ax.set_xlabel(TIME_LABEL)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=7, ncols=min(5, len(run.robots)))
    return Plot("battery", "Battery", "Each robot's battery voltage, as it reported it.", fig)


def tracks_plot(run: RunSeries) -> Plot | None:
    if not run.tracks:
        return None
    figure_module = require("matplotlib.figure", "report")
    fig = figure_module.Figure(figsize=(7.5, 6.5), layout="constrained")
    ax = fig.subplots()
    for robot in run.robots:
        if robot not in run.tracks:
            continue
        xs, ys = run.tracks[robot]
        colour = _colour(robot)
        ax.plot(xs, ys, color=colour, lw=1.4, label=robot)
        ax.plot(xs[:1], ys[:1], "o", color=colour, ms=5)
        ax.plot(xs[-1:], ys[-1:], "s", color=colour, ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (cm)")
    _dress(ax, "y (cm)", loc="best")
    return Plot(
        "tracks",
        "Tracks (simulator's ground truth)",
        "Each robot's true position over the run; a circle marks the start, a square the end.",
        fig,
    )


def plots(run: RunSeries) -> list[Plot]:
    found = [gap_plot(run), bearing_plot(run)]
    found += [command_plot(run, robot) for robot in run.robots]
    found += [pid_plot(run, follower) for follower in run.followers]
    found += [battery_plot(run), tracks_plot(run)]
    return [p for p in found if p is not None]


# ---------------------------------------------------------------------- page


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto;
       max-width: 60em; padding: 0 1em; color: #222; background: #fff; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.15em; margin-top: 2em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td.name, th.name { text-align: left; }
figure { margin: 1.2em 0; } figcaption { font-size: 0.88em; color: #444; }
figure svg { width: 100%; height: auto; }
.meta td, .meta th { text-align: left; } .warn { color: #a33; }
"""


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return html.escape(str(value))


def _stat(figure: Any, key: str) -> Any:
    return (figure or {}).get(key) if isinstance(figure, dict) else None


def summary_table(summary: dict[str, Any]) -> str:
    """The followers' figures as ``replay --summary`` prints them, one row each."""
    columns = [
        ("gap RMS (cm)", lambda f: _stat(f.get("gap_error_cm"), "rms")),
        ("gap max (cm)", lambda f: _stat(f.get("gap_error_cm"), "max")),
        ("plate angle RMS (°)", lambda f: _stat(f.get("plate_angle_deg"), "rms")),
        ("in formation (%)", lambda f: f.get("in_formation_pct")),
        ("loss events", lambda f: f.get("loss_events")),
        ("status packets", lambda f: f.get("status_packets")),
        ("valid (%)", lambda f: f.get("valid_pct")),
    ]
    truth_columns = [
        ("true gap RMS (cm)", lambda t: _stat(t.get("axis_gap_error_cm"), "rms")),
        ("true bearing RMS (°)", lambda t: _stat(t.get("bearing_error_deg"), "rms")),
        ("true in formation (%)", lambda t: t.get("in_formation_pct")),
        ("true loss events", lambda t: t.get("loss_events")),
    ]
    followers = summary.get("followers") or {}
    has_truth = any(f.get("truth") for f in followers.values())
    head = ["follower", *(c[0] for c in columns)]
    if has_truth:
        head += [c[0] for c in truth_columns]
    rows = []
    for name, figures in followers.items():
        cells = [f'<td class="name">{html.escape(name)}</td>']
        cells += [f"<td>{_fmt(get(figures))}</td>" for _, get in columns]
        if has_truth:
            truth = figures.get("truth") or {}
            cells += [f"<td>{_fmt(get(truth))}</td>" for _, get in truth_columns]
        rows.append("<tr>" + "".join(cells) + "</tr>")
    header = "".join(
        f'<th class="name">{h}</th>' if i == 0 else f"<th>{html.escape(h)}</th>"
        for i, h in enumerate(head)
    )
    rejected = [
        f"{html.escape(name)}: "
        + ", ".join(f"{k} {v}" for k, v in (f.get("rejected") or {}).items())
        for name, f in followers.items()
    ]
    if not followers:
        return "<p>No followers: a run of one robot has no formation figures.</p>"
    return (
        f"<table><tr>{header}</tr>{''.join(rows)}</table>"
        "<p>Measured figures come from the followers' own rangers (docs/log-format.md);"
        " the bearing is not measurable from them. Status packets left out, by why: "
        + "; ".join(rejected)
        + ".</p>"
    )


def _meta_table(summary: dict[str, Any]) -> str:
    config = summary.get("config") or {}
    rows = [
        ("log", summary.get("log")),
        ("source", summary.get("source")),
        ("robots", ", ".join(summary.get("robots") or []) + " (leader first)"),
        ("formation", config.get("formation")),
        ("controller", config.get("controller")),
        ("loop rate", f"{config.get('rate_hz')} Hz"),
        ("duration", f"{summary.get('duration_s')} s, {summary.get('steps')} steps"),
        (
            "complete",
            "yes" if summary.get("complete") else "no: the log ends without its end record",
        ),
    ]
    if config.get("seed") is not None:
        rows.append(("seed", config.get("seed")))
    cells = "".join(f"<tr><th>{k}</th><td>{_fmt(v)}</td></tr>" for k, v in rows)
    return f'<table class="meta">{cells}</table>'


def _svg(fig) -> str:
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg", metadata={"Date": None})
    text = buffer.getvalue()
    text = text[text.index("<svg") :]  # drop the XML prolog and DOCTYPE inside HTML
    return re.sub(r"<metadata>.*?</metadata>", "", text, count=1, flags=re.S)


def render_html(summary: dict[str, Any], run: RunSeries, found: list[Plot]) -> str:
    started = run.header.get("started", "")
    title = f"emir-console run {started}".strip()
    events = "".join(
        f'<tr><td>{t:.2f}</td><td class="name">{html.escape(level)}</td>'
        f'<td class="name">{html.escape(message)}</td></tr>'
        for t, level, message in run.events
    )
    events_html = (
        '<table><tr><th>t from start (s)</th><th class="name">level</th>'
        f'<th class="name">message</th></tr>{events}</table>'
        if events
        else "<p>No events.</p>"
    )
    figures_html = "".join(
        f'<figure id="{p.name}"><h2>{html.escape(p.title)}</h2>{_svg(p.figure)}'
        f"<figcaption>{html.escape(p.caption)}</figcaption></figure>"
        for p in found
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>{_meta_table(summary)}"
        f"<h2>Figures</h2>{summary_table(summary)}"
        f"{figures_html}<h2>Events</h2>{events_html}</body></html>\n"
    )


def build_report(
    log: str | Path, out: str | Path | None = None, png_dir: str | Path | None = None
) -> tuple[Path, list[Path]]:
    """Write the report of ``log`` (JSON Lines or MCAP) to ``out``; returns its path and
    the PNG files written."""
    log = Path(log)
    require("matplotlib", "report")
    summary = summarise_log(log)
    run = RunSeries.from_records(read_log(log), log)
    found = plots(run)
    out = Path(out) if out is not None else log.with_suffix(".html")
    page = render_html(summary, run, found)
    try:
        out.write_text(page, encoding="utf-8")
    except OSError as exc:
        raise LogError(f"cannot write the report {str(out)!r}: {exc.strerror or exc}") from None
    pngs: list[Path] = []
    if png_dir is not None:
        png_dir = Path(png_dir)
        try:
            png_dir.mkdir(parents=True, exist_ok=True)
            for plot in found:
                path = png_dir / f"{plot.name}.png"
                plot.figure.savefig(path, format="png", dpi=150)
                pngs.append(path)
        except OSError as exc:
            raise LogError(
                f"cannot write PNG files into {str(png_dir)!r}: {exc.strerror}"
            ) from None
    return out, pngs

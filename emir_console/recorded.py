"""A recorded run indexed by time: the console's snapshots rebuilt from a log.

:class:`RecordedRun` reads a log and rebuilds, for any moment, the same
:class:`~emir_console.snapshot.LoopSnapshot` the live console rendered;
:class:`Player` keeps playback time (play, pause, speed, seek) on an injected
clock. No UI: the replay viewer (replay_view.py) and reports build on it.
"""

from __future__ import annotations

import bisect
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from emir_console.calibration import RobotCalibration
from emir_console.formation import ControlState, ControlTerms, FormationMode, PidTerms
from emir_console.joystick import JoystickReading
from emir_console.link_types import LinkState, LinkStats
from emir_console.metrics import MeasuredView, RunFigures, moving_robots
from emir_console.protocol import PacketError, Telemetry, decode_packet
from emir_console.record import (
    LogError,
    header_calibration,
    header_flip_rotation,
    read_header,
    read_log,
)
from emir_console.snapshot import Event, LoopSnapshot, RobotView, battery_band

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


def _terms(record: dict[str, Any]) -> ControlTerms:
    def pid(part: dict[str, Any] | None) -> PidTerms:
        part = part or {}
        return PidTerms(
            **{k: float(part.get(k) or 0.0) for k in ("error", "p", "i", "d", "output")}
        )

    try:
        state = ControlState(record.get("state", "stopped"))
    except ValueError:
        state = ControlState.STOPPED
    return ControlTerms(
        record.get("gap_cm"),
        record.get("relative_heading_deg", record.get("bearing_deg")),  # older logs
        pid(record.get("distance")),
        pid(record.get("angle")),
        state,
        str(record.get("reason", "")),
    )


@dataclass
class RecordedRun:
    """A log, indexed by time: steps, each robot's telemetry, events."""

    path: Path
    robots: list[str]
    source: str
    step_times: list[float] = field(default_factory=list)
    steps: list[dict[str, Any]] = field(default_factory=list)
    telemetry: dict[str, tuple[list[float], list[Telemetry]]] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    measured: list[dict[str, MeasuredView | None]] = field(default_factory=list)
    """Per step, each follower's measured figures as the live console showed them:
    the log's packets fed to the same :class:`~emir_console.metrics.RunFigures`."""
    figures: RunFigures | None = None
    """Those figures over the whole log."""
    calibration: dict[str, RobotCalibration] = field(default_factory=dict)
    """The ranger corrections the run used (its header's): the panels show corrected
    readings, as the live console did."""

    @classmethod
    def load(cls, path: str | Path) -> RecordedRun:
        """Read a log; LogError names the file and line of anything unusable."""
        path = Path(path)
        records = read_log(path)
        header, robots = read_header(records, path)
        run = cls(path, robots, str(header.get("source", "")))
        run.telemetry = {name: ([], []) for name in robots}
        run.calibration = header_calibration(header, path)
        figures = run.figures = RunFigures(
            robots, run.calibration, flip_rotation=header_flip_rotation(header, path)
        )
        formation, broken = FormationMode.OFF, False
        moving: frozenset[str] = frozenset()
        for number, record in enumerate(records, start=2):
            kind, t = record["type"], record.get("t")
            if kind == "step" and isinstance(t, int | float):
                run.step_times.append(float(t))
                run.steps.append(record)
                try:
                    formation = FormationMode(record.get("formation", "off"))
                except ValueError:
                    formation = FormationMode.OFF
                broken = bool(record.get("broken"))
                moving = moving_robots(record)
                run.measured.append(
                    {
                        name: figures.view(name) if formation is not FormationMode.OFF else None
                        for name in robots[1:]
                    }
                )
            elif kind == "telemetry" and record.get("robot") in run.telemetry:
                try:
                    frame = decode_packet(record["raw"], verify_checksum=False)
                except (KeyError, PacketError) as exc:
                    raise LogError(f"{path}:{number}: unreadable telemetry: {exc}") from None
                if isinstance(frame, Telemetry) and isinstance(t, int | float):
                    times, frames = run.telemetry[record["robot"]]
                    times.append(float(t))
                    frames.append(frame)
                if isinstance(frame, Telemetry):
                    figures.add_status(
                        record["robot"], frame, formation, broken, record["robot"] in moving
                    )
            elif kind == "event" and isinstance(t, int | float):
                run.events.append(
                    Event(
                        float(t),
                        str(record.get("level")),
                        str(record.get("message")),
                        len(run.events) + 1,
                    )
                )
        if not run.steps:
            raise LogError(f"{path}: the log has no control steps to replay")
        return run

    @property
    def start_s(self) -> float:
        return self.step_times[0]

    @property
    def end_s(self) -> float:
        return self.step_times[-1]

    def step_index(self, t_s: float) -> int:
        return max(0, bisect.bisect_right(self.step_times, t_s) - 1)

    def snapshot_at(self, t_s: float) -> LoopSnapshot:
        """What the console showed at ``t_s`` (the last step at or before it)."""
        index = self.step_index(t_s)
        step = self.steps[index]
        now = self.step_times[index]
        views = []
        for i, name in enumerate(self.robots):
            times, frames = self.telemetry[name]
            j = bisect.bisect_right(times, now) - 1
            latest = frames[j] if j >= 0 else None
            calibration = self.calibration.get(name)
            if latest is not None and calibration is not None:
                latest = calibration.correct(latest)
            age = now - times[j] if j >= 0 else None
            recent = bisect.bisect_right(times, now) - bisect.bisect_right(times, now - 2.0)
            command = step.get("commands", {}).get(name)
            terms = step.get("terms", {}).get(name)
            stats = LinkStats(
                name=name,
                url=str(self.path),
                state=LinkState.CONNECTED,
                packets_per_s=recent / 2.0,
                frames_ok=max(j + 1, 0),
                bytes_rx=0,
                bytes_tx=0,
                bad_frames=MappingProxyType({}),
                last_error=None,
                last_frame_error=None,
                reconnects=0,
                telemetry_age_s=age,
                tx_dropped=0,
            )
            battery = "ok" if latest is None else battery_band(latest.battery_v)
            views.append(
                RobotView(
                    name=name,
                    role="leader" if i == 0 else f"follower {i}",
                    link=stats,
                    telemetry=latest,
                    telemetry_age_s=age,
                    command=None if command is None else (int(command[0]), int(command[1])),
                    sent=bool(step.get("sent", {}).get(name, True)),
                    terms=None if terms is None else _terms(terms),
                    battery=battery,
                    requested=_pair(step.get("requested", {}).get(name)),
                    guard=tuple(step.get("guard", {}).get(name, ())),
                    measured=self.measured[index].get(name),
                    calibrated=calibration is not None and not calibration.identity,
                )
            )
        stick = step.get("joystick")
        leader = views[0].command or (0, 0)
        try:
            formation = FormationMode(step.get("formation", "off"))
        except ValueError:
            formation = FormationMode.OFF
        shown = [e for e in self.events if e.t_s <= now][-50:]
        return LoopSnapshot(
            t_s=now,
            seq=index + 1,
            formation=formation,
            controller=str(step.get("controller", "")),
            broken=step.get("broken"),
            holding=None,
            armed=bool(step.get("armed", True)),
            joystick=None
            if stick is None
            else JoystickReading(int(stick[0]), int(stick[1]), "log"),
            leader_command=leader,
            robots=tuple(views),
            rate_hz=0.0,
            period_s=step.get("period_s"),
            jitter_s=step.get("jitter_s"),
            turn_limit_pct=0.0,
            events=tuple(shown),
            leader_request=_pair(step.get("leader_request")) or leader,
            governor=tuple(step.get("governor", ())),
        )


def _pair(value) -> tuple[int, int] | None:
    """A logged [speed, rotation] (None: stop, or a log from before the field)."""
    return None if not value else (int(value[0]), int(value[1]))


class Player:
    """Playback time over a run: play/pause, speed, seeking. Time comes from ``clock``."""

    def __init__(self, run: RecordedRun, clock=time.monotonic) -> None:
        self.run = run
        self.clock = clock
        self.t_s = run.start_s
        self.playing = True
        self.speed = 1.0
        self._wall = clock()

    def position_s(self) -> float:
        if self.playing:
            now = self.clock()
            self.t_s = min(self.run.end_s, self.t_s + (now - self._wall) * self.speed)
            self._wall = now
            if self.t_s >= self.run.end_s:
                self.playing = False
        return self.t_s

    def toggle(self) -> None:
        self.position_s()
        self.playing = not self.playing
        self._wall = self.clock()
        if self.playing and self.t_s >= self.run.end_s:
            self.t_s = self.run.start_s

    def seek(self, t_s: float) -> None:
        self.position_s()
        self.t_s = max(self.run.start_s, min(self.run.end_s, t_s))
        self._wall = self.clock()

    def faster(self, steps: int) -> None:
        i = min(range(len(SPEEDS)), key=lambda k: abs(SPEEDS[k] - self.speed))
        self.speed = SPEEDS[max(0, min(len(SPEEDS) - 1, i + steps))]

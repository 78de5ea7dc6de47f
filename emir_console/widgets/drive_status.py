"""The operator's stick at all times: source, X/Y, the leader's set-point, armed or not."""

from __future__ import annotations

from rich.text import Text

from emir_console.snapshot import LoopSnapshot
from emir_console.widgets._lines import LinesWidget
from emir_console.widgets._text import clip as _clip


class StatusLine(LinesWidget):
    """A one-line bar under the panels (the drive line, watch's bus line)."""

    DEFAULT_CSS = """
    StatusLine {
        text-wrap: nowrap;
        text-overflow: ellipsis;
        height: 1;
        padding: 0 1;
        background: $panel;
    }
    """


class DriveStatus(StatusLine):
    """One line under the panels: what the leader is being told and why."""

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.snapshot: LoopSnapshot | None = None
        self.source = "keyboard"
        self.gamepad: str | None = None
        self.recording: str | None = None
        self.simulated = False
        self.bus: str | None = None
        """What the fleet bus is doing (``bus lab · 2 watching``), or None: no bus."""

    def show(
        self,
        snapshot: LoopSnapshot,
        *,
        source: str,
        gamepad: str | None,
        recording: str | None,
        simulated: bool,
        bus: str | None = None,
    ) -> None:
        self.snapshot = snapshot
        self.bus = bus
        self.source = source
        self.gamepad = gamepad
        self.recording = recording
        self.simulated = simulated
        self.redraw()

    def build(self) -> Text:
        snap = self.snapshot
        text = Text()
        if self.simulated:
            text.append(" SIMULATED ", style=f"bold reverse {self.colour('accent', 'yellow')}")
            text.append(" ")
        if snap is None:
            text.append("starting…", style="dim")
            return _clip(text)
        stick = snap.joystick
        x, y = (0, 0) if stick is None else (stick.x, stick.y)
        v, r = snap.leader_command
        text.append(f"{self.source} ", style="bold")
        text.append(f"X{x:+4d} Y{y:+4d} ", style="")
        text.append("→ ", style="dim")
        text.append(f"v{v:+4d} r{r:+3d} %", style="bold")
        if snap.armed and snap.governor and (x or y):
            # What the governor changed, e.g. "turn held to +4 % (R ≥ 1.10 m)".
            text.append(
                "  " + "; ".join(snap.governor), style=f"bold {self.colour('warning', 'yellow')}"
            )
        if not snap.armed:
            text.append(
                "  stick to neutral to drive", style=f"bold {self.colour('warning', 'yellow')}"
            )
        if self.gamepad:
            text.append(f"  gamepad: {self.gamepad}", style="dim")
        if self.recording:
            text.append(f"  ● REC {self.recording}", style=f"bold {self.colour('error', 'red')}")
        if self.bus:
            text.append(f"  {self.bus}", style="dim")
        return _clip(text)

"""Which of the loop's events become toasts (the console and ``watch`` alike).

Every event becomes one, except that the guard's come at most once per robot
per ``guard_interval_s``: the robot's panel shows each activation as it
happens ("GUARD …" on its command line) and the log keeps every one, but on
varied plants the guard speaks several times a second, and a stack of toasts
covered the formation panel and dialogs' titles at 80 × 24. The toast that
follows a quiet spell says how many were folded into it.

Pure: no Textual; time is the events' own (the loop's clock).
"""

from __future__ import annotations

from dataclasses import dataclass

from emir_console.snapshot import Event


@dataclass(frozen=True)
class Toast:
    """What to show: the message, Textual's severity and the timeout in seconds."""

    message: str
    severity: str
    timeout_s: float


class EventToasts:
    """Turns events into toasts; remembers, per robot, the guard's last toast."""

    def __init__(self, guard_interval_s: float = 6.0) -> None:
        self.guard_interval_s = guard_interval_s
        self._guard_shown_s: dict[str, float] = {}
        self._guard_folded: dict[str, int] = {}

    def toast(self, event: Event) -> Toast | None:
        """The toast for ``event``, or None if it is folded into a later one."""
        severity = {"error": "error", "warning": "warning"}.get(event.level, "information")
        timeout_s = 12.0 if severity == "error" else 6.0
        message, robot = event.message, event.guard_robot
        if robot is not None:
            last = self._guard_shown_s.get(robot)
            # Time going back is a new run (watch: another driver): nothing to fold into.
            if last is not None and 0.0 <= event.t_s - last < self.guard_interval_s:
                self._guard_folded[robot] = self._guard_folded.get(robot, 0) + 1
                return None
            self._guard_shown_s[robot] = event.t_s
            folded = self._guard_folded.pop(robot, 0)
            if folded:
                message += f" (and {folded} more since; each on {robot}'s panel and in the log)"
        return Toast(message, severity, timeout_s)

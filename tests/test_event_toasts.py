"""Which loop events become toasts: all of them, the guard's at most once per robot."""

from __future__ import annotations

from emir_console.snapshot import Event
from emir_console.widgets.event_toasts import EventToasts


def _guard(t_s: float, robot: str, what: str = "slow 0%: cc reads 8 cm") -> Event:
    return Event(t_s, "warning", f"guard on {robot}: {what}")


def test_the_guard_toasts_once_per_robot_per_interval_and_counts_the_rest():
    toasts = EventToasts(guard_interval_s=6.0)
    shown = [toasts.toast(_guard(0.2 * k, "blue")) for k in range(10)]  # 2 s of activations
    assert shown[0] is not None and shown[0].severity == "warning"
    assert all(t is None for t in shown[1:])
    # Another robot's guard is its own: not folded into blue's.
    assert toasts.toast(_guard(1.0, "yellow")) is not None
    # After the interval the next one shows, and says how many it stands for.
    later = toasts.toast(_guard(6.5, "blue", "stop: bb read 11 cm"))
    assert later is not None
    assert later.message.startswith("guard on blue: stop: bb read 11 cm")
    assert "9 more" in later.message
    again = toasts.toast(_guard(13.0, "blue"))
    assert again is not None and "more" not in again.message  # nothing folded since
    # A new run (watch: another console drives) starts its clock again: shown at once.
    assert toasts.toast(_guard(0.4, "blue")) is not None


def test_every_other_event_is_a_toast_with_its_severity():
    toasts = EventToasts()
    events = [
        Event(0.0, "info", "formation behind"),
        Event(0.1, "warning", "all robots stopped (space); formation off"),
        Event(0.2, "error", "blue: no status for 0.6 s: formation broken"),
        Event(0.3, "error", "blue: no status for 0.6 s: formation broken"),
    ]
    out = [toasts.toast(e) for e in events]
    assert [t.severity for t in out] == ["information", "warning", "error", "error"]
    assert [t.timeout_s for t in out] == [6.0, 6.0, 12.0, 12.0]
    assert [t.message for t in out] == [e.message for e in events]

"""A gamepad (pygame joystick) as a joystick source, with hot-plug and buttons.

pygame is set up for a headless console before it is imported: no banner on
the Textual screen, the dummy video driver (joystick events need the event
system, not a window), and no SDL signal handlers (SDL would otherwise turn
SIGTERM into a QUIT event and the process would no longer die on SIGTERM).
One thread owns pygame and pumps its events; readers take the latest stick.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

from emir_console.joystick import JoystickReading

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")
os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")


@dataclass(frozen=True, slots=True)
class GamepadMapping:
    """Which axes drive and what the buttons do (an Xbox-style layout by default)."""

    axis_x: int = 0
    """Left stick horizontal: turn (right on the stick turns right)."""
    axis_y: int = 1
    """Left stick vertical: speed (up on the stick drives forward)."""
    deadzone: float = 0.05
    """As ROS joy: a stick within 5 % of centre reads as centre."""
    buttons: tuple[tuple[int, str], ...] = (
        (0, "stop"),  # A
        (1, "formation_behind"),  # B
        (2, "formation_beside"),  # X
        (3, "beep"),  # Y
        (6, "formation_off"),  # Back / Select
        (7, "turn_off"),  # Start: asks for confirmation in the console
    )


def stick_to_axis(value: float, deadzone: float) -> int:
    """A pygame axis (−1…1) to −100…100 with a rescaled dead zone."""
    magnitude = abs(value)
    if magnitude <= deadzone:
        return 0
    scaled = (min(1.0, magnitude) - deadzone) / (1.0 - deadzone)
    return round(100 * scaled) * (1 if value > 0 else -1)


class Gamepad:
    """The first connected gamepad; hot-plug aware. ``read`` is thread-safe.

    ``on_button(action)`` is called from the gamepad thread for mapped buttons.
    """

    name = "gamepad"

    def __init__(
        self,
        mapping: GamepadMapping = GamepadMapping(),
        *,
        on_button: Callable[[str], None] | None = None,
        poll_hz: float = 60.0,
    ) -> None:
        self.mapping = mapping
        self.on_button = on_button
        self.poll_s = 1.0 / poll_hz
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._x = 0
        self._y = 0
        self.device_name: str | None = None
        """The connected gamepad's name, None while none is connected."""
        self.error: str | None = None
        self._ready = threading.Event()

    @property
    def connected(self) -> bool:
        return self.device_name is not None

    def start(self) -> Gamepad:
        self._thread = threading.Thread(target=self._run, name="gamepad", daemon=True)
        self._thread.start()
        self._ready.wait(timeout=5.0)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def read(self, now_s: float) -> JoystickReading | None:
        with self._lock:
            if self.device_name is None:
                return None
            return JoystickReading(self._x, self._y, self.name)

    def _run(self) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - pygame is a dependency
            self.error = f"pygame unavailable: {exc}"
            self._ready.set()
            return
        try:
            pygame.display.init()
            pygame.joystick.init()
        except Exception as exc:
            self.error = f"no joystick support: {exc}"
            self._ready.set()
            return
        sticks: dict[int, object] = {}
        active: int | None = None
        self._ready.set()
        try:
            while not self._stop.wait(self.poll_s):
                for event in pygame.event.get():
                    if event.type == pygame.JOYDEVICEADDED:
                        stick = pygame.joystick.Joystick(event.device_index)
                        sticks[stick.get_instance_id()] = stick
                        if active is None:
                            active = stick.get_instance_id()
                            with self._lock:
                                self.device_name = stick.get_name()
                    elif event.type == pygame.JOYDEVICEREMOVED:
                        sticks.pop(event.instance_id, None)
                        if event.instance_id == active:
                            active = next(iter(sticks), None)
                            with self._lock:
                                self._x = self._y = 0
                                self.device_name = (
                                    None if active is None else sticks[active].get_name()
                                )
                    elif event.type == pygame.JOYBUTTONDOWN and event.instance_id == active:
                        action = dict(self.mapping.buttons).get(event.button)
                        if action is not None and self.on_button is not None:
                            self.on_button(action)
                if active is not None:
                    self._sample(sticks[active])
        finally:
            pygame.joystick.quit()
            pygame.display.quit()

    def _sample(self, stick: object) -> None:
        m = self.mapping
        axes = stick.get_numaxes()  # type: ignore[attr-defined]
        raw_x = stick.get_axis(m.axis_x) if axes > m.axis_x else 0.0  # type: ignore[attr-defined]
        raw_y = stick.get_axis(m.axis_y) if axes > m.axis_y else 0.0  # type: ignore[attr-defined]
        # Stick right (+) means turn right, i.e. negative X in the eMIR convention
        # (+X turns left, like positive rotation); stick up is −1 in SDL.
        x = -stick_to_axis(raw_x, m.deadzone)
        y = -stick_to_axis(raw_y, m.deadzone)
        with self._lock:
            self._x, self._y = x, y

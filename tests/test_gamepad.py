"""A real pygame joystick (SDL's virtual joystick) drives the leader, with hot-plug."""

from __future__ import annotations

import pytest

from emir_console.gamepad import Gamepad, stick_to_axis
from emir_console.session import Session, SessionOptions
from tests.conftest import wait_for


def test_stick_to_axis_deadzone_and_scale() -> None:
    assert stick_to_axis(0.04, 0.05) == 0
    assert stick_to_axis(-0.04, 0.05) == 0
    assert stick_to_axis(1.0, 0.05) == 100
    assert stick_to_axis(-1.0, 0.05) == -100
    assert stick_to_axis(0.525, 0.05) == 50


@pytest.fixture
def gamepad():
    presses: list[str] = []
    pad = Gamepad(on_button=presses.append).start()
    pad.presses = presses
    yield pad
    pad.close()


def test_virtual_joystick_is_read_hot_plugged_and_unplugged(gamepad) -> None:
    from tests.vjoy import VirtualJoystick

    assert gamepad.read(0) is None  # nothing plugged in: no input, the leader stays put
    stick = VirtualJoystick()
    try:
        assert wait_for(lambda: gamepad.connected)
        stick.axis(1, -32767)  # stick fully up: forward
        stick.axis(0, 32767)  # stick fully right: turn right, which is -X
        assert wait_for(lambda: gamepad.read(0) is not None and gamepad.read(0).y == 100)
        assert gamepad.read(0).x == -100
        stick.button(0, True)
        assert wait_for(lambda: "stop" in gamepad.presses)
    finally:
        stick.unplug()
    assert wait_for(lambda: not gamepad.connected)
    assert gamepad.read(0) is None


def test_gamepad_drives_the_simulated_leader(tmp_path) -> None:
    from tests.vjoy import VirtualJoystick

    session = Session(SessionOptions(gamepad=True, log_dir=tmp_path)).start()
    stick = None
    try:
        stick = VirtualJoystick()
        assert wait_for(lambda: session.gamepad.connected)
        # Neutral first: the loop arms only from a centred stick.
        assert wait_for(lambda: session.loop.snapshot is not None and session.loop.snapshot.armed)
        stick.axis(1, -16384)  # half forward
        assert wait_for(lambda: session.loop.snapshot.leader_command[0] > 40)
        assert session.drive.active == "gamepad"
        world = session.server.world
        with session.server.lock:
            start_x = world.pose("red").x_m

        def red_x() -> float:
            with session.server.lock:
                return world.pose("red").x_m

        assert wait_for(lambda: red_x() > start_x + 0.1, 10.0)  # the red robot drove forward
        stick.axis(1, 0)  # let go: the leader stops
        assert wait_for(lambda: session.loop.snapshot.leader_command == (0, 0))
    finally:
        if stick is not None:
            stick.unplug()
        session.shutdown()
    with session.server.lock:
        assert world.firmware("red").mode == 0

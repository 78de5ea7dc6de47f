"""The control loop's heartbeat, leader mapping, intents and failsafes.

Robots here are scripted endpoints behind the real VirtualLink and frame
parser, on a hand-advanced clock, so every step is exact.
"""

from __future__ import annotations

import itertools
import threading
import time

from emir_console import protocol as p
from emir_console.control import (
    Beep,
    ControlLoop,
    LoopConfig,
    SetFormation,
    SetTurnLimit,
    StopAll,
    TurnOff,
)
from emir_console.formation import ControlState, DefaultConfig, FormationMode
from emir_console.joystick import JoystickReading, KeyboardJoystick
from emir_console.link import VirtualLink


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


class Endpoint:
    """A scripted robot: records packets, answers with the status it is given."""

    def __init__(self, distances=(80, 17, 17, 80, 80, 80), battery_v=12.3) -> None:
        self.received: list[p.Frame] = []
        self.parser = p.FrameParser()
        self.distances = distances
        self.battery_v = battery_v
        self.silent = False

    def write(self, data: bytes) -> None:
        self.received += self.parser.feed(data)

    rotation_pct = 0
    azimuth_deg = 0.0

    def read(self) -> bytes:
        if self.silent:
            return b""
        return p.encode_status(
            self.distances,
            self.battery_v,
            0,
            self.rotation_pct,
            0,
            0,
            1,
            azimuth_deg=self.azimuth_deg,
        )

    def names(self) -> list[str]:
        return [f.name for f in self.received]

    def last(self) -> p.CommandPacket:
        return self.received[-1]


class StickAt:
    name = "test"

    def __init__(self, x: int = 0, y: int = 0) -> None:
        self.x, self.y = x, y

    def read(self, now_s: float) -> JoystickReading:
        return JoystickReading(self.x, self.y, self.name)


def rig(n: int = 2, controller_configs: dict[str, object] | None = None, **config):
    clock = Clock()
    endpoints = [Endpoint() for _ in range(n)]
    names = ["red", "blue", "yellow"][:n]
    links = [
        VirtualLink(name, e.write, e.read, clock) for name, e in zip(names, endpoints, strict=True)
    ]
    stick = StickAt()
    loop = ControlLoop(
        links, stick, LoopConfig(**config), clock=clock, controller_configs=controller_configs
    )
    return clock, endpoints, links, stick, loop


def tick(clock, links, loop, dt_s: float = 0.2):
    clock.now_s += dt_s
    for link in links:
        link.pump()
    return loop.step(clock.now_s)


def test_every_step_commands_every_robot() -> None:
    clock, endpoints, links, _stick, loop = rig(3)
    for _ in range(5):
        tick(clock, links, loop)
    for endpoint in endpoints:
        # telemetry-on at connect, then one command per step
        assert endpoint.names() == ["telemetry"] + ["stop"] * 5


def test_leader_mapping_and_arming_from_neutral() -> None:
    clock, endpoints, links, stick, loop = rig(2)
    stick.x, stick.y = 40, 50
    snap = tick(clock, links, loop)
    assert not snap.armed and endpoints[0].last().name == "stop"  # never starts mid-stick
    stick.x, stick.y = 0, 0
    tick(clock, links, loop)
    stick.x, stick.y = 40, 50
    snap = tick(clock, links, loop)
    assert snap.armed
    # v = Y, r = clamp(X * 0.5, +-10): the thesis mapping
    assert endpoints[0].last().args() == (50, 10)
    assert snap.leader_command == (50, 10)
    assert endpoints[1].last().name == "stop"  # formation off: followers idle


def test_stop_all_stops_everything_and_needs_neutral() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    stick.y = 60
    tick(clock, links, loop)
    assert endpoints[0].last().args() == (60, 0)
    loop.post(StopAll())
    snap = tick(clock, links, loop)
    assert endpoints[0].last().name == "stop" and not snap.armed
    assert snap.formation is FormationMode.OFF
    tick(clock, links, loop)
    assert endpoints[0].last().name == "stop"  # the stick is still forward
    stick.y = 0
    tick(clock, links, loop)
    stick.y = 30
    tick(clock, links, loop)
    assert endpoints[0].last().args() == (30, 0)


def test_follower_runs_controller_in_formation() -> None:
    # The governor's ramp would shape Y; this checks the thesis's arithmetic.
    clock, endpoints, links, stick, loop = rig(
        2, start_armed=True, controller="thesis", governor=False
    )
    endpoints[1].distances = (80, 27, 27, 80, 80, 80)  # 10 cm too far
    loop.post(SetFormation(FormationMode.BEHIND))
    snap = tick(clock, links, loop)  # the follower closes the gap even while the leader waits
    assert endpoints[1].last().args() == (26, 0)  # u = 2*10 + 0.1*0 + 0.6*10
    stick.y = 20
    snap = tick(clock, links, loop)
    follower = snap.robots[1]
    assert follower.role == "follower 1" and follower.terms is not None
    # thesis, second step: e = 10, I = 10 (from the first), e_prev = 10:
    # u = 2*10 + 0.1*10 + 0.6*0 = 21 -> move(Y + 21, 0)
    assert endpoints[1].last().args() == (41, 0)


def test_stale_follower_breaks_formation_until_operator_acts() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    loop.post(SetFormation(FormationMode.BEHIND))
    for _ in range(3):  # the follower locks on from three consistent readings
        tick(clock, links, loop)
    stick.y = 30
    tick(clock, links, loop)
    assert endpoints[0].last().name == "move"
    endpoints[1].silent = True
    tick(clock, links, loop, 0.3)
    snap = tick(clock, links, loop, 0.3)  # follower's telemetry now 0.6 s old
    assert snap.broken and "blue's telemetry is 0.6 s old" in snap.broken
    assert endpoints[0].last().name == "stop" and endpoints[1].last().name == "stop"
    endpoints[1].silent = False
    tick(clock, links, loop)
    snap = tick(clock, links, loop)
    assert snap.broken  # latched: fresh telemetry alone does not resume
    assert endpoints[0].last().name == "stop"
    assert any("formation broken" in e.message for e in snap.events)
    loop.post(SetFormation(FormationMode.BEHIND))
    stick.y = 0
    for _ in range(3):  # re-armed from neutral; the follower locks on again
        tick(clock, links, loop)
    stick.y = 30
    snap = tick(clock, links, loop)
    assert snap.broken is None and endpoints[0].last().name == "move"


def test_dead_link_stops_the_others() -> None:
    clock, endpoints, links, stick, loop = rig(3, start_armed=True)
    loop.post(SetFormation(FormationMode.BEHIND))
    tick(clock, links, loop)
    stick.y = 30
    tick(clock, links, loop)
    links[2].set_connected(False, "device vanished")
    snap = tick(clock, links, loop)
    assert "yellow's link is reconnecting" in snap.broken
    assert endpoints[0].last().name == "stop" and endpoints[1].last().name == "stop"
    assert not snap.robots[2].sent


def test_exception_in_a_step_stops_every_robot(monkeypatch) -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    loop.post(SetFormation(FormationMode.BEHIND))
    tick(clock, links, loop)
    stick.y = 30
    tick(clock, links, loop)

    def explode(_inputs):
        raise RuntimeError("controller bug")

    monkeypatch.setattr(loop._controllers[0], "step", explode)
    clock.now_s += 0.2
    for link in links:
        link.pump()
    assert loop.step_safely(clock.now_s) is None
    assert endpoints[0].last().name == "stop" and endpoints[1].last().name == "stop"
    monkeypatch.undo()
    snap = tick(clock, links, loop)
    assert snap.broken and "controller bug" in snap.broken
    assert endpoints[0].last().name == "stop"


def test_beep_turn_off_and_battery_warning() -> None:
    clock, endpoints, links, _stick, loop = rig(2)
    endpoints[1].battery_v = 10.6
    loop.post(Beep(4))
    tick(clock, links, loop)
    assert "beep" in endpoints[0].names() and "beep" in endpoints[1].names()
    snap = tick(clock, links, loop)
    assert snap.robots[1].battery == "critical"
    assert any("blue's battery is 10.6 V" in e.message for e in snap.events)
    loop.post(TurnOff())
    tick(clock, links, loop)
    assert "turn-off" in endpoints[0].names() and "turn-off" in endpoints[1].names()


def test_keyboard_source_latches_setpoints() -> None:
    keys = KeyboardJoystick()
    keys.step(dy=+1)
    keys.step(dy=+1)
    keys.step(dx=-1)
    assert keys.read(0).y == 20 and keys.read(0).x == -20
    keys.zero()
    assert keys.setpoint == (0, 0)


def test_threaded_loop_keeps_rate_and_stops_robots_on_exit() -> None:
    endpoints = [Endpoint(), Endpoint()]
    links = [
        VirtualLink(name, e.write, e.read, time.monotonic)
        for name, e in zip(["red", "blue"], endpoints, strict=True)
    ]
    stick = StickAt(0, 40)
    loop = ControlLoop(links, stick, LoopConfig(rate_hz=20, start_armed=True))
    done = threading.Event()

    def pump() -> None:  # the robots' status packets arrive meanwhile
        while not done.wait(0.02):
            for link in links:
                link.pump()

    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    loop.start()
    deadline = time.monotonic() + 10.0  # generous: the machine may be busy
    while loop.snapshot is None or loop.snapshot.seq < 8:
        assert time.monotonic() < deadline, "the loop never made 8 steps"
        time.sleep(0.02)
    assert loop.stop()  # its thread ended
    done.set()
    pumper.join()
    assert not loop.running
    moves = [f for f in endpoints[0].received if f.name == "move"]
    assert len(moves) >= 5
    assert endpoints[0].last().name == "stop" and endpoints[1].last().name == "stop"
    # Paced, never faster than its rate (a busy machine can only make it slower).
    assert loop.snapshot.period_s >= 0.045


def test_a_stale_leader_is_reported_once_an_outage_whatever_the_stick() -> None:
    """Turned off (or silent), the leader's telemetry ages: one error event says so. At
    neutral there was nothing to disarm, yet it was disarmed, re-armed the next step and
    reported again every other step, the age counting up (0.5, 0.6, 0.8 … s old)."""
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    tick(clock, links, loop)
    endpoints[0].silent = True
    seen: dict[int, str] = {}
    for _ in range(15):
        snap = tick(clock, links, loop)
        seen.update({e.seq: e.message for e in snap.events if e.level == "error"})
        assert endpoints[0].last().name == "stop"
    assert len(seen) == 1 and "red's telemetry is" in next(iter(seen.values()))
    assert "leader stopped" in snap.holding
    stick.y = 30  # pushed during the outage: not driven, disarmed, and no second event
    snap = tick(clock, links, loop)
    assert endpoints[0].last().name == "stop" and not snap.armed
    endpoints[0].silent = False
    tick(clock, links, loop)
    assert endpoints[0].last().name == "stop"  # back, the stick never released
    stick.y = 0
    tick(clock, links, loop)
    endpoints[0].silent = True  # a second outage is a second event
    for _ in range(5):
        snap = tick(clock, links, loop)
        seen.update({e.seq: e.message for e in snap.events if e.level == "error"})
    assert len(seen) == 2


def test_leader_with_stale_telemetry_is_stopped_even_without_formation() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    stick.y = 40
    tick(clock, links, loop)
    assert endpoints[0].last().args() == (40, 0)
    endpoints[0].silent = True
    tick(clock, links, loop, 0.3)
    snap = tick(clock, links, loop, 0.3)
    assert endpoints[0].last().name == "stop" and not snap.armed
    assert "red's telemetry is 0.6 s old: leader stopped" in snap.holding
    endpoints[0].silent = False
    tick(clock, links, loop)
    assert endpoints[0].last().name == "stop"  # back, but the stick was never released
    stick.y = 0
    tick(clock, links, loop)
    stick.y = 20
    tick(clock, links, loop)
    assert endpoints[0].last().args() == (20, 0)


def test_flipped_robot_gets_negated_rotation_and_reports_are_turned_back() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True, flip_rotation=("red",))
    stick.x, stick.y = 20, 30  # r = +10: turn left in the eMIR convention
    snap = tick(clock, links, loop)
    assert endpoints[0].last().args() == (30, -10)  # this firmware turns left on -r
    assert snap.leader_command == (30, 10)
    # Turning left, both robots report it their own way: the flipped one as -r and a
    # falling azimuth. The loop turns red's reports back; blue's pass unchanged.
    for endpoint in endpoints:
        endpoint.rotation_pct, endpoint.azimuth_deg = -10, 350.0
    snap = tick(clock, links, loop)
    red, blue = snap.robots[0].telemetry, snap.robots[1].telemetry
    assert (red.rotation_pct, red.azimuth_deg) == (10, 10.0)
    assert (blue.rotation_pct, blue.azimuth_deg) == (-10, 350.0)


def follower_asking(monkeypatch, **request):
    """A thesis follower behind (no governor) whose every command also asks its leader
    for ``request`` (``leader_turn_scale``, ``leader_speed_scale``: a value, or a
    callable read at each step)."""
    from dataclasses import replace

    rigged = rig(2, start_armed=True, controller="thesis", governor=False)
    clock, _endpoints, links, _stick, loop = rigged
    loop.post(SetFormation(FormationMode.BEHIND))
    tick(clock, links, loop)
    controller = loop._controllers[0]
    real_step = controller.step

    def step(inputs):
        asked = {k: v() if callable(v) else v for k, v in request.items()}
        return replace(real_step(inputs), **asked)

    monkeypatch.setattr(controller, "step", step)
    return rigged


def test_followers_can_ask_the_leader_for_a_gentler_turn(monkeypatch) -> None:
    # The governor's envelope would also shape this turn; this checks the easing alone.
    clock, _endpoints, links, stick, loop = follower_asking(monkeypatch, leader_turn_scale=0.5)
    stick.x, stick.y = 20, -30  # backing up on a turn: r = 10
    tick(clock, links, loop)  # the follower's request applies from the next step
    snap = tick(clock, links, loop)
    assert snap.leader_command == (-30, 5)  # speed kept, turn halved


def test_a_follower_reading_its_leader_too_near_vetoes_the_leaders_motion_toward_it() -> None:
    """Beside, the leader has no rangers on its left, where its follower rides: a left
    turn would swing its nose into it. Behind, backing up drives into the follower."""
    clock, endpoints, links, stick, loop = rig(2, start_armed=True, governor=False)
    endpoints[1].distances = (80, 80, 80, 9, 10, 80)  # the follower's flank pair: 9/10 cm
    loop.post(SetFormation(FormationMode.BESIDE))
    stick.x, stick.y = 20, 30  # the operator turns the leader left, toward the follower
    for _ in range(4):
        snap = tick(clock, links, loop)
    leader = snap.robots[0]
    assert leader.requested is not None and leader.requested[1] > 0
    assert leader.command is not None and leader.command[1] == 0
    assert any("nothing toward blue" in g for g in leader.guard)
    assert any("guard on red" in e.message for e in snap.events)


def test_beside_a_follower_with_its_nose_across_the_leaders_path_stops_the_leader() -> None:
    """The follower's dd reads the leader at 9 cm and its ee at 20: its nose is angled in,
    across the leader's path, and the leader driving on runs into it (the thesis
    controller did so: its front-left ranger aa read fold-back, 9 -> 13 -> 29 cm, as
    the corner closed). Parallel at the same nearness, the leader drives on."""

    def leader_after(flank: tuple[int, int]):
        clock, endpoints, links, stick, loop = rig(2, start_armed=True, governor=False)
        endpoints[1].distances = (80, 80, 80, *flank, 80)
        loop.post(SetFormation(FormationMode.BESIDE))
        stick.x, stick.y = 0, 40
        for _ in range(4):
            snap = tick(clock, links, loop)
        return snap.robots[0], endpoints[0].last()

    across, sent = leader_after((9, 20))
    assert across.requested is not None and across.requested[0] > 0
    assert across.command is None and sent.name == "stop"  # not moving: stopped
    assert any("nothing toward blue" in g for g in across.guard)
    parallel, sent = leader_after((10, 10))
    assert parallel.command is not None and parallel.command[0] > 0
    assert sent.args()[0] > 0


def test_a_formation_started_while_driving_holds_the_leader_until_the_followers_answer() -> None:
    """Formation off, the leader driven at Y 40; then behind: on that step the followers
    have not answered yet, so the leader is held (it was driven for one step before)."""
    clock, endpoints, links, stick, loop = rig(2, start_armed=True, governor=True)
    endpoints[1].distances = (90, 17, 17, 90, 90, 90)
    stick.y = 40
    for _ in range(3):
        snap = tick(clock, links, loop)
    assert snap.leader_command[0] > 0  # formation off: driven as asked
    loop.post(SetFormation(FormationMode.BEHIND))
    snap = tick(clock, links, loop)
    assert snap.leader_command == (0, 0)
    assert any("held" in g for g in snap.governor)


def test_a_switch_straight_between_formations_keeps_where_the_leader_is() -> None:
    """behind → beside: the follower's controller keeps where its leader is and drives to
    the leader's left, the leader held (or, with the move off, says as a warning naming
    it where to place it). Through "off" nothing is kept (the leader drove unwatched):
    the fresh start reads where the follower stands now, locks on behind, and then
    switches the same way."""

    def switched(via_off: bool, move: bool = False, steps: int = 3):
        configs = {} if move else {"default": DefaultConfig(move_after_switch=False)}
        clock, endpoints, links, _stick, loop = rig(2, start_armed=True, controller_configs=configs)
        endpoints[1].distances = (90, 17, 17, 90, 90, 90)  # on the plate, behind; nothing else
        loop.post(SetFormation(FormationMode.BEHIND))
        for _ in range(5):
            tick(clock, links, loop)
        if via_off:
            loop.post(SetFormation(FormationMode.OFF))
            tick(clock, links, loop)
        loop.post(SetFormation(FormationMode.BESIDE))
        snaps = [tick(clock, links, loop) for _ in range(steps)]
        events = {e.seq: e for s in snaps for e in s.events}.values()
        return snaps, [e.message for e in events if e.level in ("warning", "info")]

    snaps, events = switched(via_off=False)
    follower = snaps[-1].robots[1]
    assert follower.command is None  # stopped
    assert "place this follower on its left" in follower.terms.reason
    assert [e for e in events if e.startswith("blue ")] == [
        "blue (on red): " + follower.terms.reason + " (the leader is held)"
    ]
    snaps, events = switched(via_off=True, steps=8)
    assert all(s.robots[1].command is None for s in snaps)  # still throughout
    assert all(s.leader_command == (0, 0) for s in snaps)
    first = snaps[0].robots[1].terms
    assert first.state is ControlState.MOVING  # not "leader lost": it is not looking
    assert first.reason.startswith("placed behind its leader, not beside: locking on there")
    assert "place this follower on its left" in snaps[-1].robots[1].terms.reason
    told = [e for e in events if e.startswith("blue ")]
    placed = "blue (on red): placed behind its leader, not beside: locking on there"
    assert told[0] == placed  # the move off: it will not move…
    assert told[1] == (  # …and it says so
        "blue (on red): placed behind its leader, not beside, and the move there is off:"
        " place this follower on its left, then select beside again (or select behind)"
        " (the leader is held)"
    )
    # As shipped: it turns on the spot to drive out to the leader's left, the leader
    # held, and no one is told to do anything.
    snaps, events = switched(via_off=False, move=True)
    follower = snaps[-1].robots[1]
    assert follower.command == (0, 15)
    assert follower.terms.state is ControlState.MOVING
    assert follower.terms.reason == "switched to beside: leg 1 of 2: turning to face along it"
    assert not any(e.startswith("blue ") for e in events)
    # …and through "off" the same, once it has locked on behind.
    snaps, events = switched(via_off=True, move=True, steps=8)
    follower = snaps[-1].robots[1]
    assert follower.command == (0, 15)
    assert follower.terms.reason == "switched to beside: leg 1 of 2: turning to face along it"
    assert [e for e in events if e.startswith("blue ")] == [placed + ", then moving"]


def test_a_planned_move_after_a_switch_is_not_counted_as_a_loss() -> None:
    """behind → beside, the follower driving out to its new place: its flank pair sees
    nothing there yet, and that is the move, not a lost leader. The figures pick up
    again after the move (a loss then is a loss)."""
    clock, endpoints, links, _stick, loop = rig(2, start_armed=True)
    endpoints[1].distances = (90, 17, 17, 90, 90, 90)  # on the plate, behind; nothing beside
    loop.post(SetFormation(FormationMode.BEHIND))
    for _ in range(5):
        tick(clock, links, loop)
    loop.post(SetFormation(FormationMode.BESIDE))
    states = [tick(clock, links, loop).robots[1].terms.state for _ in range(8)]
    assert states.count(ControlState.MOVING) >= 6  # a loss needs a few packets in a row
    blue = loop.figures.followers["blue"]
    assert blue.loss_events == 0
    snap = loop.snapshot
    assert snap is not None and snap.robots[1].measured is not None
    assert snap.robots[1].measured.latest is None  # no stale sample of the behind pair
    # The same packets with the follower not moving: a loss, counted.
    (status,) = p.FrameParser().feed(endpoints[1].read())
    for _ in range(3):
        loop.figures.add_status("blue", status, FormationMode.BESIDE)
    assert blue.loss_events == 1


# ------------------------------------------------------------ failsafes, one by one


def test_leader_link_down_stops_it_and_driving_resumes_only_from_neutral() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    stick.y = 30
    tick(clock, links, loop)
    assert endpoints[0].last().args() == (30, 0)
    links[0].set_connected(False, "Bluetooth dropped")
    snap = tick(clock, links, loop)
    assert snap.holding == "red's link is reconnecting: leader stopped"
    assert snap.leader_command == (0, 0) and not snap.robots[0].sent
    assert endpoints[1].last().name == "stop"  # the follower is not left moving
    links[0].set_connected(True)
    snap = tick(clock, links, loop)  # back, the stick still at 30: not driven
    assert snap.holding is None and not snap.armed
    assert endpoints[0].last().name == "stop"
    stick.y = 0
    tick(clock, links, loop)
    stick.y = 30
    snap = tick(clock, links, loop)
    assert snap.armed and endpoints[0].last().args() == (30, 0)


def test_formation_waits_for_a_robot_that_never_spoke_without_breaking() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)
    endpoints[1].silent = True  # blue switched on late
    loop.post(SetFormation(FormationMode.BEHIND))
    stick.y = 30
    for _ in range(3):
        snap = tick(clock, links, loop)
        assert snap.holding == "waiting for the first telemetry from blue"
        assert snap.broken is None
        assert endpoints[0].last().name == "stop" and endpoints[1].last().name == "stop"
    endpoints[1].silent = False
    snap = tick(clock, links, loop)
    assert snap.holding is None and snap.broken is None
    assert endpoints[0].last().name == "move"  # the leader drives once both are heard


def test_battery_bands_raise_one_event_per_change() -> None:
    clock, endpoints, links, _stick, loop = rig(1)

    def messages() -> list[str]:
        return [e.message for e in loop.snapshot.events if "battery" in e.message]

    for volts, band in [
        (12.3, "ok"),
        (10.9, "warning"),
        (10.9, "warning"),
        (10.8, "warning"),
        (10.6, "critical"),
        (10.6, "critical"),
        (12.0, "ok"),
        (10.95, "warning"),
    ]:
        endpoints[0].battery_v = volts
        snap = tick(clock, links, loop)
        assert snap.robots[0].battery == band, volts
    assert messages() == [
        "red's battery is 10.9 V",
        "red's battery is 10.6 V: it cuts out at 10.5 V, stop and charge",
        "red's battery is 10.9 V",  # low again after a recharge: said again
    ]  # fmt: skip


def test_a_failing_snapshot_listener_is_reported_and_the_loop_goes_on() -> None:
    clock, endpoints, links, stick, loop = rig(2, start_armed=True)

    def broken(_snapshot) -> None:
        raise KeyError("recorder bug")

    loop.add_listener(broken)
    stick.y = 30
    first = tick(clock, links, loop)
    assert first is loop.snapshot and endpoints[0].last().args() == (30, 0)
    snap = tick(clock, links, loop)
    assert snap.seq == first.seq + 1 and endpoints[0].last().args() == (30, 0)
    assert any("snapshot listener failed: 'recorder bug'" in e.message for e in snap.events)


def test_stop_all_reaches_the_others_when_one_link_raises(monkeypatch) -> None:
    clock, endpoints, links, _stick, loop = rig(3, start_armed=True)
    tick(clock, links, loop)

    def broken(_packet) -> bool:
        raise OSError("write failed")

    monkeypatch.setattr(links[0], "send", broken)
    before = [e.names().count("stop") for e in endpoints]
    loop.stop_all_robots()
    after = [e.names().count("stop") for e in endpoints]
    assert after[0] == before[0]
    assert after[1] == before[1] + 2 and after[2] == before[2] + 2  # twice: radios lose one


def test_a_stalled_machine_gets_no_burst_of_commands() -> None:
    """After a stall the loop resumes at its rate; it does not replay the missed steps."""
    offset = [0.0]
    stall_after = 3
    stamps: list[float] = []
    links = [VirtualLink("red", Endpoint().write, Endpoint().read, time.monotonic)]

    def clock() -> float:
        return time.monotonic() + offset[0]

    loop = ControlLoop(links, StickAt(), LoopConfig(rate_hz=10), clock=clock)

    def on_step(_snapshot) -> None:
        stamps.append(time.monotonic())
        if len(stamps) == stall_after:
            offset[0] += 2.0  # the machine froze for 2 s (20 periods)

    loop.add_listener(on_step)
    loop.start()
    deadline = time.monotonic() + 10.0
    while len(stamps) < stall_after + 4:
        assert time.monotonic() < deadline, "the loop stalled"
        time.sleep(0.01)
    assert loop.stop()
    after = stamps[stall_after:]
    gaps = [b - a for a, b in itertools.pairwise(after)]
    # A burst replays the missed 20 steps back to back (gaps ≈ 0); paced, each waits
    # about a period (0.1 s). A busy machine only makes the gaps longer.
    assert min(gaps) > 0.05, gaps


def test_a_lagging_follower_slows_the_leader_and_a_lost_one_stops_it(monkeypatch) -> None:
    scale = [0.5]
    clock, endpoints, links, stick, loop = follower_asking(
        monkeypatch, leader_speed_scale=lambda: scale[0]
    )
    stick.y = 40
    tick(clock, links, loop)  # a follower's request applies from the next step
    snap = tick(clock, links, loop)
    assert snap.leader_request == (40, 0) and snap.leader_command == (20, 0)
    assert endpoints[0].last().args() == (20, 0)
    assert any("leader slowed to 50% of the asked speed for blue" in n for n in snap.governor)
    scale[0] = 0.0  # lost: the leader must stop
    tick(clock, links, loop)
    snap = tick(clock, links, loop)
    assert snap.leader_command == (0, 0) and endpoints[0].last().name == "stop"


def test_the_turn_limit_changes_live_and_a_bad_one_is_refused() -> None:
    clock, endpoints, links, stick, loop = rig(1, start_armed=True)
    stick.x, stick.y = 100, 30  # hard left: r clamps to the limit
    assert tick(clock, links, loop).leader_command == (30, 10)  # the thesis's 10 %
    loop.post(SetTurnLimit(30))
    snap = tick(clock, links, loop)
    assert snap.turn_limit_pct == 30 and snap.leader_command == (30, 30)
    assert endpoints[0].last().args() == (30, 30)
    for bad in (0, -5, 150, float("nan")):
        loop.post(SetTurnLimit(bad))
        snap = tick(clock, links, loop)
        assert snap.turn_limit_pct == 30 and snap.leader_command == (30, 30)
    refused = [e.message for e in snap.events if "refused" in e.message]
    assert len(refused) == 4 and "give 1..100 %; it stays 30 %" in refused[0]


def test_the_loop_says_as_news_when_a_follower_finds_its_leader_after_a_warning() -> None:
    """Switched back to behind with the rays blank past the search's time: a warning
    names the follower and says to place it. The leader then shows where it was, the
    follower locks on, and the loop says so once at level "info" (not a warning)."""
    configs = {"default": DefaultConfig(move_after_switch=False)}
    clock, endpoints, links, _stick, loop = rig(2, start_armed=True, controller_configs=configs)
    endpoints[1].distances = (90, 17, 17, 90, 90, 90)
    loop.post(SetFormation(FormationMode.BEHIND))
    for _ in range(5):
        tick(clock, links, loop)
    loop.post(SetFormation(FormationMode.BESIDE))
    for _ in range(3):
        before = max(e.seq for e in tick(clock, links, loop).events)  # its beside warning
    endpoints[1].distances = (90, 90, 90, 90, 90, 90)
    loop.post(SetFormation(FormationMode.BEHIND))
    events = {}
    for _ in range(30):
        events.update({e.seq: e for e in tick(clock, links, loop).events})
    endpoints[1].distances = (90, 17, 17, 90, 90, 90)
    for _ in range(8):
        snap = tick(clock, links, loop)
        events.update({e.seq: e for e in snap.events})
    assert snap.robots[1].terms.state in (ControlState.TRACKING, ControlState.CORRECTING)
    said = [
        (e.level, e.message)
        for e in events.values()
        if e.seq > before and e.message.startswith("blue ")
    ]
    assert [level for level, _ in said] == ["warning", "info"]
    assert "place this follower behind it" in said[0][1]
    assert said[1][1] == (
        "blue (on red): found the leader after all and follows it (behind): no need to place it"
    )

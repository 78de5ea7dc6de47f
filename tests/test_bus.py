"""The fleet bus: its contract, its bounded queue, and real Zenoh sessions on loopback."""

from __future__ import annotations

import functools
import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from emir_console.bus import BusOptions, BusPublisher, BusWatcher, zenoh_config_record
from emir_console.bus_payloads import (
    DEFAULT_ENDPOINT,
    SCHEMA,
    BusError,
    BusKeys,
    decode_event,
    decode_snapshot,
    event_payload,
    parse_console_key,
    snapshot_payload,
)
from emir_console.control import ControlLoop, LoopConfig
from emir_console.formation import FormationMode
from emir_console.joystick import ScriptedJoystick, ScriptRow
from emir_console.link import VirtualLink
from emir_console.record import read_log
from emir_console.snapshot import Event
from tests.conftest import wait_for

ROOT = Path(__file__).resolve().parent.parent


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def simulated_loop(robots=("red", "blue"), formation=FormationMode.BEHIND):
    """A real loop on virtual links to the simulator, and a function that runs it."""
    from emir_console.sim.world import World, WorldConfig

    world = World(WorldConfig(robots=robots, formation="behind", seed=3))
    clock = lambda: world.now_s  # noqa: E731
    links = [
        VirtualLink(n, functools.partial(world.write, n), functools.partial(world.read, n), clock)
        for n in robots
    ]
    loop = ControlLoop(
        links,
        ScriptedJoystick([ScriptRow(0.0, 0, 40), ScriptRow(60.0, 20, 40)]),
        LoopConfig(formation=formation, start_armed=True),
        clock=clock,
    )

    def run(seconds: float):
        snap = None
        for i in range(round(seconds / 0.01)):
            if i % 20 == 0:
                snap = loop.step_safely(world.now_s) or snap
            world.step(0.01)
            for link in links:
                link.pump()
        return snap

    return loop, links, run


# ---------------------------------------------------------------- the contract (pure)


def test_keys_follow_the_contract() -> None:
    keys = BusKeys("lab")
    assert keys.telemetry("red") == "emir/lab/robots/red/telemetry"
    assert keys.command("blue") == "emir/lab/robots/blue/command"
    assert keys.formation == "emir/lab/formation"
    assert keys.events == "emir/lab/events"
    assert keys.console("x") == "emir/lab/consoles/x"
    assert keys.estop == "emir/lab/estop"
    assert keys.robot_of("emir/lab/robots/red/telemetry") == "red"
    assert keys.robot_of("emir/other/robots/red/telemetry") is None


@pytest.mark.parametrize("fleet", ["Lab", "", "lab/2", "a b", "x" * 40, "lab*"])
def test_a_fleet_name_that_is_no_key_segment_is_refused_by_name(fleet: str) -> None:
    with pytest.raises(BusError, match="fleet name") as info:
        BusKeys(fleet)
    assert repr(fleet) in str(info.value)


def test_an_endpoint_that_is_not_zenoh_says_how_to_write_one() -> None:
    with pytest.raises(BusError) as info:
        BusOptions(listen=("127.0.0.1:7447",))
    assert "'127.0.0.1:7447'" in str(info.value)
    assert DEFAULT_ENDPOINT in str(info.value)


def test_a_loop_snapshot_crosses_the_bus_unchanged() -> None:
    _loop, _links, run = simulated_loop(("red", "blue", "yellow"))
    snap = run(4.0)
    assert snap is not None and snap.robots[1].terms is not None
    assert snap.robots[1].telemetry is not None and snap.robots[1].measured is not None
    payload = snapshot_payload(snap)
    record = json.loads(payload)
    assert record["schema"] == SCHEMA and record["formation"] == record["mode"] == "behind"
    assert record["robots"][1]["terms"]["state"] in ("tracking", "correcting")
    back = decode_snapshot(payload)
    assert back == snap
    assert back.robots[1].telemetry.raw == snap.robots[1].telemetry.raw  # compare=False field


def test_a_payload_of_another_contract_is_refused_naming_the_schema() -> None:
    with pytest.raises(BusError, match="emir-console-bus/0"):
        decode_snapshot(json.dumps({"schema": "emir-console-bus/0"}))
    with pytest.raises(BusError, match="not JSON"):
        decode_snapshot(b"\xff\x00")
    with pytest.raises(BusError, match="contract"):
        decode_snapshot(json.dumps({"schema": SCHEMA, "t_s": "soon"}))


def test_events_and_console_tokens_round_trip() -> None:
    event = Event(12.5, "warning", "guard: blue slowed", seq=4)
    assert decode_event(event_payload(event, "host-1")) == event
    info = parse_console_key("emir/lab/consoles/lab-pc-1234.drives")
    assert info is not None and info.console_id == "lab-pc-1234" and info.drives
    assert parse_console_key("emir/lab/consoles/nothing") is None


def test_the_bus_stays_on_loopback_and_never_scouts() -> None:
    publisher = BusPublisher(BusOptions())
    assert publisher.options.listen == (DEFAULT_ENDPOINT,) == ("tcp/127.0.0.1:7447",)
    record = zenoh_config_record(publisher.options)
    assert record["mode"] == "peer"
    assert record["scouting/multicast/enabled"] is False
    assert record["scouting/gossip/enabled"] is False
    assert record["listen/endpoints"] == ["tcp/127.0.0.1:7447"]
    assert BusWatcher(BusOptions()).options.connect == ("tcp/127.0.0.1:7447",)


# ---------------------------------------------------------------- the queue


def test_a_full_queue_drops_the_oldest_and_counts_it() -> None:
    publisher = BusPublisher(BusOptions(queue_size=8))  # not started: nothing drains it
    for i in range(13):
        publisher.offer_command("red", float(i), b"#0100C0/")
    assert publisher.stats.dropped == 5
    times = [args[1] for _kind, args in publisher._queue]
    assert times == [float(i) for i in range(5, 13)]


def test_a_stalled_flooded_bus_never_blocks_the_loop() -> None:
    """Every put hangs (a dead network): the loop and its links still step, all of them."""
    endpoint = free_endpoint()
    publisher = BusPublisher(BusOptions(listen=(endpoint,), queue_size=16)).start()
    release = threading.Event()
    publisher._put = lambda key, payload: release.wait(30)  # the network hangs
    loop, links, run = simulated_loop(("red", "blue", "yellow"))
    for link in links:
        link.add_listener(publisher.frame_listener(link.name))
        link.add_send_listener(publisher.send_listener(link.name))
    loop.add_listener(publisher.offer_snapshot)
    stepped: list = []
    runner = threading.Thread(target=lambda: stepped.append(run(5.0)), daemon=True)
    runner.start()
    try:
        runner.join(20.0)
        assert not runner.is_alive(), "the loop waited on the bus"
        snap = stepped[0]
        assert snap.seq >= 24  # 5 s of virtual time at 5 Hz: every step was taken
        assert snap.formation is FormationMode.BEHIND and snap.broken is None
        assert len(publisher._queue) <= 16
        assert publisher.stats.dropped > 100  # flooded: the oldest went
    finally:
        release.set()
        publisher.close()


# ---------------------------------------------------------------- real sessions


def test_the_watcher_sees_what_the_driver_publishes_and_its_estop_arrives() -> None:
    endpoint = free_endpoint()
    estops: list[str] = []
    publisher = BusPublisher(
        BusOptions(listen=(endpoint,)), on_estop=estops.append, console="driver-1"
    ).start()
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="watcher-1").start()
    try:
        assert watcher.wait_connected(5.0) is None
        telemetry: list[dict] = []
        commands: list[dict] = []
        watcher._session.declare_subscriber(
            "emir/lab/robots/*/telemetry", lambda s: telemetry.append(json.loads(bytes(s.payload)))
        )
        watcher._session.declare_subscriber(
            "emir/lab/robots/*/command", lambda s: commands.append(json.loads(bytes(s.payload)))
        )
        assert wait_for(lambda: watcher.state().driver is not None, 5.0)
        assert watcher.state().driver.console_id == "driver-1"
        loop, links, run = simulated_loop()
        for link in links:
            link.add_listener(publisher.frame_listener(link.name))
            link.add_send_listener(publisher.send_listener(link.name))
        loop.add_listener(publisher.offer_snapshot)

        def seen() -> bool:
            run(0.2)
            state = watcher.state()
            moved = any(c["name"] == "move" for c in commands)
            return state.snapshot is not None and bool(telemetry) and moved

        assert wait_for(seen, 10.0)
        record = telemetry[-1]
        for name in (
            "t",
            "robot",
            "distances_cm",
            "battery_v",
            "speed_pct",
            "rotation_pct",
            "pwm_pct",
            "mode",
            "digital_inputs",
            "azimuth_deg",
            "path_cm",
            "angle_deg",
        ):
            assert name in record, name  # fmt: skip
        assert {c["name"] for c in commands} >= {"move"}
        assert [r.name for r in watcher.state().snapshot.robots] == ["red", "blue"]
        watcher.estop("test")
        assert wait_for(lambda: estops == ["watcher-1"], 5.0)
    finally:
        watcher.close()
        publisher.close()
    assert publisher.stats.failed == 0


def test_the_watcher_sees_the_driver_leave() -> None:
    endpoint = free_endpoint()
    publisher = BusPublisher(BusOptions(listen=(endpoint,)), console="driver-2").start()
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="watcher-2").start()
    try:
        assert wait_for(lambda: watcher.state().driver is not None, 5.0)
        publisher.close()
        assert wait_for(lambda: watcher.state().driver is None, 5.0)
        assert wait_for(lambda: not watcher.connected, 5.0)
        assert "nothing answers" in watcher.why_not_connected()
    finally:
        watcher.close()


def test_a_watcher_finds_the_driver_when_it_comes_back() -> None:
    endpoint = free_endpoint()
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="watcher-3").start()
    try:
        assert not watcher.connected
        publisher = BusPublisher(BusOptions(listen=(endpoint,)), console="driver-3").start()
        try:
            assert wait_for(lambda: watcher.state().driver is not None, 15.0)
        finally:
            publisher.close()
    finally:
        watcher.close()


def _acl_config(tmp_path: Path, *, watchers_may_estop: bool = True) -> Path:
    """The lab-network example of docs/bus.md, with its password file in tmp_path."""
    text = (ROOT / "docs" / "bus-acl.json5").read_text(encoding="utf-8")
    if not watchers_may_estop:  # as docs/bus.md says: drop the rule from the policy
        policy = '{ rules: ["watch", "receive", "estop"], subjects: ["watchers"] }'
        assert policy in text
        text = text.replace(policy, '{ rules: ["watch", "receive"], subjects: ["watchers"] }')
    users = tmp_path / "bus-users.txt"
    users.write_text(
        "driver:drive-secret\nobserver:watch-secret\nstudent:student-secret\n",
        encoding="utf-8",
    )
    path = tmp_path / "bus-acl.json5"
    path.write_text(text.replace("/etc/emir-console/bus-users.txt", str(users)), "utf-8")
    return path


def _acl_driver(tmp_path: Path, *, watchers_may_estop: bool = True):
    """A driving console under the lab ACL: (its endpoint, it, the e-stop senders it
    was told of, every key its own subscriber heard)."""
    endpoint = free_endpoint()
    estops: list[str] = []
    config = _acl_config(tmp_path, watchers_may_estop=watchers_may_estop)
    publisher = BusPublisher(
        BusOptions(listen=(endpoint,), zenoh_config=config, user="driver",
                   password="drive-secret"),
        on_estop=estops.append,
    ).start()  # fmt: skip
    heard: list[str] = []
    publisher._session.declare_subscriber("emir/lab/**", lambda s: heard.append(str(s.key_expr)))
    return endpoint, publisher, estops, heard


def _logged_in_watcher(endpoint: str, user: str, password: str, console: str) -> BusWatcher:
    """A watcher that logs in to ``endpoint`` as ``user`` (started)."""
    options = BusOptions(connect=(endpoint,), user=user, password=password)
    return BusWatcher(options, console=console).start()


def test_a_wrong_password_means_no_connection_and_a_clear_message(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    config = _acl_config(tmp_path)
    publisher = BusPublisher(
        BusOptions(listen=(endpoint,), zenoh_config=config, user="driver", password="drive-secret")
    ).start()
    try:
        wrong = BusWatcher(
            BusOptions(connect=(endpoint,), user="observer", password="guess")
        ).start()
        try:
            message = wrong.wait_connected(2.0)
        finally:
            wrong.close()
        assert message is not None and "refused" in message and "password" in message
        right = BusWatcher(
            BusOptions(connect=(endpoint,), user="observer", password="watch-secret")
        ).start()
        try:
            assert right.wait_connected(5.0) is None
        finally:
            right.close()
    finally:
        publisher.close()


def test_a_second_console_driving_the_same_fleet_is_seen_by_both_and_by_watchers() -> None:
    """One console drives a fleet. A second driver on the same fleet (its snapshots
    would interleave with the first's) is reported by each, and by a watcher."""
    endpoint = free_endpoint()
    first = BusPublisher(BusOptions(listen=(endpoint,)), console="lab-pc").start()
    other = free_endpoint()  # after the first listens: never the same port
    second = BusPublisher(
        BusOptions(listen=(other,), connect=(endpoint,)), console="laptop"
    ).start()
    # Peers do not forward for each other (a router would): the watcher joins both, as
    # it would see both through a router.
    watcher = BusWatcher(BusOptions(connect=(endpoint, other)), console="projector").start()
    try:
        assert wait_for(lambda: first.other_drivers == ("laptop",), 10.0)
        assert wait_for(lambda: second.other_drivers == ("lab-pc",), 10.0)
        assert wait_for(lambda: len(watcher.state().drivers) == 2, 10.0)
        assert wait_for(lambda: first.watchers == 1, 10.0)  # the watcher, not the other driver
        second.close()
        assert wait_for(lambda: first.other_drivers == (), 10.0)
        assert wait_for(lambda: [c.console_id for c in watcher.state().drivers] == ["lab-pc"], 10.0)
    finally:
        watcher.close()
        second.close()
        first.close()


def test_a_driver_refused_by_the_router_it_joins_says_so(tmp_path: Path) -> None:
    """A driving console told to join an authenticating peer or router with a wrong
    password would publish to nobody; it says so (the drive line and a warning)."""
    import zenoh

    endpoint = free_endpoint()
    config = zenoh.Config.from_file(str(_acl_config(tmp_path)))
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(config)  # stands in for the lab's router
    try:
        wrong = BusPublisher(
            BusOptions(listen=(free_endpoint(),), connect=(endpoint,), user="driver",
                       password="guess")
        ).start()  # fmt: skip
        right = BusPublisher(
            BusOptions(listen=(free_endpoint(),), connect=(endpoint,), user="driver",
                       password="drive-secret")
        ).start()  # fmt: skip
        try:
            assert wait_for(lambda: wrong.stats.not_joined is not None, 10.0)
            assert "refused" in wrong.stats.not_joined and "password" in wrong.stats.not_joined
            assert wait_for(lambda: right.joined_checks >= 1, 10.0)  # judged, not unjudged
            assert right.stats.not_joined is None
        finally:
            wrong.close()
            right.close()
    finally:
        router.close()
    with socket.socket() as dead:  # bound, never listening: nothing answers there
        dead.bind(("127.0.0.1", 0))
        nowhere = f"tcp/127.0.0.1:{dead.getsockname()[1]}"
        nobody = BusPublisher(BusOptions(listen=(free_endpoint(),), connect=(nowhere,)))
        nobody.start()
        try:
            assert wait_for(lambda: nobody.stats.not_joined is not None, 10.0)
            assert "nothing answers" in nobody.stats.not_joined
        finally:
            nobody.close()


def test_the_acl_lets_only_the_driver_publish_and_watchers_estop(tmp_path: Path) -> None:
    endpoint, publisher, estops, heard = _acl_driver(tmp_path)
    os.environ["EMIR_BUS_PASSWORD"] = "watch-secret"  # the documented way to pass it
    try:
        watcher = BusWatcher(
            BusOptions(connect=(endpoint,), user="observer"), console="observer-pc"
        ).start()
    finally:
        del os.environ["EMIR_BUS_PASSWORD"]
    try:
        assert watcher.wait_connected(5.0) is None
        session = watcher._session
        session.put("emir/lab/robots/red/telemetry", b"{}")
        session.put("emir/lab/robots/red/command", b"{}")
        session.put("emir/lab/formation", b"{}")
        watcher.estop()
        assert wait_for(lambda: estops == ["observer-pc"], 5.0)
        # The three puts before it were refused (the driver's own subscriber hears the
        # e-stop a moment after its handler: wait for it, then compare the whole list).
        assert wait_for(lambda: heard == ["emir/lab/estop"], 5.0), heard
    finally:
        watcher.close()
        publisher.close()


_PUTTER = """
import json, sys, time
import zenoh
endpoint, user, password = sys.argv[1:4]
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
session = zenoh.open(config)
deadline = time.monotonic() + 5
while not list(session.info.peers_zid()) and time.monotonic() < deadline:
    time.sleep(0.05)
print("joined" if list(session.info.peers_zid()) else "refused", flush=True)
for key in sys.argv[4:]:
    session.put(key, b'{"schema": "emir-console-bus/1", "sender": "' + user.encode() + b'"}')
time.sleep(0.5)
session.close()
"""


def test_puts_from_other_processes_pass_the_acl_only_where_it_allows(tmp_path: Path) -> None:
    """Real processes on loopback, each logging in as its user: a wrong password joins
    nothing; the observer's telemetry put is refused and its e-stop arrives; an
    unnamed user's e-stop is refused."""
    endpoint, publisher, estops, heard = _acl_driver(tmp_path)

    def put_as(user: str, password: str, *keys: str) -> str:
        done = subprocess.run(
            [sys.executable, "-c", _PUTTER, endpoint, user, password, *keys],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()

    try:
        assert put_as("observer", "guess", "emir/lab/estop") == "refused"
        assert put_as("student", "student-secret", "emir/lab/estop") == "joined"
        assert put_as("observer", "watch-secret", "emir/lab/robots/red/telemetry") == "joined"
        assert not wait_for(lambda: bool(heard) or bool(estops), 1.0), (heard, estops)
        assert put_as("observer", "watch-secret", "emir/lab/estop") == "joined"
        assert wait_for(lambda: heard == ["emir/lab/estop"], 5.0), heard
    finally:
        publisher.close()


def test_the_acl_denies_a_logged_in_user_it_does_not_name(tmp_path: Path) -> None:
    """A user with a valid password whom no policy names (not a listed watcher) can
    neither publish nor stop the fleet, and is told nothing: deny by default."""
    endpoint, publisher, estops, heard = _acl_driver(tmp_path)
    student = _logged_in_watcher(endpoint, "student", "student-secret", "student-pc")
    observer = _logged_in_watcher(endpoint, "observer", "watch-secret", "observer-pc")
    try:
        assert student.wait_connected(5.0) is None  # it logs in…
        assert wait_for(lambda: observer.state().driver is not None, 5.0)
        student._session.put("emir/lab/robots/red/telemetry", b"{}")
        student._session.put("emir/lab/formation", b"{}")
        student.estop()
        # …but its puts never reach the driver, and it never sees the driver either,
        # while the listed observer beside it does.
        assert not wait_for(lambda: bool(heard) or bool(estops), 1.5), (heard, estops)
        assert student.state().driver is None
        observer.estop()
        assert wait_for(lambda: estops == ["observer-pc"], 5.0)
    finally:
        student.close()
        observer.close()
        publisher.close()


# ---------------------------------------------------------------- the console and run


def test_a_fleet_estop_stops_the_console_s_robots() -> None:
    from emir_console.session import Session, SessionOptions

    endpoint = free_endpoint()
    session = Session(
        SessionOptions(
            sim_robots=("red", "blue"), gamepad=False, bus=BusOptions(listen=(endpoint,))
        )
    ).start()
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="projector").start()
    try:
        assert watcher.wait_connected(5.0) is None
        loop = session.loop
        assert loop is not None
        assert wait_for(lambda: loop.snapshot is not None and loop.snapshot.armed, 5.0)
        session.keyboard.step(dy=3)  # the operator drives at 30 %
        world = session.server.world

        def firmware_modes() -> list[int]:
            with session.server.lock:
                return [int(world.firmware(n).mode) for n in session.robot_names]

        assert wait_for(lambda: firmware_modes()[0] != 0, 5.0)  # the leader really moves
        watcher.estop()
        # The bound: the simulated robots stop within 0.5 s of the put.
        assert wait_for(lambda: firmware_modes() == [0, 0], 0.5)
        assert wait_for(
            lambda: any("fleet e-stop from projector" in e.message for e in loop.snapshot.events),
            3.0,
        )
        assert loop.snapshot.leader_command == (0, 0)
        assert session.keyboard.setpoint == (0, 0)
    finally:
        watcher.close()
        session.shutdown()


def test_a_fleet_estop_ends_a_headless_run_with_every_robot_stopped(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    script = tmp_path / "long.csv"
    script.write_text("t,x,y\n0,0,40\n120,0,40\n", encoding="utf-8")
    log = tmp_path / "run.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "run", "--headless", "--script", str(script),
         "--bus", endpoint, "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="lab-laptop").start()
    telemetry: dict[str, list[dict]] = {}
    try:
        watcher._session.declare_subscriber(
            "emir/lab/robots/*/telemetry",
            lambda s: telemetry.setdefault(str(s.key_expr), []).append(
                json.loads(bytes(s.payload))
            ),
        )

        # The first step (t = 0) has no terms yet: wait for one of the follower's.
        def follower_terms() -> bool:
            snap = watcher.state().snapshot
            return snap is not None and snap.robots[1].terms is not None

        assert wait_for(follower_terms, 20.0), proc.stderr
        assert wait_for(lambda: len(telemetry) == 2, 5.0)
        # Another process's packets, under the documented keys, with the documented fields.
        assert set(telemetry) == {"emir/lab/robots/red/telemetry", "emir/lab/robots/blue/telemetry"}
        record = telemetry["emir/lab/robots/blue/telemetry"][-1]
        assert record["robot"] == "blue" and len(record["distances_cm"]) == 6
        assert record["battery_v"] > 10 and record["raw"].startswith("*")
        snap = watcher.state().snapshot
        assert [r.name for r in snap.robots] == ["red", "blue"]
        assert snap.formation is FormationMode.BEHIND and snap.controller == "default"
        assert snap.robots[1].terms is not None  # the follower's terms and state
        driver = watcher.state().driver
        assert driver is not None and driver.drives  # its liveliness token
        watcher.estop()
        out, err = proc.communicate(timeout=20)
        # The run is over: its token went with its session.
        assert wait_for(lambda: watcher.state().driver is None, 5.0)
    finally:
        watcher.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["ended"] == "fleet e-stop from lab-laptop"
    assert summary["duration_s"] < 60
    records = list(read_log(log))
    assert any(
        r["type"] == "event" and "fleet e-stop from lab-laptop" in r["message"] for r in records
    )
    last_step = [r for r in records if r["type"] == "step"][-1]
    assert last_step["commands"] == {"red": None, "blue": None}  # None: stop was sent
    assert records[-1] == {"type": "end", "t": records[-1]["t"], "reason": summary["ended"]}


def test_a_watchers_estop_stops_robots_served_by_another_process_within_half_a_second(
    tmp_path: Path,
) -> None:
    """Three processes, as in a lab: the robots (``emir-console sim``), the driving
    console (``run --port``, real time, real links) and a watcher (here). From the
    watcher's put to both robots *reporting* themselves stopped, on the bus, in their
    own status packets: within 0.5 s."""
    import time

    sim = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "sim", "--robots", "red,blue", "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    endpoint = free_endpoint()
    script = tmp_path / "long.csv"
    script.write_text("t,x,y\n0,0,40\n120,0,40\n", encoding="utf-8")
    driver = None
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="lab-laptop").start()
    try:
        assert sim.stdout is not None
        urls = dict(sim.stdout.readline().split() for _ in range(2))
        driver = subprocess.Popen(
            [sys.executable, "-m", "emir_console.cli", "run", "--headless", "--script",
             str(script), "--port", f"red={urls['red']}", "--port", f"blue={urls['blue']}",
             "--bus", endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        modes: dict[str, tuple[float, int]] = {}
        watcher._session.declare_subscriber(
            "emir/lab/robots/*/telemetry",
            lambda s: modes.__setitem__(
                (r := json.loads(bytes(s.payload)))["robot"], (time.monotonic(), r["mode"])
            ),
        )
        # Driving: both robots report themselves moving (work mode 1).
        assert wait_for(lambda: all(modes.get(n, (0, 0))[1] == 1 for n in ("red", "blue")), 30.0), (
            driver.stderr
        )
        put_at = time.monotonic()
        watcher.estop()

        def both_report_stopped() -> bool:
            return all(
                name in modes and modes[name][0] > put_at and modes[name][1] == 0
                for name in ("red", "blue")
            )

        assert wait_for(both_report_stopped, 0.5), modes
        out, err = driver.communicate(timeout=20)
        assert driver.returncode == 0, err
        assert json.loads(out)["ended"] == "fleet e-stop from lab-laptop"
    finally:
        watcher.close()
        for proc in (driver, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)


def test_a_taken_bus_address_is_an_error_that_says_what_to_do() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(BusError) as info:
            BusPublisher(BusOptions(listen=(endpoint,))).start()
    message = str(info.value)
    assert endpoint in message and "in use" in message and "--bus-connect" in message


def test_a_nan_in_a_snapshot_travels_as_null() -> None:
    from emir_console.bus_payloads import telemetry_payload

    _loop, _links, run = simulated_loop()
    snap = run(1.0)
    telemetry = snap.robots[0].telemetry
    import dataclasses

    odd = dataclasses.replace(telemetry, azimuth_deg=float("nan"))
    record = json.loads(telemetry_payload("red", 1.0, odd))
    assert record["azimuth_deg"] is None and record["battery_v"] == telemetry.battery_v


def _certificates(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a certificate for localhost, made with openssl."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: no certificates to test TLS with")

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
            "ca.pem", "-days", "1", "-subj", "/CN=emir-test-ca")  # fmt: skip
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out",
            "server.csr", "-subj", "/CN=localhost")  # fmt: skip
    (tmp_path / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n", "utf-8")
    openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", "server.pem", "-days", "1",
            "-extfile", "san.cnf")  # fmt: skip
    return tmp_path / "ca.pem", tmp_path / "server.key", tmp_path / "server.pem"


def test_tls_connects_with_the_lab_s_ca_and_refuses_without_it(tmp_path: Path) -> None:
    ca, key, certificate = _certificates(tmp_path)
    driver_config = tmp_path / "driver.json5"
    driver_config.write_text(
        json.dumps({"transport": {"link": {"tls": {
            "listen_private_key": str(key), "listen_certificate": str(certificate)}}}}),
        "utf-8",
    )  # fmt: skip
    watcher_config = tmp_path / "watcher.json5"
    watcher_config.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(ca)}}}}), "utf-8"
    )
    port = free_endpoint().rsplit(":", 1)[1]
    endpoint = f"tls/localhost:{port}"
    publisher = BusPublisher(
        BusOptions(listen=(endpoint,), zenoh_config=driver_config), console="tls-driver"
    ).start()
    try:
        trusted = BusWatcher(BusOptions(connect=(endpoint,), zenoh_config=watcher_config)).start()
        try:
            assert trusted.wait_connected(5.0) is None
            assert wait_for(lambda: trusted.state().driver is not None, 5.0)
        finally:
            trusted.close()
        stranger = BusWatcher(BusOptions(connect=(endpoint,))).start()  # no CA: no trust
        try:
            message = stranger.wait_connected(2.0)
        finally:
            stranger.close()
        assert message is not None and "TLS" in message
    finally:
        publisher.close()


def test_a_watcher_recovers_when_the_driver_restarts() -> None:
    endpoint = free_endpoint()
    watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="watcher-4").start()
    try:
        first = BusPublisher(BusOptions(listen=(endpoint,)), console="driver-4a").start()
        assert wait_for(lambda: watcher.state().driver is not None, 15.0)
        first.close()
        assert wait_for(lambda: not watcher.connected, 5.0)
        second = BusPublisher(BusOptions(listen=(endpoint,)), console="driver-4b").start()
        try:
            assert wait_for(
                lambda: (d := watcher.state().driver) is not None and d.console_id == "driver-4b",
                20.0,
            )
        finally:
            second.close()
    finally:
        watcher.close()


def test_the_acl_can_keep_watchers_from_the_estop(tmp_path: Path) -> None:
    endpoint, publisher, estops, _ = _acl_driver(tmp_path, watchers_may_estop=False)
    watcher = _logged_in_watcher(endpoint, "observer", "watch-secret", "observer-pc")
    try:
        assert watcher.wait_connected(5.0) is None
        assert wait_for(lambda: watcher.state().driver is not None, 5.0)  # it still watches
        watcher.estop()
        assert not wait_for(lambda: bool(estops), 1.0)  # refused at the driver
    finally:
        watcher.close()
        publisher.close()


def test_a_hung_bus_never_holds_the_console_s_way_out() -> None:
    from emir_console.session import Session, SessionOptions

    session = Session(
        SessionOptions(
            sim_robots=("red", "blue"), gamepad=False, bus=BusOptions(listen=(free_endpoint(),))
        )
    ).start()
    release = threading.Event()
    try:
        assert session.bus is not None
        session.bus._put = lambda key, payload: release.wait(60)  # the network hangs
        loop = session.loop
        assert wait_for(lambda: loop.snapshot is not None and loop.snapshot.armed, 5.0)
        session.keyboard.step(dy=3)
        world = session.server.world
        assert wait_for(lambda: int(world.firmware("red").mode) != 0, 5.0)
        leaving = threading.Thread(target=session.shutdown, daemon=True)
        leaving.start()
        leaving.join(15.0)
        assert not leaving.is_alive(), "shutdown waited on the bus"
        assert session.loop is not None and not session.loop.running
    finally:
        release.set()
        session.shutdown()


# ---------------------------------------------------------------- options


def _bus_options(argv: list[str], table: dict | None = None):
    from emir_console.cli import build_parser, bus_options

    args = build_parser().parse_args(argv)
    return bus_options(args, table or {}, driver=argv[0] != "watch")


def test_bus_options_from_the_command_line_over_the_config() -> None:
    lab = {"enabled": True, "listen": ["tcp/10.0.0.5:7447"], "fleet": "lab2"}
    # Off unless asked, on the command line or in the config.
    assert _bus_options(["run", "--headless", "--script", "x.csv"]) is None
    on = _bus_options(["run", "--headless", "--script", "x.csv"], lab)
    assert on.listen == ("tcp/10.0.0.5:7447",) and on.fleet == "lab2"
    # A bare --bus turns it on at the config's endpoint (it used to replace it with
    # the default); an endpoint on the command line wins; --fleet wins.
    bare = _bus_options(["run", "--headless", "--script", "x.csv", "--bus"], lab)
    assert bare.listen == ("tcp/10.0.0.5:7447",)
    assert _bus_options(["run", "--headless", "--script", "x.csv", "--bus"]).listen == (
        "tcp/127.0.0.1:7447",
    )
    given = _bus_options(
        ["run", "--headless", "--script", "x.csv", "--bus", "tcp/127.0.0.1:7500", "--fleet", "b"],
        lab,
    )
    assert given.listen == ("tcp/127.0.0.1:7500",) and given.fleet == "b"
    # Joining a router does not listen unless asked (a router on this machine holds 7447).
    joined = _bus_options(
        ["run", "--headless", "--script", "x.csv", "--bus-connect", "tcp/10.0.0.1:7447"]
    )
    assert joined.listen == () and joined.connect == ("tcp/10.0.0.1:7447",)
    # …and a bare --bus is asking.
    both = _bus_options(
        ["run", "--headless", "--script", "x.csv", "--bus"], {"connect": ["tcp/r:1"]}
    )
    assert both.listen == ("tcp/127.0.0.1:7447",) and both.connect == ("tcp/r:1",)


def test_a_watcher_connects_to_the_driver_or_only_where_it_is_told_to_join() -> None:
    assert _bus_options(["watch"]).connect == ("tcp/127.0.0.1:7447",)
    assert _bus_options(["watch"], {"listen": ["tcp/10.0.0.5:7447"]}).connect == (
        "tcp/10.0.0.5:7447",
    )
    assert _bus_options(["watch", "--bus", "tcp/10.0.0.9:7447"]).connect == ("tcp/10.0.0.9:7447",)
    # Through a router alone: not also the local default, where nothing may listen.
    router = _bus_options(["watch", "--bus-connect", "tcp/10.0.0.1:7447"])
    assert router.connect == ("tcp/10.0.0.1:7447",) and router.listen == ()
    both = _bus_options(["watch", "--bus", "tcp/a:1", "--bus-connect", "tcp/b:2"])
    assert both.connect == ("tcp/a:1", "tcp/b:2")

"""End to end: the hard courses on varied plants, from misaligned starts.

Each case is one draw of ``benchmarks/robustness.py`` (varied plants the
controllers are not told about, a start offset within ±5 cm and ±15°), run
through the real loop, guard, governor and simulator on the virtual clock.
The sweep of hundreds of draws is the benchmark's job; these pin a few hard
ones, including the draw where a searching follower once swept its tail into
the leader (sharp turns beside, 14.7° start), and one whose flank rangers read a
false tilt (S-curve beside).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from emir_console.formation import ControlState, DefaultConfig, FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import LeaderMapping, load_script
from emir_console.sim.variation import vary_params

COURSES = Path(__file__).resolve().parent.parent / "benchmarks" / "courses"

# (course, formation, seed, vary seed, start gap cm, lateral cm, heading °, turn limit %)
DRAWS = [
    ("circle", "behind", 291412, 255633, -3.9, -4.7, -10.2, 10),
    ("circle", "beside", 539852, 733315, -2.4, 0.8, 11.3, 10),
    ("key_steps", "behind", 240153, 264181, 1.7, -3.1, 8.7, 10),
    ("key_steps", "beside", 524985, 778984, 2.9, 1.5, -10.9, 10),
    ("sharp_turns_30", "behind", 515838, 3443, 0.1, -3.3, -14.3, 30),
    ("sharp_turns_30", "beside", 842388, 516519, 0.9, -0.7, 14.7, 30),
    ("reverse", "behind", 657102, 998282, 0.0, -1.9, 9.6, 10),
    ("reverse", "beside", 510789, 151630, 2.7, 1.7, -13.3, 10),
    # Flank rays whose gains differ read a false tilt: with the side-gap integral held
    # inside the heading bound this follower sat 6 cm too close for the whole S-curve.
    ("s_curve", "beside", 20458, 520609, -3.7, 3.5, -2.9, 10),
    # Uncalibrated rangers whose pair reads a false tilt, on a follower whose tyres
    # differ: with a tight prior on the pair's bias it backed up on a heading 10° wrong
    # and erred 4.1 cm RMS (robustness seed 0, draw 118).
    ("reverse", "behind", 94485, 141985, 0.4, 4.8, 5.1, 10),
]


def asked_path_m(rows, full_speed_mps: float) -> float:
    """What the script asks of the leader: Σ |Y| % · duration at its plant's top speed."""
    return sum(abs(a.y) / 100 * (b.t_s - a.t_s) for a, b in itertools.pairwise(rows)) * (
        full_speed_mps
    )


def run_draw(
    draw, calibration=None, controller: str = "default", config=None, radio_latency_s=0.0
) -> dict:
    """One draw of DRAWS through the real loop on the virtual clock (``calibration``:
    the robots' ranger corrections, as ``run --calibrate`` measures them;
    ``radio_latency_s``: the radio's delay each way, unknown to the console)."""
    course, formation, seed, vary, gap, lateral, heading, turn = draw
    return run_simulated(
        RunOptions(
            script=load_script(str(COURSES / f"{course}.csv")),
            formation=FormationMode(formation),
            controller=controller,
            seed=seed,
            mapping=LeaderMapping(turn_limit_pct=turn),
            world={
                "vary_seed": vary,
                "start_gap_error_cm": gap,
                "start_lateral_error_cm": lateral,
                "start_heading_error_deg": heading,
                "radio_latency_s": radio_latency_s,
            },
            calibration=calibration or {},
            controller_configs={} if config is None else {controller: config},
        )
    )


@pytest.mark.parametrize(
    ("course", "formation", "seed", "vary", "gap", "lateral", "heading", "turn"),
    DRAWS,
    ids=[f"{d[0]}-{d[1]}" for d in DRAWS],
)
def test_hard_course_on_a_varied_plant_holds_the_formation(
    course, formation, seed, vary, gap, lateral, heading, turn
) -> None:
    rows = load_script(str(COURSES / f"{course}.csv"))
    summary = run_draw((course, formation, seed, vary, gap, lateral, heading, turn))
    truth = summary["followers"]["blue"]["truth"]
    assert summary["collisions"] == 0
    assert truth["loss_events"] == 0
    assert truth["gap_error_cm"]["rms"] < 3.0
    # shaping is allowed, standing still is not
    leader = vary_params(vary, ("red", "blue"))["red"]
    assert summary["leader_path_m"] >= 0.8 * asked_path_m(rows, leader.full_speed_mps)


@pytest.mark.parametrize("draw", [DRAWS[4], DRAWS[5], DRAWS[3]], ids=lambda d: f"{d[0]}-{d[1]}")
def test_over_a_slow_radio_the_formation_stays_safe(draw) -> None:
    """100 ms each way, which the console is not told of: every command acts, and every
    status is read, later than the loop thinks. The formation may hold less well
    (benchmarks/latency.py measures how much); it may not collide or lose the leader."""
    summary = run_draw(draw, radio_latency_s=0.1)
    truth = summary["followers"]["blue"]["truth"]
    assert summary["radio_latency_ms"] == 100.0
    assert summary["collisions"] == 0
    assert truth["loss_events"] == 0
    assert truth["gap_error_cm"]["rms"] < 3.0


@pytest.mark.parametrize("robots", [("red", "blue"), ("red", "blue", "yellow")])
def test_behind_to_beside_and_back_while_driving_finds_the_leader_again(robots) -> None:
    """On simulated robots through the real loop: driving behind at Y +40, the operator
    presses beside, then behind: a pair with the move to the new place off, a chain of
    three as shipped (a chain does not move). Beside, each follower (behind its
    predecessor) holds still, the leader is held, and a warning says where to place
    it; back behind, each locks on and drives again, and nothing touches."""
    import functools

    from emir_console.control import ControlLoop, LoopConfig, SetFormation
    from emir_console.joystick import ScriptedJoystick, ScriptRow
    from emir_console.link import VirtualLink
    from emir_console.sim.world import World, WorldConfig

    world = World(WorldConfig(robots=robots, formation="behind", seed=4))
    clock = lambda: world.now_s  # noqa: E731 - the loop's clock is the world's
    links = [
        VirtualLink(n, functools.partial(world.write, n), functools.partial(world.read, n), clock)
        for n in robots
    ]
    script = [ScriptRow(0, 0, 0), ScriptRow(1, 0, 40), ScriptRow(20, 0, 40)]
    loop = ControlLoop(
        links,
        ScriptedJoystick(script),
        LoopConfig(formation=FormationMode.BEHIND, start_armed=True),
        clock=clock,
        controller_configs=(
            {"default": DefaultConfig(move_after_switch=False)} if len(robots) == 2 else {}
        ),
    )
    beside, switched_back, back, warnings = [], [], [], []
    for step in range(90):  # 18 s at 5 Hz
        if step == 25:
            loop.post(SetFormation(FormationMode.BESIDE))
        if step == 45:
            loop.post(SetFormation(FormationMode.BEHIND))
        snap = loop.step(world.now_s)
        warnings += [e.message for e in snap.events if e.level == "warning"]
        if step == 45:
            switched_back.append(snap)
        (beside if 25 <= step < 45 else back if step >= 60 else []).append(snap)
        for _ in range(20):
            world.step(0.01)
            for link in links:
                link.pump()
    loop.stop_all_robots()
    assert world.collisions == 0
    followers = range(1, len(robots))
    assert all(s.robots[k].command is None for s in beside[1:] for k in followers)  # held
    # the leader held from the switch's own step on, and again as it switches back
    assert all(s.leader_command == (0, 0) for s in beside + switched_back)
    for k in followers:
        told = f"{robots[k]} (on {robots[k - 1]}): switched formation: the leader is ahead"
        assert any(w.startswith(told) for w in warnings)
        assert all(s.robots[k].terms.state.value != "leader lost" for s in back)
        truth = world.formation_error(robots[k], robots[k - 1], "behind")
        assert abs(truth.gap_cm - 17.0) < 2.0
    assert all(s.leader_command[0] > 30 for s in back)


def _switching(
    robots,
    switches: dict[int, FormationMode],
    steps: int,
    seed: int = 4,
    *,
    vary_seed: int | None = None,
    stick: tuple[int, int] = (0, 40),
    config: DefaultConfig | None = None,
    answers: bool = True,
    start: FormationMode = FormationMode.BEHIND,
):
    """Simulated robots placed behind and driven at ``stick`` (X, Y; default Y +40)
    through the real loop, its formation ``start`` at launch, on nominal plants or
    ``vary_seed``'s; at each step of ``switches`` the operator selects that formation
    or posts that intent (and, with ``answers``, brings the stick to neutral when the
    loop waits for it). Returns the world, the snapshots and each warning once."""
    import functools

    from emir_console.control import ControlLoop, LoopConfig, SetFormation
    from emir_console.joystick import AnsweringScript, ScriptedJoystick, ScriptRow
    from emir_console.link import VirtualLink
    from emir_console.sim.world import World, WorldConfig

    world = World(WorldConfig(robots=robots, formation="behind", seed=seed, vary_seed=vary_seed))
    clock = lambda: world.now_s  # noqa: E731 - the loop's clock is the world's
    links = [
        VirtualLink(n, functools.partial(world.write, n), functools.partial(world.read, n), clock)
        for n in robots
    ]
    script = [ScriptRow(0, 0, 0), ScriptRow(1, *stick), ScriptRow(steps / 5, *stick)]
    # The operator answers when the leader waits for one (after a switch's move).
    stick_at = AnsweringScript(ScriptedJoystick(script), lambda: not snaps or snaps[-1].armed)
    if not answers:
        stick_at = ScriptedJoystick(script)
    loop = ControlLoop(
        links,
        stick_at,
        LoopConfig(formation=start, start_armed=True),
        clock=clock,
        controller_configs=None if config is None else {"default": config},
    )
    snaps, seen = [], {}
    for step in range(steps):
        if step in switches:
            asked = switches[step]
            loop.post(SetFormation(asked) if isinstance(asked, FormationMode) else asked)
        snap = loop.step(world.now_s)
        snaps.append(snap)
        seen.update({e.seq: e.message for e in snap.events if e.level == "warning"})
        for _ in range(20):
            world.step(0.01)
            for link in links:
                link.pump()
    loop.stop_all_robots()
    return world, snaps, list(seen.values())  # each warning once (a snapshot shows the last few)


def _moving(snap, k: int) -> bool:
    terms = snap.robots[k].terms
    return terms is not None and terms.state is ControlState.MOVING


def test_the_guided_move_to_beside_locks_on_where_dead_reckoning_alone_is_refused() -> None:
    """A varied plant (``switch.py`` draw 20: Y +30, X −10, the follower's tyres
    curving it unseen): switched from behind to beside, the move runs on its guide,
    which carries both robots' curvatures as the behind filter learned them (and takes
    the rear plate on the way out), and the follower locks on the flank, both rays on
    it by the simulator's truth, no warning. On dead reckoning alone (no guide, no
    heading prior) it ends with its nose 10–14 cm from the flank, the pair refuses
    that, and the operator is told to place it. (This draw turns on the curvatures:
    with the plate's corrections switched off it still locks on; switch.py measures
    the corrections, 78 and 78 of 80 without the curvatures.)"""
    robots = ("red", "blue")
    args = (robots, {40: FormationMode.BESIDE}, 200, 830626)

    def lock(config: DefaultConfig | None):
        world, snaps, warnings = _switching(*args, vary_seed=222952, stick=(-10, 30), config=config)
        for snap in snaps[41:]:
            terms = snap.robots[1].terms
            if terms is not None and terms.gap_cm is not None:
                return terms, world, warnings
        return None, world, warnings

    terms, world, warnings = lock(None)
    assert terms is not None and terms.state in (ControlState.TRACKING, ControlState.CORRECTING)
    assert world.formation_error("blue", "red", "beside").pair_on_plate
    assert world.collisions == 0 and not any(w.startswith("blue ") for w in warnings)
    blind = DefaultConfig(move_guided=False, move_heading_prior_min_deg=None)
    terms, world, warnings = lock(blind)
    assert terms is None and world.collisions == 0
    assert any("not the leader" in w and "place this follower on its left" in w for w in warnings)


def test_a_switch_drives_the_follower_to_the_new_place_and_back() -> None:
    """Driving behind at Y +40, the operator presses beside: the follower drives itself
    to the leader's left (out sideways, then forward along the flank), the leader held
    all the while, and locks on there; the leader drives again. Then behind: it backs
    along the flank, crosses behind the leader, turns to its heading and locks on.
    Nothing touches, and nothing needs the operator (no warning)."""
    robots = ("red", "blue")
    world, snaps, warnings = _switching(
        robots, {25: FormationMode.BESIDE, 200: FormationMode.BEHIND}, 380
    )
    assert world.collisions == 0
    assert not any(w.startswith("blue ") for w in warnings)
    for start, formation in ((25, "beside"), (200, "behind")):
        run = snaps[start : start + 175]
        moving = [s for s in run if _moving(s, 1)]
        assert len(moving) > 25  # it drove (5 s and more), not merely turned
        assert all(s.leader_command == (0, 0) for s in moving)
        assert any(s.robots[1].command and s.robots[1].command[0] > 0 for s in moving)
        locked = [k for k, s in enumerate(run) if s.robots[1].terms.state.value == "tracking"]
        assert locked, f"never locked on {formation}"
        after = run[locked[0] :]
        assert max(s.leader_command[0] for s in after) >= 35  # the leader released
        assert not any(_moving(s, 1) for s in after)
        assert run[-1].robots[1].terms.state.value != "leader lost"
    truth = world.formation_error("blue", "red", "behind")
    assert abs(truth.gap_cm - 17.0) < 3.0 and abs(truth.lateral_cm) < 5.0


@pytest.mark.parametrize("when", ["at launch", "after a stop"])
def test_a_fresh_start_in_the_other_place_moves_there_as_a_switch_would(when: str) -> None:
    """The robots stand behind (placed so at launch; stopped so, with Space, while
    driving behind) and the operator starts beside: the follower's flank pair reads
    nothing, its front pair the plate. It says where it stands, locks on there still
    and the leader held, and then drives to the leader's left as after a switch. Before,
    it turned on the spot searching its flank, "leader lost", with the leader held."""
    from emir_console.intents import StopAll

    robots = ("red", "blue")
    if when == "at launch":
        args = dict(switches={}, start=FormationMode.BESIDE)
    else:
        args = dict(switches={40: StopAll("space"), 45: FormationMode.BESIDE})
    world, snaps, warnings = _switching(robots, steps=260, **args)
    fresh = 0 if when == "at launch" else 45
    assert world.collisions == 0
    assert not any(w.startswith("blue ") for w in warnings)
    run = snaps[fresh + 1 :]
    first = run[0].robots[1].terms
    assert first.reason.startswith("placed behind its leader, not beside: locking on there")
    placed = [s for s in run if s.robots[1].terms.reason.startswith("placed behind")]
    assert 2 <= len(placed) <= 4 and all(_moving(s, 1) for s in placed)  # locking on, still
    assert all(s.robots[1].command is None and s.leader_command == (0, 0) for s in placed)
    assert not any("searching" in s.robots[1].terms.reason for s in run)
    moving = [s for s in run if _moving(s, 1)]
    assert len(moving) > 25 and all(s.leader_command == (0, 0) for s in moving)
    assert any(s.robots[1].command and s.robots[1].command[0] > 0 for s in moving)
    locked = [k for k, s in enumerate(run) if s.robots[1].terms.state.value == "tracking"]
    assert locked and max(s.leader_command[0] for s in run[locked[0] :]) >= 35
    assert not any(s.robots[1].terms.state is ControlState.LEADER_LOST for s in run[-50:])
    assert abs(world.formation_error("blue", "red", "beside").gap_cm - 17.0) < 3.0


def test_a_chain_started_in_the_other_place_holds_and_says_where_to_place_it() -> None:
    """Three robots placed behind, beside selected at launch: a chain does not move,
    and no follower turns on the spot to find its flank (one did, on an estimate three
    readings old, and its flank pair locked on its leader's rear plate: "tracking").
    Each holds still, the leader held, and says where to place it."""
    robots = ("red", "blue", "yellow")
    world, snaps, warnings = _switching(robots, {}, 60, start=FormationMode.BESIDE)
    assert world.collisions == 0
    assert all(s.leader_command == (0, 0) for s in snaps)
    for k, (name, ahead) in enumerate((("blue", "red"), ("yellow", "blue")), start=1):
        assert all(s.robots[k].command is None for s in snaps)
        told = (
            f"{name} (on {ahead}): placed behind its leader, not beside, and a chain does"
            " not move: place this follower on its left, then select beside again (or"
            " select behind) (the leader is held)"
        )
        assert warnings.count(told) == 1


def test_after_a_switchs_move_the_leader_waits_for_the_operator() -> None:
    """The move holds the leader for seconds (here 10 s at Y +40); then a leader that
    drove off on the stick's old request moved with no fresh command from an operator
    who may have looked away. It waits, and says so, until the stick has been back at
    neutral (the keys' set-point is zeroed); it then drives (the test above)."""
    world, snaps, warnings = _switching(
        ("red", "blue"), {25: FormationMode.BESIDE}, 200, answers=False
    )
    moved = [k for k, s in enumerate(snaps) if _moving(s, 1)]
    assert moved and len(moved) > 25 and moved[-1] < 190
    after = snaps[moved[-1] + 1 :]
    assert all(s.leader_command == (0, 0) and not s.armed for s in after)
    assert after[-1].joystick is not None and after[-1].joystick.y == 40  # still asked
    assert any("the leader waits for you" in w for w in warnings)
    assert world.collisions == 0


def run_chain(course: str, formation: str, seed: int, robots: int = 10, config=None) -> dict:
    """A chain of ``robots`` (robot k follows robot k − 1) on a standard course, nominal
    plants, through the real loop on the virtual clock."""
    return run_simulated(
        RunOptions(
            script=load_script(COURSES / f"{course}.csv"),
            robots=tuple(f"r{k}" for k in range(robots)),
            formation=FormationMode(formation),
            seed=seed,
            controller_configs={} if config is None else {"default": config},
        )
    )


def previous_side_gap_loop(config):
    """``config`` on the beside side-gap loop before 2026-12-24 (gain 0.6, bound 10°,
    the heading worked out down to 5 cm/s, no placement prior): the loop the beside
    noise settings were measured on. On today's loop some of their draws no longer
    need them, and a counterfactual there would show nothing."""
    from dataclasses import replace

    return replace(
        config,
        side_gap_gain_per_s=0.6,
        heading_max_deg=10.0,
        side_gap_speed_floor_cm_s=5.0,
        beside_start_aligned_sigma_deg=None,
    )


def on_previous_loop_with(config, noise: str, **fields):
    """``previous_side_gap_loop(config)`` with ``fields`` of its ``noise`` (the name of
    one of its FilterNoise settings) changed: an earlier setting's counterfactual."""
    from dataclasses import replace

    changed = replace(getattr(config, noise), **fields)
    return replace(previous_side_gap_loop(config), **{noise: changed})


@pytest.mark.parametrize(
    ("course", "formation"),
    [("reverse", "behind"), ("s_curve", "beside")],
)
def test_a_chain_of_six_holds_formation(course: str, formation: str) -> None:
    """Robot k follows robot k − 1. A follower of a follower takes the direction of
    travel from the chain's head: read from its predecessor's swinging command, the
    chain's worst follower erred 8.3 cm (reverse behind) and 35 cm with six loss events
    (S-curve beside) on these very runs."""
    summary = run_chain(course, formation, seed=0, robots=6)
    assert summary["collisions"] == 0
    for name, follower in summary["followers"].items():
        truth = follower["truth"]
        assert truth["gap_error_cm"]["rms"] <= 3.0, name
        assert truth["loss_events"] == 0, name


def test_a_chain_of_ten_behind_holds_its_s_curve() -> None:
    """Each follower leads the next: its turn is shaped for its successor. Unshaped, a
    follower spun at 30 % to find its predecessor, the one behind lost its swinging
    plate, and on this run the worst follower erred 5.0 cm with two loss events."""
    summary = run_chain("s_curve", "behind", seed=4)
    assert summary["collisions"] == 0
    assert summary["governor_steps"].get("link", 0) > 0
    for name, follower in summary["followers"].items():
        truth = follower["truth"]
        assert truth["gap_error_cm"]["rms"] <= 3.0, name
        assert truth["loss_events"] == 0, name


@pytest.mark.parametrize(
    ("course", "seed", "vary", "limit_cm"),
    [("stop_and_go", 6, 1006, 6.0), ("reverse", 6, 1006, 3.0), ("stop_and_go", 5, 1005, 3.0)],
)
def test_beside_on_uncalibrated_rangers_that_read_a_false_tilt(
    course: str, seed: int, vary: int, limit_cm: float
) -> None:
    """Beside, with rangers uncalibrated: the follower's side pair reads 4.4 cm apart at
    17 cm on plant 1006 (2.8 on 1005), a false tilt of 16°. Squaring up to it, the
    follower answered its own turn with the speed feed-forward in full, and drove off
    its place: RMS gap 30.97 cm (stop and go), 4.51 cm (reverse) and 3.45 cm (1005).
    The first still errs 4.3 cm (the tilt is the plant's; ``calibrate`` removes it)."""
    summary = run_simulated(
        RunOptions(
            script=load_script(COURSES / f"{course}.csv"),
            robots=("r0", "r1"),
            formation=FormationMode.BESIDE,
            seed=seed,
            world={"vary_seed": vary},
        )
    )
    truth = summary["followers"]["r1"]["truth"]
    assert summary["collisions"] == 0
    assert truth["loss_events"] == 0
    assert truth["gap_error_cm"]["rms"] <= limit_cm


@pytest.mark.parametrize(("course", "seed"), [("stop_and_go", 3), ("reverse", 4)])
def test_a_chain_of_ten_beside_holds_its_stops_and_reverses(course: str, seed: int) -> None:
    """A follower of a follower beside feeds forward part of the head's speed. On its
    predecessor's command alone the speed swings grew down the chain: on these runs the
    worst follower erred 3.92 cm with 2 loss events (stop and go) and 3.54 cm with 1
    (reverse)."""
    summary = run_chain(course, "beside", seed)
    assert summary["collisions"] == 0
    for name, follower in summary["followers"].items():
        truth = follower["truth"]
        assert truth["gap_error_cm"]["rms"] <= 3.0, name
        assert truth["loss_events"] == 0, name


def test_a_chain_of_ten_beside_backs_up_with_every_follower_reading_its_drift() -> None:
    """Beside, every follower's odometry has the low position noise of the first
    (``DefaultConfig.chain_beside_noise``, as ``beside_noise``). With the first
    follower's alone lowered, this chain (reverse, seed 2) had its ninth follower 2.88
    cm off and its head at 82 % of the pair's path; with every follower's, no follower
    is over 0.9 cm. That was on the side-gap loop of the time; today's (stiffer, with
    a floor under the speed it works the heading out for) holds this chain within
    1.1 cm either way, so the counterfactual runs on the old loop."""

    from emir_console.formation import DefaultConfig

    config = DefaultConfig()
    assert config.chain_beside_noise.odometry_position_sigma_cm_per_sqrt_s == 1.0
    old_loop = previous_side_gap_loop(config)
    first_only = on_previous_loop_with(
        config, "chain_beside_noise", odometry_position_sigma_cm_per_sqrt_s=3.0
    )
    runs = [run_chain("reverse", "beside", seed=2, config=c) for c in (None, old_loop, first_only)]
    for run in runs:
        assert run["collisions"] == 0
    worst = [
        max(f["truth"]["gap_error_cm"]["rms"] for f in run["followers"].values()) for run in runs
    ]
    assert worst[0] < 1.5
    assert worst[1] < 1.5 < 2.5 < worst[2]


def test_backing_up_on_unequal_tyres_steers_by_the_learned_drift() -> None:
    """The follower's tyres differ (its encoders miss a curve of a few °/m). Backing up,
    the lateral law's P term alone answered that drift with a steady offset, and the
    unstable zero dynamics of reversing grew it: on this draw (rangers calibrated first,
    as an operator would) the follower erred 3.0 cm RMS. Steering by the filter's
    learned curvature of each robot, it holds 0.8 cm."""
    from emir_console.calibrate import simulated_calibration

    draw = DRAWS[6]
    course, formation, seed, vary = draw[:4]
    assert (course, formation) == ("reverse", "behind")
    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BEHIND, seed=seed, vary_seed=vary
    )
    summary = run_draw(draw, calibration)
    truth = summary["followers"]["blue"]["truth"]
    assert summary["collisions"] == 0
    assert truth["loss_events"] == 0
    assert truth["gap_error_cm"]["rms"] < 1.5


@pytest.mark.parametrize(
    ("draw", "calibrated"),
    [
        (("reverse", "behind", 957002, 438155, 3.3, -3.8, -13.4, 10), False),
        (("reverse", "behind", 305162, 762626, -4.7, 2.7, -6.9, 10), True),
    ],
    ids=["draw-604", "draw-514-calibrated"],
)
def test_backing_up_the_leader_re_centres_its_follower(draw, calibrated: bool) -> None:
    """Backing up straight, a heading error the pair's bias absorbed drifted these
    followers sideways, unseen, until a ray left the plate, and their own steering could
    not bring them back without losing it: 4.5 cm RMS with the leader held to 77 % of its
    path (robustness sweep draw 604), and 6.4 cm with the rangers calibrated first (draw
    514). The leader's turn swings the follower back under the plate at once."""
    from emir_console.calibrate import simulated_calibration

    course, _, seed, vary = draw[:4]
    calibration = (
        simulated_calibration(("red", "blue"), FormationMode.BEHIND, seed=seed, vary_seed=vary)
        if calibrated
        else None
    )
    summary = run_draw(draw, calibration)
    truth = summary["followers"]["blue"]["truth"]
    assert summary["collisions"] == 0
    assert truth["loss_events"] == 0
    assert summary["governor_steps"].get("recentre", 0) > 0
    assert truth["gap_error_cm"]["rms"] < 3.0
    rows = load_script(str(COURSES / f"{course}.csv"))
    leader = vary_params(vary, ("red", "blue"))["red"]
    assert summary["leader_path_m"] >= 0.8 * asked_path_m(rows, leader.full_speed_mps)


def test_on_a_sustained_turn_the_leaders_rear_ranger_keeps_the_follower_on_the_plate() -> None:
    """On the circle the pair sees the plate's range and tilt, not where along it the
    follower is: without the leader's rear ranger this follower rode 4 cm off the
    plate's centre, 25° turned, and held the centre 2.3 cm too far (robustness draw 444,
    calibrated: 2.54 cm RMS, or 2.70 holding the plate centre's gap). ff reads the
    centre's gap; fused, 1.97 cm (2.31 holding the centre's gap: its jumps with the
    lateral estimate at 25–30° of tilt, ``DefaultConfig.centre_gap``). With each
    robot's learned speed in the feed-forward (``DefaultConfig.speed_gains``) both runs
    err less and ff has less left to correct: 2.13 against 2.36 cm."""
    from dataclasses import replace

    from emir_console.calibrate import simulated_calibration
    from emir_console.formation import DefaultConfig

    draw = ("circle", "behind", 785345, 124815, 1.0, 0.8, 2.1, 10)
    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BEHIND, seed=draw[2], vary_seed=draw[3]
    )
    fused = run_draw(draw, calibration)
    pair_only = run_draw(draw, calibration, config=replace(DefaultConfig(), back_ranger=False))
    for summary in (fused, pair_only):
        assert summary["collisions"] == 0
        assert summary["followers"]["blue"]["truth"]["loss_events"] == 0
    gap = [s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in (fused, pair_only)]
    assert gap[0] < 0.95 * gap[1]


@pytest.mark.parametrize(
    "draw",
    [
        ("circle", "behind", 370346, 738596, -4.7, -0.7, 9.3, 10),  # robustness draw 84
        ("circle", "behind", 420528, 761189, -1.1, 3.6, 8.4, 10),  # robustness draw 156
    ],
    ids=["draw-84", "draw-156"],
)
def test_behind_the_follower_holds_the_plate_centres_gap(draw) -> None:
    """The formation's place is 17 cm behind the plate's centre along the follower's
    heading. The pair's mean range is the plate's range on the follower's own axis:
    on a sustained turn, with the plate tilted and the follower ridden off its centre
    (a plant whose tyres curve it unseen), the two differ by the offset × tan ψ.

    The gain is a sweep's, not any one run's: on the calibrated sweep's first 161
    behind draws the centre's gap was better in 99, median 1.006 → 0.983 cm (session
    19). On one nominal seed it is within the runs' noise either way (circle, seeds
    0–2: 0.16 / 0.35 / 0.82 cm against 0.20 / 0.39 / 0.33), so these two calibrated
    circle draws of that comparison stand for it: 1.74 → 1.48 and 0.92 → 0.69 cm."""
    from dataclasses import replace

    from emir_console.calibrate import simulated_calibration
    from emir_console.formation import DefaultConfig

    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BEHIND, seed=draw[2], vary_seed=draw[3]
    )
    assert DefaultConfig().centre_gap
    centre = run_draw(draw, calibration)
    pair_mean = run_draw(draw, calibration, config=replace(DefaultConfig(), centre_gap=False))
    for summary in (centre, pair_mean):
        assert summary["collisions"] == 0
    gap = [s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in (centre, pair_mean)]
    assert gap[0] < 0.9 * gap[1]


@pytest.mark.parametrize(
    "draw",
    [
        ("s_curve", "beside", 695476, 826160, 1.4, -2.4, -14.4, 10),  # robustness draw 547
        ("reverse", "beside", 326730, 111876, -3.5, -2.8, -6.2, 10),  # robustness draw 533
    ],
    ids=["draw-547", "draw-533"],
)
def test_beside_on_calibrated_rangers_the_robots_drift_is_learned_quickly(draw) -> None:
    """Side by side only the difference of the two robots' unseen drifts (unequal tyres)
    shows, as a tilt that grows with the distance driven. With the flank pair calibrated
    that tilt is read truly, and the curvature states' prior is as wide as the plants'
    tyres (20°/m, ``DefaultConfig.calibrated_beside_noise``); the side-gap integral,
    which stood in for the drift, keeps a small gain within a band of the place
    (``calibrated_side_gap_ki_per_s2``, ``calibrated_side_gap_integral_band_cm``).
    With the nominal prior (8°/m) and the full integral the follower held a wrong
    heading while the drift was being learned, and the integral overshot.

    The gain is the sweep's (calibrated, 324 beside draws: median RMS gap 1.110 → 0.993
    cm, better in 255, worst 2.67 → 2.25); these two draws are among the most improved:
    1.42 → 0.60 and 2.26 → 1.25 cm. That was on the side-gap loop of the time
    (``previous_side_gap_loop``), and the counterfactual runs there; today's loop must
    do no worse."""
    from dataclasses import replace

    from emir_console.calibrate import simulated_calibration
    from emir_console.formation import DefaultConfig

    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BESIDE, seed=draw[2], vary_seed=draw[3]
    )
    config = DefaultConfig()
    assert config.calibrated_beside_noise.unseen_curvature_prior_deg_per_m == 20.0
    old_loop = previous_side_gap_loop(config)
    nominal = replace(
        on_previous_loop_with(
            config, "calibrated_beside_noise", unseen_curvature_prior_deg_per_m=8.0
        ),
        calibrated_side_gap_ki_per_s2=config.side_gap_ki_per_s2,
        calibrated_side_gap_integral_band_cm=None,
    )
    runs = [run_draw(draw, calibration, config=c) for c in (None, old_loop, nominal)]
    for summary in runs:
        assert summary["collisions"] == 0
        assert summary["followers"]["blue"]["truth"]["loss_events"] == 0
    today, learned, slow = (s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in runs)
    assert learned < 0.75 * slow
    assert today < slow


def test_beside_on_calibrated_rangers_a_swing_does_not_wind_the_side_gap_integral() -> None:
    """Sweep seed 1, draw 451 (calibrated, straight beside): the leader's tyres curve it
    −20.7°/m, and the follower starts 13° yawed and 4.7 cm close on slow wheels. It
    swings its side gap out to +11 cm; integrating that swing at the calibrated
    integral's small gain, the follower then held the side gap 3–3.5 cm short for 10 s
    while the integral unwound (5.34 cm RMS). Calibrated, the integral runs only within
    ``calibrated_side_gap_integral_band_cm`` of the place (1.71 cm). Since the beside
    odometry's position noise is a third of behind's (``DefaultConfig.beside_noise``)
    the swing is smaller and so is what the band saves: 2.14 cm banded, 2.98 without."""
    from dataclasses import replace

    from emir_console.calibrate import simulated_calibration
    from emir_console.formation import DefaultConfig

    draw = ("straight", "beside", 148449, 748574, -3.4, -2.7, -13.3, 10)
    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BESIDE, seed=draw[2], vary_seed=draw[3]
    )
    config = DefaultConfig()
    banded = run_draw(draw, calibration)
    wound = run_draw(
        draw,
        calibration,
        config=replace(config, calibrated_side_gap_integral_band_cm=None),
    )
    for summary in (banded, wound):
        assert summary["collisions"] == 0
    gap = [s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in (banded, wound)]
    assert gap[0] < 2.5
    assert gap[1] > 1.25 * gap[0]


@pytest.mark.parametrize(
    "draw",
    [
        ("sharp_turn", "beside", 513270, 490983, -0.4, -0.9, -10.5, 10),  # robustness draw 117
        ("circle", "beside", 879996, 99186, -2.9, -0.8, -11.5, 10),  # robustness draw 355
    ],
    ids=["draw-117", "draw-355"],
)
def test_beside_on_uncalibrated_rangers_the_side_gaps_drift_is_read_as_a_heading(draw) -> None:
    """World plants, rangers as they come. Draw 117's flank pair reads 4.4 cm apart at
    17 cm (17° of false tilt). Only the side gap's drift while both robots move tells
    that bias from a heading, and the motion model must not explain the drift away as
    noise: beside the gap lies across both tracks, where wheels do not slide, so the
    odometry's position noise beside is a third of behind's
    (``DefaultConfig.beside_noise``). At behind's (3 cm/√s) the bias was 2.8 cm learned
    after 10 s and the side gap swung +5.0 / −4.4 cm (2.44 cm RMS); at 1 cm/√s, 3.9 cm
    after 10 s (1.71 RMS). Draw 355 (a circle, started 11.5° yawed): 3.02 → 2.33 cm.
    Both were measured on the side-gap loop of the time (``previous_side_gap_loop``),
    and the counterfactual runs there; today's loop must do no worse than that."""

    from emir_console.formation import DefaultConfig

    config = DefaultConfig()
    assert config.beside_noise.odometry_position_sigma_cm_per_sqrt_s == 1.0
    old_loop = previous_side_gap_loop(config)
    behinds = on_previous_loop_with(
        config, "beside_noise", odometry_position_sigma_cm_per_sqrt_s=3.0
    )
    runs = [run_draw(draw, config=c) for c in (None, old_loop, behinds)]
    for summary in runs:
        assert summary["collisions"] == 0
        assert summary["followers"]["blue"]["truth"]["loss_events"] == 0
    today, read, noise = (s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in runs)
    assert read < 0.85 * noise
    assert today < noise


def test_beside_a_false_tilt_at_a_crawl_does_not_turn_the_follower_away() -> None:
    """Robustness draw 357 (world plants, key steps beside, started 7.5° yawed): the
    flank pair reads 4.4 cm apart at 17 cm, and the leader sets off at 12 %. On the
    side-gap loop before (gain 0.6, heading bound 10°, the heading worked out down to
    5 cm/s, no placement prior) the follower was asked the whole bound for a 2.4 cm
    error at a crawl, turned to +33° and swung the side gap −6.6 / +6.7 cm: 3.27 cm RMS,
    the sweep's worst but one. On today's (``side_gap_gain_per_s`` and the three after it)
    it stays within 3 cm."""
    from emir_console.formation import DefaultConfig

    draw = ("key_steps", "beside", 662241, 548057, 2.5, -2.2, -7.5, 10)
    before = previous_side_gap_loop(DefaultConfig())
    today, old = run_draw(draw), run_draw(draw, config=before)
    for summary in (today, old):
        assert summary["collisions"] == 0
        assert summary["followers"]["blue"]["truth"]["loss_events"] == 0
    gap = [s["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] for s in (today, old)]
    assert gap[0] < 3.0
    assert gap[1] > 1.1 * gap[0]


def test_beside_a_follower_squaring_up_at_the_start_is_not_sent_past_its_place() -> None:
    """Robustness draw 511 (calibrated): started 13.5° yawed, the follower squared up at
    −23 % of turn while its leader set off at 12 %. Its own turn, fed forward at the
    42 cm arm, sent it 66–83 %: it passed its place, nosed into the leader's front
    corner, and both guards held the pair still for 18 s (path 37 %). Held within
    ``beside_speed_margin_pct`` of what the leader's motion asks of it, it keeps its
    place and the leader its path.

    The band bounds the output whatever winds it up. With the calibrated flank pair's
    small, banded side-gap integral (``calibrated_side_gap_ki_per_s2``,
    ``calibrated_side_gap_integral_band_cm``) this draw keeps its path unbounded too
    (1.52 cm against 1.45 banded); the counterfactual is run with the full integral,
    which uncalibrated followers keep. With the beside odometry noise (1 cm/√s,
    ``DefaultConfig.beside_noise``) the estimate here is good enough that even so the
    follower keeps its place (2.45 cm, path 90 %); the band is for an estimate that is
    wrong, so the counterfactual also runs on behind's (3 cm/√s), the estimate this
    draw had, and on the side-gap loop of the time (``previous_side_gap_loop``; on
    today's the unbounded follower keeps its path here too): unbounded, the follower is
    sent past its place and the leader held (path 8 %; banded 1.45 cm, path 97 %)."""
    from dataclasses import replace

    from emir_console.calibrate import simulated_calibration
    from emir_console.formation import DefaultConfig

    draw = ("s_curve", "beside", 236441, 917653, 4.5, 2.0, 13.5, 10)
    calibration = simulated_calibration(
        ("red", "blue"), FormationMode.BESIDE, seed=draw[2], vary_seed=draw[3]
    )
    rows = load_script(str(COURSES / "s_curve.csv"))
    asked = asked_path_m(rows, vary_params(draw[3], ("red", "blue"))["red"].full_speed_mps)
    banded = run_draw(draw, calibration)
    config = DefaultConfig()
    unbounded = replace(
        on_previous_loop_with(
            config, "calibrated_beside_noise", odometry_position_sigma_cm_per_sqrt_s=3.0
        ),
        beside_speed_margin_pct=None,
        calibrated_side_gap_ki_per_s2=config.side_gap_ki_per_s2,
        calibrated_side_gap_integral_band_cm=None,
    )
    free = run_draw(draw, calibration, config=unbounded)
    assert banded["collisions"] == 0
    assert banded["followers"]["blue"]["truth"]["loss_events"] == 0
    assert banded["followers"]["blue"]["truth"]["gap_error_cm"]["rms"] < 2.5
    assert banded["leader_path_m"] >= 0.8 * asked
    assert free["leader_path_m"] < 0.5 * asked  # what the band prevents


def test_the_thesis_follower_may_not_overtake_a_near_leader() -> None:
    """The guard holds under every controller: behind, a follower near its predecessor
    may not be sent more than 20 points above the predecessor's command. Robustness
    world sweep, draw 218: the thesis's follower at 98-100 % overtook a leader sent 60 %
    from 21 cm; the leader stopped at 16 cm and the follower's lagging wheels carried
    it into it (1 collision with the guard on, before the rule)."""
    draw = ("stop_and_go", "behind", 43588, 948479, -1.2, 3.5, -4.5, 10)
    summary = run_draw(draw, controller="thesis")
    assert summary["collisions"] == 0
    assert summary["guard_steps"]["blue"] > 0


@pytest.mark.parametrize("course", ["straight", "stop_and_go"])
def test_behind_a_faster_leader_the_follower_is_sent_what_its_own_wheels_need(
    course: str,
) -> None:
    """Real eMIRs' top speeds differ. A leader 7 % fast and a follower 8 % slow (nominal
    otherwise): fed forward the leader's %, the follower fell back and its speed
    integrator took most of the run to make up the difference (seed 0: 0.93 / 1.37 cm
    RMS); fed forward the leader's speed over its own, both learned from the path
    counters, 0.48 / 0.87 cm. Fails if the learned speeds stop reaching the feed-forward."""
    from dataclasses import replace

    from emir_console.formation import DefaultConfig
    from emir_console.sim.model import RobotParams

    def rms(config: DefaultConfig, formation: FormationMode) -> float:
        summary = run_simulated(
            RunOptions(
                script=load_script(str(COURSES / f"{course}.csv")),
                formation=formation,
                seed=0,
                world={
                    "params": {
                        "red": RobotParams(full_speed_mps=0.321),
                        "blue": RobotParams(full_speed_mps=0.276),
                    }
                },
                controller_configs={"default": config},
            )
        )
        assert summary["collisions"] == 0
        assert summary["followers"]["blue"]["truth"]["loss_events"] == 0
        return summary["followers"]["blue"]["truth"]["gap_error_cm"]["rms"]

    assert DefaultConfig().speed_gains
    learned = rms(DefaultConfig(), FormationMode.BEHIND)
    nominal = rms(replace(DefaultConfig(), speed_gains=False), FormationMode.BEHIND)
    assert learned < 0.75 * nominal
    # Beside the side gap is held by heading; there the learned speeds measured no gain
    # and are not used: the same run, to the last digit, with them off.
    beside = [
        rms(config, FormationMode.BESIDE)
        for config in (DefaultConfig(), replace(DefaultConfig(), speed_gains=False))
    ]
    assert beside[0] == beside[1]


def test_a_formation_restarted_mid_move_holds_and_says_so() -> None:
    """Pressing beside again while the follower is on its way there restarts the
    formation: the follower stands where no formation holds it, its pair pointed at
    whatever face of the leader the move left it (started afresh there, it locked on
    the rear plate as if it were the flank, and drove on it). It holds still, the
    leader held, with one warning, until the formation is selected again (and then
    starts as asked, whatever the other pair reads)."""
    robots = ("red", "blue")
    world, snaps, warnings = _switching(
        robots, {25: FormationMode.BESIDE, 32: FormationMode.BESIDE, 80: FormationMode.BESIDE}, 85
    )
    assert world.collisions == 0
    assert _moving(snaps[31], 1)  # on its way when the operator pressed beside again
    held = snaps[32:80]
    assert all(s.robots[1].command is None and s.leader_command == (0, 0) for s in held)
    told = (
        "blue (on red): the formation restarted while this follower was moving to its"
        " place: place it on its left, then select beside again (the leader is held)"
    )
    assert warnings.count(told) == 1
    assert not snaps[84].robots[1].terms.reason.startswith("the formation restarted")
    # Nor does that fresh start take what the other pair reads for the leader's place:
    # pressed again a step into the move, the front pair still reads the plate (15/15).
    world, snaps, _ = _switching(
        robots, {25: FormationMode.BESIDE, 26: FormationMode.BESIDE, 60: FormationMode.BESIDE}, 70
    )
    assert snaps[60].robots[1].telemetry.distances_cm[1:3] == (15, 15)
    assert not any(s.robots[1].terms.reason.startswith("placed") for s in snaps[60:])
    assert all(s.robots[1].command is None for s in snaps[60:])


# Robustness seed 0, draw 505: straight beside, the follower's wheels lagging 0.34 s
# and its tyres 3.8 % apart, started 4.8 cm behind its place and 2.9° yawed.
SWINGING = ("straight", "beside", 1016, 629045, 0.6, -4.8, 2.9, 10)


def test_over_a_slow_radio_a_swinging_heading_loop_is_detuned() -> None:
    """At 100 ms each way the beside heading loop is past its margin on this plant: its
    heading swung ±20–25° about every 2 s, the along-track slip held the leader back,
    and the run covered 76 % of its path (3.5 cm RMS). Detuned while it swings, the
    follower holds its place and the leader its path; the reason says so."""
    from dataclasses import replace

    rows = load_script(str(COURSES / "straight.csv"))
    leader = vary_params(SWINGING[3], ("red", "blue"))["red"]
    asked = asked_path_m(rows, leader.full_speed_mps)
    summary = run_draw(SWINGING, radio_latency_s=0.1)
    truth = summary["followers"]["blue"]["truth"]
    assert summary["collisions"] == 0 and truth["loss_events"] == 0
    assert truth["gap_error_cm"]["rms"] < 3.0
    assert summary["leader_path_m"] >= 0.8 * asked
    # The premise: without the detune this run swings and falls short.
    steady = replace(DefaultConfig(), swing_detune=False)
    undetuned = run_draw(SWINGING, config=steady, radio_latency_s=0.1)
    assert undetuned["leader_path_m"] < 0.8 * asked

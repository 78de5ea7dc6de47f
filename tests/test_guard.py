"""The guard under every controller, from raw readings alone (controllers/guard.py)."""

from __future__ import annotations

from emir_console.controllers.guard import Guard, GuardConfig
from emir_console.protocol import Mode, Telemetry

FAR = 255
BEHIND = (1, 2)


def status(aa=FAR, bb=FAR, cc=FAR, dd=FAR, ee=FAR, ff=FAR) -> Telemetry:
    return Telemetry((aa, bb, cc, dd, ee, ff), 12.3, 0, 0, 0, 0, Mode.MOVE, 0, 0.0)


def feed(guard: Guard, readings, command=(50, 0), pair=BEHIND, dt=0.2):
    """Step the guard once per telemetry; return the results."""
    return [guard.step(k * dt, status(**r), True, command, pair) for k, r in enumerate(readings)]


def test_passes_a_command_when_the_leader_holds_its_gap() -> None:
    results = feed(Guard(), [{"bb": 17, "cc": 17}] * 10)
    assert all((r.speed_pct, r.rotation_pct) == (50, 0) and not r.active for r in results)


def test_stops_forward_motion_toward_a_near_reading_but_lets_it_back_off_and_turn() -> None:
    guard = Guard()
    results = feed(guard, [{"bb": 17, "cc": 17}, {"bb": 11, "cc": 12}, {"bb": 11, "cc": 11}])
    assert results[-1].speed_pct == 0 and "stop" in results[-1].actions[0]
    back = guard.step(0.8, status(bb=11, cc=11), True, (-20, 5), BEHIND)
    assert (back.speed_pct, back.rotation_pct) == (-20, 5) and not back.active
    turn = guard.step(1.0, status(bb=11, cc=11), True, (0, 10), BEHIND)
    assert turn.rotation_pct == 10


def test_slows_in_proportion_to_the_closing_speed() -> None:
    """Two readings 0.2 s apart closing at 15 cm/s with 5 cm to go: under a second left."""
    slow = feed(Guard(), [{"bb": 20, "cc": 20}, {"bb": 17, "cc": 17}])[-1]
    fast = feed(Guard(), [{"bb": 22, "cc": 22}, {"bb": 17, "cc": 17}])[-1]
    steady = feed(Guard(), [{"bb": 17, "cc": 17}, {"bb": 17, "cc": 17}])[-1]
    assert steady.speed_pct == 50
    assert 0 < fast.speed_pct < slow.speed_pct < 50
    assert "closing" in fast.actions[0]


def test_a_reading_that_jumps_nearer_than_robots_can_close_is_no_closing_speed() -> None:
    """40 → 17 cm in 0.2 s is 115 cm/s: faster than two robots at full speed close on
    each other. It is a spike (or something swept into the beam); the follower is not
    braked for it — the zones still judge how near the reading is."""
    jump = feed(Guard(), [{"bb": 40, "cc": 17}, {"bb": 17, "cc": 16}])[-1]
    assert jump.speed_pct == 50 and not jump.active
    both = feed(Guard(), [{"bb": 45, "cc": 45}, {"bb": 17, "cc": 17}])[-1]
    assert both.speed_pct == 50
    near = feed(Guard(), [{"bb": 40, "cc": 40}, {"bb": 12, "cc": 12}])[-1]
    assert near.speed_pct < 50  # 12 cm is in the slow zone, however it got there


def test_a_second_rangers_one_cm_flicker_does_not_confirm_a_spike_closing() -> None:
    """bb spikes 6 cm nearer while cc flickers by its last whole centimetre: the leader
    is not closing in, and the follower is not braked (it fell 3-5 cm behind for it)."""
    spike = feed(Guard(), [{"bb": 19, "cc": 18}, {"bb": 13, "cc": 17}])[-1]
    assert spike.speed_pct == 50
    # cc closing by 2 cm in the same step is a second opinion: then it slows
    real = feed(Guard(), [{"bb": 19, "cc": 19}, {"bb": 15, "cc": 17}])[-1]
    assert real.speed_pct < 50 and "closing" in real.actions[0]


def test_one_spiked_reading_does_not_stop_the_follower() -> None:
    """As Nav2's min_points: a near reading counts once a second ranger or sample agrees."""
    results = feed(Guard(), [{"bb": 17, "cc": 17}, {"bb": 9, "cc": 17}, {"bb": 17, "cc": 17}])
    assert [r.speed_pct for r in results] == [50, 50, 50]
    # the same near reading twice in a row is real
    twice = feed(Guard(), [{"bb": 17, "cc": 17}, {"bb": 10, "cc": 17}, {"bb": 10, "cc": 17}])
    assert twice[-1].speed_pct == 0


def test_fold_back_a_near_reading_that_jumps_far_stays_a_hazard() -> None:
    """Closer than ~7 cm a Sharp reads farther: 11 → 40 cm in 0.2 s is fold-back, not a
    leader driving off at 145 cm/s; the ranger stays latched until that could be true."""
    guard = Guard()
    feed(guard, [{"bb": 12, "cc": 12}, {"bb": 11, "cc": 11}])
    jumped = guard.step(0.4, status(bb=40, cc=40), True, (50, 0), BEHIND)
    assert jumped.speed_pct == 0 and "fold-back" in jumped.actions[0]
    # receding as a robot can (≤ 35 cm/s since the near reading): released
    guard = Guard()
    feed(guard, [{"bb": 12, "cc": 12}, {"bb": 11, "cc": 11}])
    receding = guard.step(0.4, status(bb=15, cc=15), True, (50, 0), BEHIND)
    assert receding.speed_pct > 0
    # a latched ranger releases once the reading could have receded that far
    later = guard.step(2.0, status(bb=40, cc=40), True, (50, 0), BEHIND)
    assert later.speed_pct == 50


def test_never_drives_forward_on_one_ranger_longer_than_configured() -> None:
    cfg = GuardConfig(single_ranger_max_s=1.0)
    guard = Guard(cfg)
    readings = [{"bb": 17, "cc": 17}] + [{"bb": 17}] * 8  # cc has lost the plate
    results = feed(guard, readings)
    times = [0.2 * k for k in range(len(results))]
    driving = [t for t, r in zip(times, results, strict=True) if r.speed_pct > 0]
    assert max(driving) <= 1.0 + 1e-9  # the last sample with both was t = 0
    held = results[-1]
    assert held.speed_pct == 0 and held.holds_formation and "one ranger" in held.actions[0]
    assert (
        results[-1].rotation_pct == 0
        and guard.step(2.0, status(bb=17), True, (0, 8), BEHIND).rotation_pct == 8
    )


def test_one_reading_under_10_cm_on_the_partner_does_not_restart_the_one_ranger_clock() -> None:
    """A beside follower drove on dd alone for 2 s, yawed 35° into its leader: one 7 cm
    reading of ee (a spike, or a corner swept past) had restarted the clock (robustness
    sweep seed 3, draw 235, a collision). Two such readings in a row, or one plain
    reading, restart it."""
    side = (3, 4)
    cfg = GuardConfig(single_ranger_max_s=1.0)
    lone = [{"dd": 20, "ee": 20}, {"dd": 20, "ee": 20}] + [{"dd": 20}] * 5
    lone += [{"dd": 19, "ee": 7}, {"dd": 19}]
    results = feed(Guard(cfg), lone, pair=side)
    assert [r.speed_pct for r in results[-3:]] == [50, 0, 0]  # 1.2 s on dd alone at the 7
    assert "one ranger on the leader" in results[-2].actions[0]
    twice = [*lone[:-1], {"dd": 19, "ee": 7}, {"dd": 19}]
    assert feed(Guard(cfg), twice, pair=side)[-1].speed_pct == 50  # near twice: there
    plain = [*lone[:-2], {"dd": 19, "ee": 12}, {"dd": 19}]
    assert feed(Guard(cfg), plain, pair=side)[-1].speed_pct == 50  # a distance: there


def test_bounds_driving_on_prediction_alone() -> None:
    guard = Guard(GuardConfig(prediction_max_s=0.6))
    results = feed(guard, [{"bb": 17, "cc": 17}] + [{}] * 6)
    assert [r.speed_pct > 0 for r in results] == [True, True, True, True, False, False, False]
    assert "unseen" in results[-1].actions[0]
    # a robot not following anyone (the leader) has no pair: no blind limit
    free = feed(Guard(), [{}] * 10, pair=None)
    assert all(r.speed_pct == 50 for r in free)


def test_a_planned_move_is_not_vetoed_blind_and_does_not_restart_the_blind_clock() -> None:
    """A follower's planned move to its place (the leader held) drives with its pair
    blind; the blind timers keep counting through it, so following afterwards gets no
    fresh budget (passing no pair for the move's steps restarted them)."""
    guard = Guard(GuardConfig(prediction_max_s=0.6))
    seen = guard.step(0.0, status(bb=17, cc=17), True, (50, 0), BEHIND)
    assert seen.speed_pct == 50
    blind = [guard.step(0.2 * k, status(), True, (30, 0), BEHIND, True) for k in (1, 2, 3, 4, 5)]
    assert all(r.speed_pct == 30 and not r.actions for r in blind)  # 1.0 s blind, moving
    after = guard.step(1.2, status(), True, (50, 0), BEHIND)
    assert after.speed_pct == 0 and "leader unseen for 1.2 s" in after.actions[0]
    # the zones still apply to the move: a near reading ahead stops it
    near = guard.step(1.4, status(bb=9, cc=9), True, (30, 0), BEHIND, True)
    near = guard.step(1.6, status(bb=9, cc=9), True, (30, 0), BEHIND, True)
    assert near.speed_pct == 0 and near.actions


def test_reversing_toward_a_near_rear_reading_is_vetoed() -> None:
    results = feed(Guard(), [{"ff": 12}, {"ff": 11}], command=(-30, 0), pair=None)
    assert results[-1].speed_pct == 0 and "no reversing" in results[-1].actions[0]


def test_no_turn_swings_a_corner_into_what_a_side_ranger_sees_near() -> None:
    """Beside, the leader's flank 10 cm off the right front (dd): a right turn swings the
    nose into it, a left turn swings the nose away. Off the right rear (ee) it is the
    other way round: a left turn swings the tail right. Regression: a follower searching
    with a left turn swept its tail into a leader its rear-right ranger read at 7 cm."""
    front = Guard()
    feed(front, [{"dd": 10, "ee": 17}] * 2, command=(0, 0), pair=(3, 4))
    assert front.step(0.4, status(dd=10, ee=17), True, (30, -10), (3, 4)).rotation_pct == 0
    assert front.step(0.6, status(dd=10, ee=17), True, (30, 10), (3, 4)).rotation_pct == 10
    rear = Guard()
    feed(rear, [{"dd": 17, "ee": 8}] * 2, command=(0, 0), pair=(3, 4))
    vetoed = rear.step(0.4, status(dd=17, ee=8), True, (0, 15), (3, 4))
    assert vetoed.rotation_pct == 0 and "no turn toward ee" in vetoed.actions[0]
    assert rear.step(0.6, status(dd=17, ee=8), True, (0, -15), (3, 4)).rotation_pct == -15
    # both near: standing, no turn either way; driving on, a left turn carries the
    # tail away as it swings (the way out), a right turn still swings the nose in
    both = Guard()
    results = feed(both, [{"dd": 10, "ee": 11}] * 2, command=(30, -10), pair=(3, 4))
    assert (results[-1].speed_pct, results[-1].rotation_pct) == (30, 0)
    assert both.step(0.4, status(dd=10, ee=11), True, (0, 10), (3, 4)).rotation_pct == 0
    assert both.step(0.6, status(dd=10, ee=11), True, (30, 10), (3, 4)).rotation_pct == 10


def test_no_readings_no_motion() -> None:
    result = Guard().step(0.0, None, False, (40, 0), BEHIND)
    assert (result.speed_pct, result.rotation_pct) == (0, 0) and result.active


def test_the_followers_readings_guard_its_predecessor() -> None:
    """The leader has one rear ranger and none on its left: behind, the follower's front
    pair, beside, its right pair, say when the leader must not move toward it."""
    follower = Guard()
    feed(follower, [{"bb": 10, "cc": 11}] * 2, command=(0, 0))
    assert "bb read 10 cm" in follower.successor_near(status(bb=10, cc=11), BEHIND)
    # still latched until its own readings show the leader receding as a robot can
    assert follower.successor_near(status(bb=17, cc=17), BEHIND) is not None
    follower.step(1.0, status(bb=17, cc=17), True, (0, 0), BEHIND)
    assert follower.successor_near(status(bb=17, cc=17), BEHIND) is None
    # one spike on one ranger is not enough
    fresh = Guard()
    feed(fresh, [{"dd": 17, "ee": 17}], command=(0, 0), pair=(3, 4))
    assert fresh.successor_near(status(dd=9, ee=17), (3, 4)) is None


def test_no_reversing_when_the_side_nears_at_the_tail() -> None:
    """ee (right rear) at 8 cm and dd (right front) at 18: the tail converges on the
    leader, and backing up closes it (the thesis controller beside, backing with its
    tail angled into the leader, hit it; sharp_turn, draw 189 of the sweep)."""
    guard = Guard()
    results = feed(guard, [{"dd": 18, "ee": 9}, {"dd": 18, "ee": 8}], command=(-20, 0), pair=(3, 4))
    assert results[-1].speed_pct == 0 and "no reversing: ee" in results[-1].actions[0]
    # driving forward carries the tail away: allowed
    forward = guard.step(0.4, status(dd=18, ee=8), True, (20, 0), (3, 4))
    assert forward.speed_pct == 20
    # parallel at the same gap: backing up does not close it
    parallel = feed(Guard(), [{"dd": 10, "ee": 10}] * 2, command=(-20, 0), pair=(3, 4))
    assert parallel[-1].speed_pct == -20
    # one near reading of ee alone is a spike, not a tail
    spike = feed(Guard(), [{"dd": 18, "ee": 30}, {"dd": 18, "ee": 8}], command=(-20, 0))
    assert spike[-1].speed_pct == -20


def test_no_forward_when_the_side_nears_at_the_nose() -> None:
    """Beside, dd (right front) at 9 cm and ee (right rear) at 15: the nose converges on
    the leader's flank, and driving on closes it (seen with the thesis controller)."""
    guard = Guard()
    results = feed(guard, [{"dd": 10, "ee": 15}, {"dd": 9, "ee": 15}], command=(30, 0), pair=(3, 4))
    assert results[-1].speed_pct == 0 and "nearer than ee" in results[-1].actions[0]
    # turning the nose out is still allowed
    out = guard.step(0.4, status(dd=9, ee=15), True, (0, 10), (3, 4))
    assert out.rotation_pct == 10
    # parallel at the same gap: driving on does not close it
    parallel = feed(Guard(), [{"dd": 10, "ee": 10}] * 2, command=(30, 0), pair=(3, 4))
    assert parallel[-1].speed_pct == 30


def test_no_overtaking_a_near_predecessor_by_more_than_the_margin() -> None:
    """Behind, a follower sent 100 % while its leader is sent 60 % and its pair reads the
    leader at 18 cm is held to 80 %; far behind (catching up) it is not, nor at a
    speed within the margin, nor backing up."""
    from emir_console.controllers.guard import overtake_limit

    cfg = GuardConfig()
    near = status(bb=18, cc=21)
    assert overtake_limit(100, 60, near, BEHIND, cfg)[0] == 80
    assert "no overtaking" in overtake_limit(100, 60, near, BEHIND, cfg)[1]
    assert overtake_limit(100, 60, status(bb=24, cc=25), BEHIND, cfg) == (100, None)
    assert overtake_limit(75, 60, near, BEHIND, cfg) == (75, None)
    assert overtake_limit(-40, -60, near, BEHIND, cfg) == (-40, None)
    # The leader told to stop: the follower close behind may creep, not run on.
    assert overtake_limit(37, 0, status(bb=16, cc=40), BEHIND, cfg)[0] == 20
    # Nothing seen (both out of range): nothing to bound by.
    assert overtake_limit(100, 0, status(), BEHIND, cfg) == (100, None)

"""Formation controllers: the thesis against hand-computed steps, the default on behaviour."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from emir_console.controllers.estimation import (
    LeaderPoseFilter,
    behind_geometry,
    beside_geometry,
    max_pair_difference_cm,
)
from emir_console.controllers.reversing import ReverseGains
from emir_console.formation import (
    ControlState,
    DefaultConfig,
    DefaultController,
    FollowerInputs,
    FormationMode,
    ThesisConfig,
    ThesisController,
    make_controller,
)
from emir_console.protocol import Mode, Telemetry

BEHIND, BESIDE = FormationMode.BEHIND, FormationMode.BESIDE


def status(s1: int, s2: int, mode: FormationMode = BEHIND, work_mode: Mode = Mode.MOVE):
    """Follower telemetry with (s1, s2) on the pair ``mode`` uses and 0 elsewhere."""
    d = [0] * 6
    i1, i2 = (1, 2) if mode is BEHIND else (3, 4)
    d[i1], d[i2] = s1, s2
    return Telemetry(tuple(d), 12.0, 0, 0, 0, 0, work_mode, 0, 0.0)  # type: ignore[arg-type]


def inputs(
    tel: Telemetry | None,
    *,
    t: float = 0.0,
    mode: FormationMode = BEHIND,
    leader: tuple[int, int] = (0, 0),
    y: int = 0,
    dt: float = 0.2,
    age: float = 0.05,
    fresh: bool = True,
) -> FollowerInputs:
    return FollowerInputs(t, dt, mode, tel, age, fresh, leader, None, y)


ACQUIRE = DefaultConfig().init_readings - 1
"""Steps the default controller spends gathering consistent readings before it tracks."""


def run_pairs(ctl, pairs, *, mode=BEHIND, leader=(0, 0), t0=0.0, dt=0.2):
    """Step ``ctl`` once per (s1, s2) pair; return the commands."""
    out = []
    for k, (s1, s2) in enumerate(pairs):
        t = t0 + k * dt
        out.append(ctl.step(inputs(status(s1, s2, mode), t=t, mode=mode, leader=leader, dt=dt)))
    return out


# --------------------------------------------------------------------------
# thesis, against hand-computed steps
# --------------------------------------------------------------------------


def test_thesis_distance_branch_matches_hand_computation():
    """e = d − 17; u = 2e + 0.1·I + 0.6·(e − e_prev) with I and e_prev from before this step."""
    ctl = ThesisController()
    cmds = [ctl.step(inputs(status(s, s), y=10)) for s in (25, 27, 29)]
    # 1: e=8, I=0, e_prev=0:   u = 16 + 0 + 4.8 = 20.8   → int(10 + 20.8) = 30
    # 2: e=10, I=8, e_prev=8:  u = 20 + 0.8 + 1.2 = 22.0 → 32
    # 3: e=12, I=18, e_prev=10: u = 24 + 1.8 + 1.2 = 27.0 → 37
    assert [(c.speed_pct, c.rotation_pct) for c in cmds] == [(30, 0), (32, 0), (37, 0)]
    assert cmds[0].terms.distance.i == 0.0  # the integral lags one step (thesis quirk)
    assert cmds[1].terms.distance.i == pytest.approx(0.8)
    assert cmds[2].terms.distance.d == pytest.approx(1.2)
    assert all(c.terms.state is ControlState.CORRECTING for c in cmds)


def test_thesis_truncates_negative_speed_toward_zero():
    cmd = ThesisController().step(inputs(status(11, 11)))
    # e = −6: u = −12 − 3.6 = −15.6 → C's int() gives −15, not −16.
    assert (cmd.speed_pct, cmd.rotation_pct) == (-15, 0)


def test_thesis_clamps_pid_to_50_then_speed_to_100():
    cmd = ThesisController().step(inputs(status(60, 60), y=70))
    assert cmd.terms.distance.output == 50.0
    assert cmd.speed_pct == 100


def test_thesis_distance_dead_band_zeroes_and_resets_memory():
    ctl = ThesisController()
    first = ctl.step(inputs(status(25, 25)))
    inside = ctl.step(inputs(status(18, 17)))  # d = 17: in 15 < d < 19
    again = ctl.step(inputs(status(25, 25)))
    assert inside.terms.distance.output == 0.0
    assert (inside.speed_pct, inside.rotation_pct) == (0, 0)
    assert inside.terms.state is ControlState.TRACKING
    assert again.speed_pct == first.speed_pct  # I and e_prev were reset to 0
    # the band edges are strict: 15 and 19 are corrected
    assert ThesisController().step(inputs(status(15, 15))).speed_pct != 0
    assert ThesisController().step(inputs(status(19, 19))).speed_pct != 0


def test_thesis_angle_branch_when_distance_is_in_band():
    cmd = ThesisController().step(inputs(status(16, 18), y=40))
    alpha = math.degrees(math.asin(2 / 14))  # 8.21°
    u = 2 * alpha + 0.6 * alpha
    assert cmd.terms.relative_heading_deg == pytest.approx(alpha)
    assert (cmd.speed_pct, cmd.rotation_pct) == (0, math.trunc(u / 2)) == (0, 10)
    # s2 > s1: leader turned counter-clockwise → positive r → follower turns left
    assert ThesisController().step(inputs(status(18, 16))).rotation_pct == -10


def test_thesis_angle_band_and_integrator_reset():
    ctl = ThesisController()
    assert ctl.step(inputs(status(17, 18))).rotation_pct == 0  # α = 4.1° < 5°
    a = ctl.step(inputs(status(16, 18)))
    b = ctl.step(inputs(status(16, 18)))
    assert a.terms.angle.i == 0.0
    assert b.terms.angle.i == pytest.approx(0.1 * a.terms.angle.error)
    ctl.step(inputs(status(17, 17)))  # back in the band: I reset
    c = ctl.step(inputs(status(16, 18)))
    assert c.terms.angle.i == 0.0 and c.rotation_pct == a.rotation_pct


@pytest.mark.parametrize(
    ("s1", "s2", "alpha", "side"),
    [
        (20, 70, 50.0, "the right sensor"),
        (70, 20, -50.0, "the left sensor"),
        (70, 70, -50.0, "both"),
    ],
)
def test_thesis_65_cm_rule(s1, s2, alpha, side):
    cmd = ThesisController().step(inputs(status(s1, s2), y=50))
    assert cmd.terms.relative_heading_deg == alpha
    # a reading ≥ 65 forbids the distance branch: rotate in place, u clamped to ±50 → r = ±25
    assert (cmd.speed_pct, cmd.rotation_pct) == (0, int(math.copysign(25, alpha)))
    assert cmd.terms.state is ControlState.LEADER_LOST
    assert f"65 cm on {side}" in cmd.terms.reason


def test_thesis_asin_argument_is_clamped_no_nan():
    cmd = ThesisController().step(inputs(status(10, 40)))
    assert cmd.terms.relative_heading_deg == 90.0
    assert not math.isnan(cmd.terms.angle.output)
    assert cmd.speed_pct == math.trunc(2 * 8 + 0.6 * 8)  # d = 25, distance branch


def test_thesis_mode_2_repeats_the_previous_command():
    ctl = ThesisController()
    first = ctl.step(inputs(status(25, 25)))
    busy = ctl.step(inputs(status(16, 18, work_mode=Mode.TRANSLATE)))
    assert (busy.speed_pct, busy.rotation_pct) == (first.speed_pct, 0)
    assert "mode 2" in busy.terms.reason


def test_thesis_bearing_when_readings_equal():
    assert ThesisController().bearing_deg(20, 20) == 0.0
    ctl = ThesisController(ThesisConfig(hold_bearing_when_equal=True))
    ctl.step(inputs(status(16, 18)))
    heading = ctl.step(inputs(status(17, 17))).terms.relative_heading_deg
    assert heading == pytest.approx(8.2, abs=0.1)


def test_thesis_beside_uses_the_right_side_pair():
    cmd = ThesisController().step(inputs(status(25, 25, BESIDE), mode=BESIDE))
    assert cmd.speed_pct == 20  # d = 25 from dd, ee; bb, cc are 0 here
    assert ThesisController().step(inputs(None)).terms.state is ControlState.STOPPED


# --------------------------------------------------------------------------
# default, on synthetic readings
# --------------------------------------------------------------------------


def test_default_feeds_forward_the_leader_speed():
    # After acquiring, the follower (stopped while the leader set off) first closes the
    # predicted gap; then it holds the leader's speed.
    cmds = run_pairs(DefaultController(), [(17, 17)] * 9, leader=(50, 0))[-4:]
    assert all(abs(c.speed_pct - 50) <= 2 for c in cmds)
    assert all(abs(c.rotation_pct) <= 1 for c in cmds)
    assert cmds[-1].terms.state is ControlState.TRACKING


def test_default_speed_answers_a_gap_step_with_the_right_sign():
    far = run_pairs(DefaultController(), [(17, 17)] * 3 + [(25, 25)] * 6)
    near = run_pairs(DefaultController(), [(17, 17)] * 3 + [(13, 13)] * 6)
    assert far[-1].speed_pct > 5 and near[-1].speed_pct < -5
    # (open loop: the filter also predicts the follower closing in, so it reads under 25)
    assert far[-1].terms.gap_cm > 21 and near[-1].terms.gap_cm < 15
    # simultaneous: the speed channel does not wait for the bearing
    tilted = run_pairs(DefaultController(), [(23, 27)] * 6, leader=(30, 0))
    assert tilted[-1].speed_pct > 30 and tilted[-1].rotation_pct > 0


@pytest.mark.parametrize("mode", [BEHIND, BESIDE])
def test_default_rotation_follows_the_leader_heading(mode):
    left = run_pairs(DefaultController(), [(15, 19)] * 6, mode=mode, leader=(30, 0))[ACQUIRE:]
    right = run_pairs(DefaultController(), [(19, 15)] * 6, mode=mode, leader=(30, 0))[ACQUIRE:]
    assert left[0].terms.relative_heading_deg > 10 and right[0].terms.relative_heading_deg < -10
    assert all(c.rotation_pct > 0 for c in left) and all(c.rotation_pct < 0 for c in right)


def test_default_feeds_forward_the_leader_rotation_beside():
    cmds = run_pairs(DefaultController(), [(17, 17)] * 4, mode=BESIDE, leader=(40, 8))
    assert cmds[-1].rotation_pct >= 6
    # on the inside of a left turn the follower must drive slower than the leader
    assert cmds[-1].speed_pct < 40


@pytest.mark.parametrize(("calibrated", "bearing_ratio"), [(True, 0.35), (False, 0.4)])
def test_default_filters_noise_far_better_than_the_thesis(calibrated, bearing_ratio):
    """Uncalibrated, the pair's differential bias has a wide prior (two Sharps' own
    errors): the tilt is less certain, and the heading a little noisier (measured: a
    std of 2.03° against 1.77° calibrated, the thesis's 5.53°)."""
    config = DefaultConfig()
    if calibrated:  # the loop says so through FollowerInputs.rangers_calibrated
        config = dataclasses.replace(config, uncalibrated_noise=config.noise)
    rng = np.random.default_rng(7)
    pairs = [tuple(int(v) for v in np.rint(17 + rng.normal(0, 1.0, 2))) for _ in range(100)]
    default = run_pairs(DefaultController(config), pairs, leader=(40, 0))
    thesis = run_pairs(ThesisController(), pairs, leader=(40, 0))
    d_bearing = np.std([c.terms.relative_heading_deg for c in default[10:]])
    t_bearing = np.std([c.terms.relative_heading_deg for c in thesis[10:]])
    assert d_bearing < bearing_ratio * t_bearing
    assert np.std([c.terms.gap_cm for c in default[10:]]) < 0.5
    d_rot = np.std([c.rotation_pct for c in default[10:]])
    t_rot = np.std([c.rotation_pct for c in thesis[10:]])
    assert d_rot < 0.3 * t_rot


def test_default_rejects_a_spike():
    cmds = run_pairs(
        DefaultController(), [(17, 17)] * 5 + [(45, 17)] + [(17, 17)] * 2, leader=(40, 0)
    )
    spike = cmds[5]
    assert abs(spike.terms.gap_cm - 17) < 1.0
    assert abs(spike.speed_pct - 40) <= 3 and abs(spike.rotation_pct) <= 2


def test_default_believes_a_persistent_jump():
    cmds = run_pairs(DefaultController(), [(17, 17)] * 5 + [(30, 30)] * 6)
    assert cmds[-1].terms.gap_cm > 24  # not rejected forever as a spike
    assert cmds[-1].terms.state is not ControlState.LEADER_LOST


def test_default_lost_leader_stops_then_searches_toward_its_last_bearing():
    ctl = DefaultController()
    cfg = ctl.config
    # tracking, then the left ray leaves the plate (leader drifted right), then both go
    run_pairs(ctl, [(17, 17)] * 5, leader=(30, 0))
    run_pairs(ctl, [(90, 17)] * 2, leader=(30, 0), t0=1.0)
    gone = run_pairs(ctl, [(90, 90)] * 30, leader=(30, 0), t0=1.4)
    assert all(c.speed_pct == 0 for c in gone if c.terms.state is ControlState.LEADER_LOST)
    lost = [c for c in gone if c.terms.state is ControlState.LEADER_LOST]
    assert lost, "the leader must be declared lost"
    # lost within lost_after_s (+ one step) and never any forward speed after that
    first = gone.index(lost[0])
    # The last usable reading was at t = 1.2 s; the first step without one is t = 1.4 s.
    lost_at_s = 1.4 + first * 0.2
    assert cfg.lost_after_s < lost_at_s - 1.2 <= cfg.lost_after_s + 0.2
    assert all(c.speed_pct == 0 for c in gone[first:])
    assert lost[0].rotation_pct == -cfg.search_rotation_pct  # toward the right
    assert lost[0].leader_speed_scale == 0.0
    # bounded search, then still
    assert gone[-1].rotation_pct == 0 and "timed out" in gone[-1].terms.reason
    # the leader comes back: tracking resumes
    back = run_pairs(ctl, [(17, 17)] * 4, leader=(30, 0), t0=8.0)
    assert back[-1].terms.state is not ControlState.LEADER_LOST
    assert back[-1].speed_pct > 20


def turned_status(s1: int, s2: int, mode: FormationMode, azimuth_deg: float) -> Telemetry:
    """``status`` with the follower's azimuth (its heading as its encoders count it)."""
    return dataclasses.replace(status(s1, s2, mode), azimuth_deg=azimuth_deg % 360)


def test_default_switched_formation_holds_where_no_turn_can_show_the_leader():
    """Locked on behind, then switched to beside, with the move to the new place off:
    the leader is ahead, and no turn on the spot shows its left side to the right-side
    pair. The follower holds still (a stray flank reading is not chased) and says,
    once, where to place it."""
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    run_pairs(ctl, [(17, 17)] * 5)
    beside = run_pairs(ctl, [(0, 0), (0, 30), (0, 0), (0, 0)], mode=BESIDE, t0=1.0)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in beside)
    assert all(c.terms.state is ControlState.LEADER_LOST for c in beside)
    assert all(c.leader_speed_scale == 0.0 for c in beside)
    notices = [c.notice for c in beside if c.notice]
    assert len(notices) == 1
    assert "ahead" in notices[0] and "place this follower on its left" in notices[0]
    # Riding beside, switched to behind: the leader is on the right, its rear plate
    # out of reach of the front pair.
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    run_pairs(ctl, [(17, 17)] * 5, mode=BESIDE)
    behind = run_pairs(ctl, [(0, 0), (40, 0), (0, 0)], t0=1.0)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in behind)
    assert "on the right" in behind[0].terms.reason and "behind it" in behind[0].terms.reason


def _both_pairs(front: tuple[int, int], flank: tuple[int, int]) -> Telemetry:
    d = (0, *front, *flank, 0)
    return Telemetry(d, 12.0, 0, 0, 0, 0, Mode.MOVE, 0, 0.0)  # type: ignore[arg-type]


def test_default_a_fresh_start_in_the_other_formations_place_locks_on_there_then_switches():
    """Started beside (from off) while it stands behind its leader: the flank pair reads
    nothing, the front pair the plate. It holds still, the leader held, says so once,
    locks on behind, and switches to beside as the operator's switch would (the move
    off here: it says where to place it)."""
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    out = [
        ctl.step(inputs(_both_pairs((17, 17), (0, 0)), t=0.2 * k, mode=BESIDE)) for k in range(6)
    ]
    placed = [c for c in out if "locking on there" in c.terms.reason]
    assert len(placed) == ACQUIRE  # then locked: the move off, it says where to place it
    assert all((c.speed_pct, c.rotation_pct, c.leader_speed_scale) == (0, 0, 0.0) for c in out)
    assert all(c.terms.state is ControlState.MOVING for c in placed)
    assert next(c.notice for c in out if c.notice) == (
        "placed behind its leader, not beside: locking on there"  # the move off
    )
    assert "place this follower on its left" in out[-1].terms.reason


def test_default_a_fresh_start_looks_at_the_other_place_only_once_and_not_for_long():
    """What the other pair read at the first status gone, the start is the formation's
    own after ``start_in_other_place_s``: it searches its flank. Where its own pair
    reads anything at the first status, or with the option off, it starts as asked."""
    ctl = DefaultController()
    first = ctl.step(inputs(_both_pairs((17, 17), (0, 0)), t=0.0, mode=BESIDE))
    assert first.terms.reason.startswith("placed behind")
    out = [
        ctl.step(inputs(_both_pairs((0, 0), (0, 0)), t=0.2 * k, mode=BESIDE)) for k in range(1, 16)
    ]
    held = [c for c in out if c.terms.reason.startswith("placed behind")]
    assert len(held) == 10  # 2 s
    assert out[-1].terms.state is ControlState.LEADER_LOST
    assert out[-1].terms.reason.startswith("leader not in view of both sensors")
    late = ctl.step(inputs(_both_pairs((17, 17), (0, 0)), t=3.4, mode=BESIDE))
    assert not late.terms.reason.startswith("placed")  # looked at once
    for tel, config in (
        (_both_pairs((17, 17), (40, 0)), DefaultConfig()),  # one flank ray reads: its own
        (_both_pairs((17, 17), (0, 0)), DefaultConfig(start_in_other_place=False)),
    ):
        ctl = DefaultController(config)
        c = ctl.step(inputs(tel, mode=BESIDE))
        assert not c.terms.reason.startswith("placed") and c.notice is None


def test_default_switched_formation_does_not_start_on_what_is_not_the_leader():
    """Behind, then beside: the right-side pair reads a wall at 30 cm, steadily. It is
    a consistent pair, but not where both tracks carry the leader (47 cm ahead): no
    estimate starts on it, nothing moves, and the warning says what to do."""
    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 5)
    cmds = run_pairs(ctl, [(30, 30)] * 8, mode=BESIDE, t0=1.0)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in cmds)
    assert all(c.terms.state is ControlState.LEADER_LOST for c in cmds)
    assert all(c.leader_speed_scale == 0.0 for c in cmds)
    assert "the rangers read 30/30 cm, not the leader" in cmds[-1].terms.reason
    assert "then select beside again" in cmds[-1].terms.reason
    notices = [c.notice for c in cmds if c.notice]
    assert len(notices) == 1  # said once (the first words: out of reach, or not the leader)
    # Placed by hand and selected again (the loop resets the controller): it starts.
    ctl.reset()
    again = run_pairs(ctl, [(17, 17)] * 4, mode=BESIDE, t0=3.0)
    assert again[-1].terms.state is not ControlState.LEADER_LOST


def test_default_switched_back_says_so_when_the_leader_is_not_where_it_was():
    """Switched back to behind with the leader in view by the tracks, but the rays read
    nothing (the leader was carried away): after the search's time it says so, once,
    and holds; it never turns or drives. (The move to beside is off: on it, the
    follower would have turned away before the switch back.)"""
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    run_pairs(ctl, [(17, 17)] * 5)
    run_pairs(ctl, [(0, 0)] * 3, mode=BESIDE, t0=1.0)
    cmds = run_pairs(ctl, [(0, 0)] * 30, t0=1.6)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in cmds)
    assert "waiting for both rays" in cmds[0].terms.reason
    notices = [c.notice for c in cmds if c.notice]
    assert notices == [
        "switched formation: the rays do not find the leader where it was: place this"
        " follower behind it, then select behind again (the leader is held)"
    ]


def test_default_switching_back_and_forth_before_a_lock_keeps_the_leader():
    """behind → beside → behind → beside, a step each, no lock in between: the first fix
    is carried through every switch; back behind, the follower locks on. (With the
    move to the new place off: its subject is what a switch carries.)"""
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    run_pairs(ctl, [(17, 17)] * 5)
    run_pairs(ctl, [(0, 0)], mode=BESIDE, t0=1.0)
    run_pairs(ctl, [(0, 0)], t0=1.2)  # behind, nothing read yet
    last = run_pairs(ctl, [(0, 30)], mode=BESIDE, t0=1.4)[-1]
    assert (last.speed_pct, last.rotation_pct) == (0, 0)
    assert "the leader is ahead (47 cm" in last.terms.reason
    back = run_pairs(ctl, [(17, 17)] * 4, t0=1.6)
    assert back[-1].terms.state is not ControlState.LEADER_LOST


def test_default_switched_back_turns_toward_where_both_tracks_carry_the_leader():
    """Locked on behind, switched to beside, the follower turned 48° right (its azimuth
    counts it), switched back: both tracks carry the last fix, so it turns left,
    toward the leader, stops turning once a turn would no longer help, and locks on."""
    ctl = DefaultController()
    t = 0.0
    for _ in range(5):
        ctl.step(inputs(turned_status(17, 17, BEHIND, 0.0), t=t))
        t += 0.2
    for k in range(9):
        ctl.step(inputs(turned_status(0, 0, BESIDE, -6.0 * k), t=t, mode=BESIDE))
        t += 0.2
    azimuth, turns = -48.0, []
    for _ in range(40):
        seen = (17, 17) if abs(azimuth) <= 12 else (0, 0)  # both rays on the plate
        cmd = ctl.step(inputs(turned_status(*seen, BEHIND, azimuth), t=t))
        if cmd.terms.state is not ControlState.LEADER_LOST:
            break
        turns.append(cmd.rotation_pct)
        azimuth += 4.0 * (cmd.rotation_pct > 0) - 4.0 * (cmd.rotation_pct < 0)
        t += 0.2
    assert turns[0] == ctl.config.search_rotation_pct  # left, toward the leader
    assert all(r >= 0 for r in turns)  # never away from it
    assert cmd.terms.state is not ControlState.LEADER_LOST, "it must lock on again"
    assert abs(azimuth) <= 12


def test_default_never_drives_without_ever_seeing_the_leader():
    cmds = run_pairs(DefaultController(), [(90, 90)] * 5, leader=(60, 0))
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in cmds)
    assert all(c.terms.state is ControlState.LEADER_LOST for c in cmds)


def test_default_asks_the_leader_to_slow_when_lagging():
    near = run_pairs(DefaultController(), [(17, 17)] * 5, leader=(50, 0))
    far = run_pairs(DefaultController(), [(17, 17)] * 3 + [(28, 28)] * 6, leader=(50, 0))
    assert near[-1].leader_speed_scale == 1.0
    # Moderate by design (benchmark: the leader must keep >= 90 % of its path):
    # a growing lag slows the leader clearly, but never below min_leader_scale.
    floor = DefaultConfig().min_leader_scale
    assert floor <= far[-1].leader_speed_scale < 1.0 - 0.4 * (1.0 - floor)


def test_beside_a_side_gap_error_does_not_slow_the_leader():
    """Beside, the side gap closes only while the pair drives (the follower heads in), so
    it must not slow the leader: that held a stop-and-go leader to 70 % while the gap
    stayed 4 cm short (robustness draw 57). Behind, the same error is a lag and does.
    Beside, the speed band (``beside_speed_margin_pct``) is left off here: heading in at
    7° on readings that never move, the follower is held at 75 % and its dead-reckoned
    slip grows, and that slows the leader by the slip's own rule (to 0.995), not the gap's."""
    ctl = DefaultController(DefaultConfig(beside_speed_margin_pct=None))
    beside = run_pairs(ctl, [(17, 17)] * 3 + [(23, 23)] * 6, mode=BESIDE, leader=(50, 0))
    last = beside[-1]
    assert last.terms.gap_cm > 20.0
    # The controller's own slow-down rule, asked at its last step's estimate: of the slip
    # (beside, the speed channel's error) it gave what it sent; of the gap it would not.
    psi_rad = math.radians(last.terms.relative_heading_deg)
    slip_cm = last.terms.distance.error
    assert last.leader_speed_scale == ctl._leader_scale(slip_cm, psi_rad) > 0.99
    gap_error_cm = last.terms.gap_cm - ctl.config.reference_gap_cm
    assert ctl._leader_scale(gap_error_cm, psi_rad) < 0.95
    behind = run_pairs(DefaultController(), [(17, 17)] * 3 + [(23, 23)] * 6, leader=(50, 0))
    assert behind[-1].leader_speed_scale < 1.0


def test_default_stops_on_stale_or_missing_status():
    ctl = DefaultController()
    assert ctl.step(inputs(None)).terms.state is ControlState.STOPPED
    stale = ctl.step(inputs(status(17, 17), age=0.8, leader=(50, 0)))
    assert (stale.speed_pct, stale.rotation_pct) == (0, 0)
    assert stale.terms.state is ControlState.STOPPED and "old" in stale.terms.reason


def test_make_controller_by_name():
    assert make_controller("thesis").name == "thesis"
    assert isinstance(make_controller("default", DefaultConfig()), DefaultController)
    with pytest.raises(ValueError, match=r"'pid'.*thesis, default"):
        make_controller("pid")


# --------------------------------------------------------------------------
# a tiny closed loop: unicycles, two ideal rays, lagged wheels, 5 Hz
# --------------------------------------------------------------------------

CM_S_PER_PCT, RAD_S_PER_PCT = 0.30, 2 * 0.30 / 0.22 / 100
LENGTH_CM, WIDTH_CM, SPACING_CM = 30.0, 25.0, 14.0


class Unicycle:
    """A robot whose wheels follow the command with a first-order 0.3 s lag."""

    def __init__(self, x_cm: float, y_cm: float) -> None:
        self.x, self.y, self.th = x_cm, y_cm, 0.0
        self.v = self.w = 0.0
        self.cmd = (0, 0)

    def advance(self, dt_s: float) -> None:
        a = 1 - math.exp(-dt_s / 0.3)
        self.v += a * (self.cmd[0] - self.v)
        self.w += a * (self.cmd[1] - self.w)
        w = self.w * RAD_S_PER_PCT
        mid = self.th + w * dt_s / 2
        self.x += self.v * CM_S_PER_PCT * math.cos(mid) * dt_s
        self.y += self.v * CM_S_PER_PCT * math.sin(mid) * dt_s
        self.th += w * dt_s

    def world(self, px: float, py: float) -> tuple[float, float]:
        c, s = math.cos(self.th), math.sin(self.th)
        return self.x + c * px - s * py, self.y + s * px + c * py

    def turn(self, dx: float, dy: float) -> tuple[float, float]:
        c, s = math.cos(self.th), math.sin(self.th)
        return c * dx - s * dy, s * dx + c * dy


def true_range(f: Unicycle, lead: Unicycle, ray, face) -> float | None:
    """Where a follower ray meets the leader's face segment (None: it misses)."""
    (ox, oy), (dx, dy) = f.world(*ray[0]), f.turn(*ray[1])
    (cx, cy), (tx, ty) = lead.world(*face[0]), lead.turn(*face[1])
    den = dx * ty - dy * tx
    ex, ey = cx - ox, cy - oy
    rng, along = (ex * ty - ey * tx) / den, (ex * dy - ey * dx) / den
    return rng if rng > 0 and abs(along) <= face[2] else None


def closed_loop(
    name: str, mode: FormationMode, course, seed: int = 1, calibrated: bool = True
) -> dict[str, float]:
    """A unicycle pair with unbiased rangers: what calibrated rangers read, so the loop
    says ``rangers_calibrated`` unless told otherwise."""
    rng = np.random.default_rng(seed)
    if mode is BEHIND:
        follower = Unicycle(-(LENGTH_CM + 17.0), 0.0)
        rays = [((LENGTH_CM / 2, y), (1, 0)) for y in (SPACING_CM / 2, -SPACING_CM / 2)]
        face = ((-LENGTH_CM / 2, 0.0), (0, 1), WIDTH_CM / 2)
    else:
        follower = Unicycle(0.0, WIDTH_CM + 17.0)
        rays = [((x, -WIDTH_CM / 2), (0, -1)) for x in (SPACING_CM / 2, -SPACING_CM / 2)]
        face = ((0.0, WIDTH_CM / 2), (1, 0), LENGTH_CM / 2)
    leader, ctl = Unicycle(0.0, 0.0), make_controller(name)
    dt, t, scale, errors, missed = 0.2, 0.0, 1.0, [], 0
    while t < course[-1][0]:
        v, r = next(c for c in reversed(course) if c[0] <= t + 1e-9)[1:]
        true = [true_range(follower, leader, ray, face) for ray in rays]
        seen = [90 if x is None else round(x + rng.normal(0, (x / 17) ** 2)) for x in true]
        if None in true:
            missed += 1
        else:
            errors.append(sum(true) / 2 - 17.0)
        leader.cmd = (round(v * scale), round(r * scale))
        tel = status(seen[0], seen[1], mode)
        step = FollowerInputs(t, dt, mode, tel, 0.05, True, leader.cmd, None, v)
        out = ctl.step(dataclasses.replace(step, rangers_calibrated=calibrated))
        scale = out.leader_speed_scale
        follower.cmd = (out.speed_pct, out.rotation_pct)
        for _ in range(10):
            leader.advance(dt / 10)
            follower.advance(dt / 10)
        t += dt
    return {"rms_gap_cm": float(np.sqrt(np.mean(np.square(errors)))), "missed": missed}


STRAIGHT_THEN_CURVE = [(0.0, 50, 0), (6.0, 50, 4), (24.0, 0, 0)]


@pytest.mark.parametrize("mode", [BEHIND, BESIDE])
def test_default_holds_17_cm_on_a_straight_then_gentle_curve(mode):
    result = closed_loop("default", mode, STRAIGHT_THEN_CURVE)
    assert result["rms_gap_cm"] < 2.0
    # Beside, estimating the flank pair's bias (a must on real rangers, whose gains
    # differ) costs a brief touch of the flank's front edge in the curve: 2 steps of
    # 120 with one ray past it, the other on it (measured); never a loss.
    assert result["missed"] <= (0 if mode is BEHIND else 2)


def test_behind_an_uncalibrated_prior_costs_unbiased_rangers_little():
    """The loop not told of a calibration takes the pair's bias as wide (two Sharps'
    own errors). On rangers with no bias that costs a little: measured, 4 steps of 120
    with one ray past the plate's edge (0 with the calibrated prior), the gap as held."""
    result = closed_loop("default", BEHIND, STRAIGHT_THEN_CURVE, calibrated=False)
    assert result["rms_gap_cm"] < 2.0
    assert result["missed"] <= 6


def test_thesis_holds_its_dead_band_on_a_straight_line():
    result = closed_loop("thesis", BEHIND, [(0.0, 50, 0), (20.0, 0, 0)])
    assert result["rms_gap_cm"] < 4.0  # within 15 < d < 19 plus ranger noise
    assert result["missed"] <= 2


@pytest.mark.parametrize(("blank", "sign"), [(0, -1), (1, +1)])
def test_backing_up_the_follower_asks_the_leader_to_re_centre_it_once_a_ray_leaves_the_plate(
    blank, sign
):
    """Backing up, a ray past the plate's edge tells which way the follower has drifted
    (bb, the left ray, off: the plate lies to its right). Ẏ = −ω_l·X: a leader turning
    away from that side (right, negative) swings the follower back under the plate."""
    ctl = DefaultController()
    on = run_pairs(ctl, [(17, 17)] * (ACQUIRE + 4), leader=(-30, 0))
    assert on[-1].leader_turn_add_pct == 0.0  # centred: nothing asked
    edge = (255, 17) if blank == 0 else (17, 255)
    t0 = 0.2 * len(on)
    off = run_pairs(ctl, [edge] * 4, leader=(-30, 0), t0=t0)
    assert all(c.terms.state is not ControlState.LEADER_LOST for c in off)
    add = off[-1].leader_turn_add_pct
    assert sign * add >= 1.0  # a whole percent at least: the governor truncates
    assert abs(add) <= ReverseGains().recentre_max_pct
    # Forward the follower steers itself back (its look-ahead law is stable): no request.
    fwd = DefaultController()
    run_pairs(fwd, [(17, 17)] * (ACQUIRE + 4), leader=(30, 0))
    ahead = run_pairs(fwd, [edge] * 4, leader=(30, 0), t0=t0)
    assert all(c.leader_turn_add_pct == 0.0 for c in ahead)
    beside = DefaultController()
    run_pairs(beside, [(17, 17)] * (ACQUIRE + 4), mode=BESIDE, leader=(-30, 0))
    side = run_pairs(beside, [edge] * 4, mode=BESIDE, leader=(-30, 0), t0=t0)
    assert all(c.leader_turn_add_pct == 0.0 for c in side)


def test_default_asks_the_leader_for_a_gentler_turn_only_when_backing_on_a_tight_arc():
    # The benchmark's reverse arc (r = 5 % at −30 %, R ≈ 66 cm) cannot be held with the
    # plate in view: ask for a turn scale so the arc is feasible; forward, never.
    ctl, scale, add, turns = DefaultController(), 1.0, 0.0, []
    for k in range(8 + ACQUIRE):  # as the loop does: the leader's turn is scaled by the last answer
        turns.append(round(5 * scale))
        added = math.trunc(add)  # …and carries the re-centring turn asked for, so marked
        step = inputs(status(17, 17), t=0.2 * k, leader=(-30, turns[-1] + added))
        cmd = ctl.step(dataclasses.replace(step, leader_turn_added_pct=added))
        scale, add = cmd.leader_turn_scale, cmd.leader_turn_add_pct
    assert 0.0 < scale < 1.0
    turns = turns[ACQUIRE:]  # the first steps gather readings: no answer yet
    assert turns[0] == 5 and set(turns[1:]) == {1}  # r = 1 % (R ≈ 3.3 m) is feasible, 2 % not
    fwd = run_pairs(DefaultController(), [(17, 17)] * 6, leader=(30, 5))
    assert all(c.leader_turn_scale == 1.0 for c in fwd)
    beside = run_pairs(DefaultController(), [(17, 17)] * 6, mode=BESIDE, leader=(-30, 5))
    assert all(c.leader_turn_scale == 1.0 for c in beside)
    straight = run_pairs(DefaultController(), [(17, 17)] * 6, leader=(-30, 0))
    assert all(c.leader_turn_scale == 1.0 for c in straight)


def test_default_never_initialises_from_one_spiked_reading():
    """Regression: one spike at the start (33 cm where 17 was true) initialised the
    estimate 45° off, and the follower held that wrong equilibrium for the whole run."""
    cmds = run_pairs(DefaultController(), [(33, 17)] + [(17, 17)] * 6, leader=(30, 0))
    assert cmds[0].terms.state is ControlState.LEADER_LOST  # not locked on the spike
    locked = [c for c in cmds if c.terms.relative_heading_deg is not None]
    assert locked and all(abs(c.terms.relative_heading_deg) < 3.0 for c in locked)
    assert all(abs(c.terms.gap_cm - 17.0) < 3.0 for c in locked)


def test_default_locks_past_one_spike_among_its_first_readings():
    """A spike in the middle of the first readings is left out rather than holding the
    lock back until it leaves the window (three more steps with the leader held), and
    the estimate starts from the agreeing pairs, not from the spike."""
    spiked = [(18, 19), (18, 19), (13, 19), (18, 20)]
    cmds = run_pairs(DefaultController(), spiked + [(18, 19)] * 2)
    first = next(k for k, c in enumerate(cmds) if c.terms.state is not ControlState.LEADER_LOST)
    assert first == 3  # the third agreeing pair, one step after the spike
    assert abs(cmds[first].terms.gap_cm - 18.5) < 1.0
    # Two disagreeing pairs among four are not "one spike": no lock yet.
    noisy = run_pairs(DefaultController(), [(18, 19), (30, 19), (18, 19), (13, 25)])
    assert all(c.terms.state is ControlState.LEADER_LOST for c in noisy)


def test_default_turns_toward_the_one_ray_that_sees_the_leader_before_it_locks():
    """A start a few cm to the side: one ray on the plate, the other past its edge."""
    left_only = run_pairs(DefaultController(), [(17, 255)] * 3)
    right_only = run_pairs(DefaultController(), [(255, 17)] * 3)
    assert all(c.speed_pct == 0 for c in left_only + right_only)
    assert left_only[-1].rotation_pct > 0 and right_only[-1].rotation_pct < 0


def test_a_pair_further_apart_than_the_plate_allows_is_one_ray_not_a_tilt():
    """Regression (robustness draw 130): started 12 cm behind and 5 cm to the side, one
    ray read the plate (12) and the other the leader's side wall (46). Taken as a pair,
    three of them started the estimate at 67° of tilt. No tilt puts both hits on a 25 cm
    plate 14 cm apart with |s2 − s1| > 18 cm: the nearer ray sees the leader, the other
    does not, and the follower searches toward the nearer ray. (Locked on, such a ray
    is read as past the plate's edge: test_estimation.)"""
    cmds = run_pairs(DefaultController(), [(12, 46)] * 6, leader=(30, 0))
    assert all(c.terms.state is ControlState.LEADER_LOST for c in cmds)
    # (12 cm is too near to turn: it backs off first, see the next test.) From 14 cm it
    # turns toward s1, left; the mirror image right.
    cmds = run_pairs(DefaultController(), [(14, 46)] * 6, leader=(30, 0))
    assert all(c.terms.state is ControlState.LEADER_LOST for c in cmds)
    assert all(c.speed_pct == 0 and c.rotation_pct > 0 for c in cmds)
    # Within the bound it is still a (tilted) pair.
    mirrored = run_pairs(DefaultController(), [(46, 14)] * 3)
    assert mirrored[-1].rotation_pct < 0
    tilted = run_pairs(DefaultController(), [(12, 29)] * 4)
    assert tilted[-1].terms.state is not ControlState.LEADER_LOST


def test_a_search_too_near_the_leaders_corner_backs_off_before_it_turns():
    """Regression (robustness seed 1, draw 76): started 11 cm off the leader's corner, only
    bb saw the leader, so the follower searched left, the guard vetoed the turn (aa read
    11 cm: the nose would swing into the leader), and the leader was held still for the
    whole run. Now it backs straight off, then turns once the front rangers read clear."""

    def tel(aa: int, bb: int) -> Telemetry:
        return dataclasses.replace(status(bb, 255), distances_cm=(aa, bb, 255, 0, 0, 0))

    ctl = DefaultController()
    near = [ctl.step(inputs(tel(11, 14), t=0.2 * k, leader=(30, 0))) for k in range(4)]
    assert all(c.speed_pct < 0 and c.rotation_pct == 0 for c in near)
    assert all("backing off" in c.terms.reason for c in near)
    assert all(c.leader_speed_scale == 0.0 for c in near)
    clear = [ctl.step(inputs(tel(16, 17), t=0.8 + 0.2 * k, leader=(30, 0))) for k in range(2)]
    assert clear[-1].speed_pct == 0 and clear[-1].rotation_pct > 0  # searching left again
    # Beside, the flank search is not affected by the front rangers.
    beside = DefaultController()
    side = [
        beside.step(
            inputs(
                dataclasses.replace(status(17, 255, BESIDE), distances_cm=(11, 0, 0, 17, 255, 0)),
                t=0.2 * k,
                mode=BESIDE,
            )
        )
        for k in range(3)
    ]
    assert side[-1].speed_pct == 0 and side[-1].rotation_pct != 0


def test_beside_only_the_first_follower_estimates_the_robots_unseen_curvature():
    """In a chain beside, a follower of a follower leaves the curvature states out (they
    compounded down the chain); the first follower, and every follower behind, keep them."""

    def filter_of(mode: FormationMode, head: tuple[int, int] | None):
        ctl = DefaultController()
        tel = status(17, 17, mode)
        ctl.step(
            FollowerInputs(0.0, 0.2, mode, tel, 0.05, True, (0, 0), None, 0, head_command=head)
        )
        return ctl._filter

    assert filter_of(BESIDE, None).noise.curvature_states
    assert not filter_of(BESIDE, (30, 0)).noise.curvature_states
    assert filter_of(BEHIND, (30, 0)).noise.curvature_states


def test_beside_squaring_up_to_a_leader_standing_still_does_not_drive_off():
    """The pair reads a 16° tilt (two uncalibrated Sharps 4 cm apart do) while the leader
    stands still. The follower turns to square up; its own turn swings the leader along
    its axis, and answered in full by the speed feed-forward that turn drove it 47 %
    backward (a varied plant then ended 31 cm off its place, stop and go)."""
    ctl = DefaultController()
    cmds = [
        ctl.step(
            FollowerInputs(
                k * 0.2, 0.2, BESIDE, status(15, 19, BESIDE), 0.05, True, (0, 0), None, 0
            )
        )
        for k in range(6)
    ]
    turning = [c for c in cmds if c.rotation_pct]
    assert len(turning) >= 3  # it squares up…
    assert all(abs(c.speed_pct) <= 12 for c in turning)  # …without driving off
    # Driving, the leader's own turn is still answered in full (the concentric circle).
    moving = run_pairs(DefaultController(), [(17, 17)] * 4, mode=BESIDE, leader=(40, 8))
    assert moving[-1].speed_pct < 40


def test_beside_a_follower_of_a_follower_feeds_forward_part_of_the_heads_speed():
    """A chain's follower takes a share of its speed feed-forward from the chain's head,
    the rest from its predecessor's command: fed its predecessor's command alone, each
    link added its own correction to the swing it was passed, and down a chain of 10
    beside the swings grew from 37→23 % (follower 1) to +76→−99 % (follower 7)."""
    share = DefaultConfig().chain_head_speed_share
    assert 0.0 < share < 1.0

    def speed(predecessor: tuple[int, int], head: tuple[int, int] | None) -> int:
        """Locked on behind a predecessor at 20 %; the last step's command is ``predecessor``."""
        ctl = DefaultController()
        out = None
        for k in range(6):
            sent = predecessor if k == 5 else (20, 0)
            tel = status(17, 17, BESIDE)
            out = ctl.step(
                FollowerInputs(
                    k * 0.2, 0.2, BESIDE, tel, 0.05, True, sent, None, 0, head_command=head
                )
            )
        assert out is not None and out.terms.state is ControlState.TRACKING
        return out.speed_pct

    # The pair (no head): the leader's command is the whole feed-forward.
    assert speed((60, 0), None) - speed((20, 0), None) == pytest.approx(40, abs=2)
    # A predecessor swinging 40 % above the head passes on only (1 − share) of it.
    swing = speed((60, 0), (20, 0)) - speed((20, 0), (20, 0))
    assert swing == pytest.approx((1 - share) * 40, abs=2)


def test_the_pair_bound_follows_from_the_face_and_the_spacing():
    # cos ψ = 14 / (25 − 2): |s2 − s1| = 14·tan ψ = 18.2 cm; beside 14 / 28: 24.2 cm.
    assert max_pair_difference_cm(behind_geometry(30, 25, 14, 17)) == pytest.approx(18.25, abs=0.01)
    assert max_pair_difference_cm(beside_geometry(30, 25, 14, 17)) == pytest.approx(24.25, abs=0.01)
    assert max_pair_difference_cm(behind_geometry(30, 15, 14, 17)) == 0.0  # plate ≤ spacing


def test_default_holds_still_while_it_acquires_after_a_search_and_drops_the_placed_prior():
    """One ray, then both: the search stops turning the moment both rays see the plate, so
    the readings that start the estimate are of one pose; and the follower, turned by the
    search, no longer sits as it was placed, so the "placed parallel" prior is not used:
    the estimate starts from the tilt the rays read (−8°), not pulled toward 0°."""
    ctl = DefaultController()
    searching = run_pairs(ctl, [(17, 255)] * 3)
    assert searching[-1].rotation_pct > 0
    tilted = (19, 17)  # s2 − s1 = −2 cm over 14 cm: −8.1°
    acquiring = run_pairs(ctl, [tilted] * 2, t0=0.6)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in acquiring)
    assert all("holding still" in c.terms.reason for c in acquiring)
    locked = run_pairs(ctl, [tilted] * 2, t0=1.0)
    assert locked[-1].terms.state is not ControlState.LEADER_LOST
    assert locked[-1].terms.relative_heading_deg < -6.0
    # Placed (no search first), the same tilt is split with the "placed parallel" prior.
    placed = run_pairs(DefaultController(), [tilted] * 5)
    assert placed[-1].terms.relative_heading_deg > locked[-1].terms.relative_heading_deg + 1.0


# ------------------------------------------------------------ losing and finding the leader


def test_default_searches_left_when_the_leader_drifted_left():
    ctl = DefaultController()
    cfg = ctl.config
    run_pairs(ctl, [(17, 17)] * 5, leader=(30, 0))
    run_pairs(ctl, [(17, 90)] * 2, leader=(30, 0), t0=1.0)  # the right ray leaves the plate
    gone = run_pairs(ctl, [(90, 90)] * 30, leader=(30, 0), t0=1.4)
    lost = [c for c in gone if c.terms.state is ControlState.LEADER_LOST]
    assert lost and all(c.speed_pct == 0 for c in lost)
    assert lost[0].rotation_pct == cfg.search_rotation_pct  # toward the left
    assert "searching left" in lost[0].terms.reason


def test_default_loses_the_leader_beside_and_stops():
    ctl = DefaultController()
    cfg = ctl.config
    tracking = run_pairs(ctl, [(17, 17)] * 8, mode=BESIDE, leader=(30, 0))
    assert tracking[-1].terms.state is not ControlState.LEADER_LOST
    assert tracking[-1].speed_pct > 0
    gone = run_pairs(ctl, [(90, 90)] * 10, mode=BESIDE, leader=(30, 0), t0=1.6)
    lost = [k for k, c in enumerate(gone) if c.terms.state is ControlState.LEADER_LOST]
    assert lost, "beside, a leader out of both side rangers must be declared lost"
    first = lost[0]
    # The last usable reading was at t = 1.4 s; the first step without one is t = 1.6 s.
    assert cfg.lost_after_s < 1.6 + first * 0.2 - 1.4 <= cfg.lost_after_s + 0.2 + 1e-9
    assert all(c.speed_pct == 0 and c.leader_speed_scale == 0.0 for c in gone[first:])


def test_default_declares_an_estimate_too_uncertain_to_drive_on_lost():
    """The same readings, two sigma limits: past the limit the follower stops."""
    pairs = [(17, 17)] * 6
    strict = DefaultController(DefaultConfig(lost_gap_sigma_cm=0.05))
    cmds = run_pairs(strict, pairs, leader=(30, 0))
    assert cmds[-1].terms.state is ControlState.LEADER_LOST
    assert "estimate too uncertain" in cmds[-1].terms.reason and cmds[-1].speed_pct == 0
    normal = run_pairs(DefaultController(), pairs, leader=(30, 0))
    assert normal[-1].terms.state is not ControlState.LEADER_LOST


def test_default_reacquires_only_after_reacquire_steps_good_pairs():
    """After a loss the estimate restarts from ``reacquire_steps`` consecutive valid pairs
    (at least ``init_readings``, which alone governs with the defaults: 3 ≥ 2)."""
    cfg = DefaultConfig(reacquire_steps=5)
    ctl = DefaultController(cfg)
    run_pairs(ctl, [(17, 17)] * 5)
    gone = run_pairs(ctl, [(90, 90)] * 6, t0=1.0)
    assert gone[-1].terms.state is ControlState.LEADER_LOST
    back = run_pairs(ctl, [(17, 17)] * cfg.reacquire_steps, t0=2.2)
    assert all(c.terms.state is ControlState.LEADER_LOST for c in back[:-1])
    assert back[-1].terms.state is not ControlState.LEADER_LOST


def test_a_follower_of_a_follower_takes_the_direction_of_travel_from_the_head() -> None:
    """Beside, 3 cm too far out: the follower heads in, the way the formation travels.
    Its predecessor backs off for a moment (a follower correcting), the head drives on."""

    def rotation(predecessor: tuple[int, int], head: tuple[int, int] | None) -> int:
        ctl = DefaultController()
        cmd = None
        for k in range(6):
            cmd = ctl.step(
                FollowerInputs(
                    k * 0.2, 0.2, BESIDE, status(20, 20, BESIDE), 0.05, True, predecessor,
                    None, predecessor[0], head_command=head,
                )
            )  # fmt: skip
        return cmd.rotation_pct

    forward = rotation((40, 0), None)
    assert forward != 0
    assert (rotation((-30, 0), (40, 0)) > 0) == (forward > 0)  # the head drives forward
    assert (rotation((-30, 0), None) > 0) != (forward > 0)  # its predecessor is the head


def test_an_estimate_whose_rays_miss_the_leader_never_floors_the_throttle() -> None:
    """At a predicted pose where both rays would miss the leader's face, the range they
    would read is undefined: the gap comes from the pose, never as infinity (which the
    speed PI turned into 100 % forward, toward a leader 7 cm away)."""
    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 4)  # locked on, the leader 17 cm ahead and square
    assert ctl._filter is not None
    # The pose predicted a moment ahead (for the wheels' lag) puts both rays past the
    # face's edges, as a chain's follower saw with its estimate turned 28°: no range
    # there (the estimate now, checked first, still has the face in view).
    flt = ctl._filter
    face_range = flt.gap_cm
    flt.gap_cm = lambda state=None: face_range() if state is None else math.inf
    cmd = ctl.step(inputs(status(17, 17), t=0.8))
    assert cmd.terms.gap_cm is not None and math.isfinite(cmd.terms.gap_cm)
    assert abs(cmd.speed_pct) <= 15


def test_the_pair_bias_prior_follows_the_rangers_calibration():
    """Calibrated rangers read alike at the reference gap: a tight prior on the pair's
    differential bias. Uncalibrated, two Sharps' own errors read up to 3 cm apart, and
    the tight prior took that false tilt for the heading (robustness sweep, world
    plants: worst RMS gap 4.79 cm behind, backing up on it)."""

    def bias_sigma(mode, calibrated):
        ctl = DefaultController()
        tel = status(17, 17, mode)
        ctl.step(dataclasses.replace(inputs(tel, mode=mode), rangers_calibrated=calibrated))
        return ctl._filter.noise.pair_bias_sigma_cm

    config = DefaultConfig()
    assert bias_sigma(BEHIND, True) == config.noise.pair_bias_sigma_cm == 0.5
    assert bias_sigma(BEHIND, False) == config.uncalibrated_noise.pair_bias_sigma_cm == 2.0
    # beside, the flank pair: calibrated as tight as behind; uncalibrated its own, which
    # is narrower than behind's (a wider one let the bias soak up the edges' corrections)
    assert bias_sigma(BESIDE, True) == config.calibrated_beside_noise.pair_bias_sigma_cm == 0.5
    assert bias_sigma(BESIDE, False) == config.beside_noise.pair_bias_sigma_cm == 1.0


def test_default_switched_formation_moves_to_the_new_place_or_says_why_not():
    """Locked on behind, switched to beside: the follower starts the move to the leader's
    left (a left turn on the spot, the leader held, the guard's blind timers off for
    it); a plan whose path would not keep the bodies clear is refused, and the
    warning says so, once."""
    from emir_console.controllers.transition import MoveConfig

    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 5)
    cmds = run_pairs(ctl, [(0, 0)] * 3, mode=BESIDE, t0=1.0)
    assert all((c.speed_pct, c.rotation_pct) == (0, 15) for c in cmds)
    assert all(c.moving_to_place and c.leader_speed_scale == 0.0 for c in cmds)
    assert not any(c.notice for c in cmds)
    wary = DefaultController(DefaultConfig(move=MoveConfig(clearance_cm=40.0)))
    run_pairs(wary, [(17, 17)] * 5)
    cmds = run_pairs(wary, [(0, 0)] * 3, mode=BESIDE, t0=1.0)
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in cmds)
    assert not any(c.moving_to_place for c in cmds)
    notices = [c.notice for c in cmds if c.notice]
    assert notices == [
        "switched formation: the leader is ahead (47 cm centre to centre), no path on its"
        " left keeps clear of it: place this follower on its left, then select beside"
        " again (the leader is held)"
    ]


@pytest.mark.parametrize("mode", [BEHIND, BESIDE])
def test_default_after_a_move_one_ray_on_the_leader_turns_toward_it(mode):
    """After a move to the new place, one ray of the new pair reading the leader near
    and its partner nothing: the follower turns toward the seeing ray (behind, the left
    ray → left; beside, the front ray → left, swinging the pair's boresight forward),
    and only then: before a move, far, or both rays, it does not."""
    ctl = DefaultController()
    ctl._mode = mode
    side = ctl._one_ray_after_move
    assert side(status(30, 0, mode)) == 0.0  # no move made
    ctl._moved = True
    assert side(status(30, 0, mode)) == 1.0
    assert side(status(0, 30, mode)) == -1.0
    assert side(status(30, 30, mode)) == 0.0
    assert side(status(60, 0, mode)) == 0.0  # beyond switch_move_near_cm: not the leader
    ctl._move_refused = True
    assert side(status(30, 0, mode)) == 0.0  # no move was made: refused


def test_default_after_a_switch_a_pair_must_read_the_leaders_tilt_too():
    """After a switch, a start pair must fit where both tracks carry the leader ray by
    ray, and in the difference of the two: a ray just past the flank's end reads the
    corner or beyond, 14 cm from its partner, each within the fit (``switch.py --seed
    1``, draw 21 locked on at 56° of tilt and drove off the face)."""
    ctl = DefaultController()
    ctl._mode = BESIDE
    ctl._filter = LeaderPoseFilter(ctl.config.geometry(BESIDE))
    ctl._switch_fix = (ctl._filter.geometry.reference, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    fits = ctl._fits_switch_fix
    assert fits(17, 17, 0.0) and fits(19, 23, 0.0)  # within 10 cm each, tilt 4 cm
    assert not fits(17, 27, 0.0)  # each within 10 cm; a tilt of 10 cm is not the leader
    assert not fits(30, 30, 0.0)  # 13 cm off: not where the leader is


def test_default_says_so_when_it_finds_the_leader_after_telling_the_operator_to_place_it():
    """Switched back to behind, the rays read nothing for longer than the search: the
    warning says to place the follower. Then the leader shows where it was, and the
    follower locks on: it says so, once, as news (not a warning)."""
    ctl = DefaultController(DefaultConfig(move_after_switch=False))
    run_pairs(ctl, [(17, 17)] * 5)
    run_pairs(ctl, [(0, 0)] * 3, mode=BESIDE, t0=1.0)
    waiting = run_pairs(ctl, [(0, 0)] * 30, t0=1.6)
    assert [c.notice_level for c in waiting if c.notice] == ["warning"]
    found = run_pairs(ctl, [(17, 17)] * 6, t0=7.6)
    assert found[-1].terms.state is not ControlState.LEADER_LOST
    news = [(c.notice, c.notice_level) for c in found if c.notice]
    assert news == [
        ("found the leader after all and follows it (behind): no need to place it", "info")
    ]
    # Lost and found again later, as any follower is: that is no news.
    again = run_pairs(ctl, [(0, 0)] * 10 + [(17, 17)] * 6, t0=8.8)
    assert again[-1].terms.state is not ControlState.LEADER_LOST
    assert not any(c.notice for c in again)


def test_default_a_switch_gives_a_pair_a_guide_on_the_side_pair_until_a_stale_status():
    """Switched from behind to beside, a pair's follower gets the move's guide: a filter
    on the right-side pair and the leader's rear plate, seeded with the behind fix. A
    stale status drops it (the tracks may have missed motion). A chain's follower
    (another one behind it) does not move, and gets none."""
    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 5)
    behind_fix = ctl._filter.state
    run_pairs(ctl, [(0, 0)], mode=BESIDE, t0=1.0)
    guide = ctl._guide
    assert guide is not None and guide.geometry.rays == ctl.config.geometry(BESIDE).rays
    assert guide.geometry.surface.center_x_cm < 0  # the leader's rear plate
    assert guide.state == pytest.approx(behind_fix, abs=0.5)  # carried one step
    stale = inputs(status(0, 0, BESIDE), t=1.2, mode=BESIDE, age=1.0)
    assert ctl.step(stale).speed_pct == 0
    assert ctl._guide is None
    chain = DefaultController()
    for k in range(5):
        step = inputs(status(17, 17), t=0.2 * k)
        chain.step(dataclasses.replace(step, successors=1))
    chain.step(dataclasses.replace(inputs(status(0, 0, BESIDE), t=1.0, mode=BESIDE), successors=1))
    assert chain._guide is None


@pytest.mark.parametrize("floor_deg", [2.0, None])
def test_default_at_the_lock_after_a_switch_the_guides_heading_is_a_prior(floor_deg):
    """Behind, beside for a step (the guide seeded), behind again: the pair reads a 2 cm
    tilt (8° by itself). With the guide's heading as the lock's prior (at least 2°),
    the new estimate holds near the guide's 0° and puts the tilt in the pair's bias;
    without it, 8°. (An uncalibrated flank pair reads up to 15° of false tilt.)"""
    ctl = DefaultController(DefaultConfig(move_heading_prior_min_deg=floor_deg))
    run_pairs(ctl, [(17, 17)] * 5)
    run_pairs(ctl, [(0, 0)], mode=BESIDE, t0=1.0)
    back = run_pairs(ctl, [(17, 19)] * 6, t0=1.2)
    assert back[-1].terms.state is ControlState.TRACKING and ctl._guide is None
    psi_deg = math.degrees(ctl._filter.state[2])
    if floor_deg is None:
        assert psi_deg == pytest.approx(8.1, abs=0.5)
    else:
        assert abs(psi_deg) < 1.5


def test_default_mid_move_one_reading_under_10_cm_is_not_enough_to_leave_the_move():
    """Mid-move (behind → beside, turning out on the spot), one reading under 10 cm on
    the new pair is as likely a spike (a quarter of a Sharp's spikes read 7–10 cm): the
    move goes on. Two in a row open the gap."""
    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 5)
    cmds = run_pairs(ctl, [(0, 0), (8, 0), (0, 0), (8, 0), (8, 0)], mode=BESIDE, t0=1.0)
    assert [c.terms.state for c in cmds[:4]] == [ControlState.MOVING] * 4
    assert all((c.speed_pct, c.rotation_pct) == (0, 15) for c in cmds[:4])
    assert cmds[4].terms.state is ControlState.CORRECTING
    assert cmds[4].terms.reason == "leader nearer than 10 cm: opening the gap"
    cfg = ctl.config
    assert (cmds[4].speed_pct, cmds[4].rotation_pct) == (
        cfg.escape_speed_pct,
        cfg.escape_rotation_pct,
    )


def locked_beside(leader=(0, 0)):
    """A default controller locked on beside at 17/17 cm, the leader sent ``leader``."""
    ctl = DefaultController()
    run_pairs(ctl, [(17, 17)] * 6, mode=BESIDE, leader=leader)
    return ctl


def test_default_beside_a_standing_leader_with_the_nose_in_backs_out():
    """Locked on beside, the leader sent nothing, the front ranger within 11 cm and 2 cm
    nearer than the rear, the rear within 12 (two steps running): the nose is on the
    leader and the tail too near to square up. The law asked to creep forward and square
    up, both vetoed by the guard (robustness seed 3, draw 225 stood 10 s); it backs out
    straight, the leader waiting, while squaring up stays vetoed (the rear within 12 cm)
    and the nose nearer."""
    backing = (-DefaultConfig().escape_speed_pct, 0)
    reason = "nose on the leader, standing beside: backing out"

    ctl = locked_beside()
    cmds = run_pairs(ctl, [(9, 11), (9, 11), (10, 11), (11, 12), (12, 13)], mode=BESIDE, t0=1.2)
    assert cmds[0].terms.reason.startswith("gap ")  # one such reading may be a spike
    for cmd in cmds[1:4]:
        assert (cmd.speed_pct, cmd.rotation_pct) == backing
        assert cmd.terms.reason == reason and cmd.leader_speed_scale == 0.0
    assert cmds[4].terms.reason != reason  # the rear over 12 cm: free to square up

    ctl = locked_beside()
    cmds = run_pairs(ctl, [(9, 11)] * 24, mode=BESIDE, t0=1.2)
    out = [c.terms.reason == reason for c in cmds]
    # At most 4 s (ff may see a wall), and not again until the readings say otherwise.
    assert out[1:22] == [True] * 21 and not any(out[22:])
    cmds = run_pairs(ctl, [(13, 13), (9, 11), (9, 11)], mode=BESIDE, t0=6.0)
    assert [c.terms.reason == reason for c in cmds] == [False, False, True]

    for pairs, leader in [
        ([(8, 8)] * 2, (0, 0)),  # square: backing would slide it along its leader
        ([(9, 0)] * 2, (0, 0)),  # the tail free: squaring up is the guard's to allow
        ([(11, 9)] * 2, (0, 0)),  # the tail in
        ([(9, 11)] * 2, (20, 0)),  # the leader moving: the law heads out as it goes
    ]:
        ctl = locked_beside(leader)
        cmds = run_pairs(ctl, pairs, mode=BESIDE, leader=leader, t0=1.2)
        assert all(c.terms.reason != reason for c in cmds), (pairs, leader)


def test_default_beside_a_standing_leader_with_the_nose_in_the_fold_back_zone_turns_it_out():
    """Locked on beside, the leader sent nothing, the front ranger at 12 cm (the guard's
    fold-back latch: the leader's guard holds the leader for it) and 4 cm nearer than the
    rear, the rear clear: when the law has not squared up within 1 s (an uncalibrated
    pair's false tilt tells its estimate the nose is square; both robots stood 3–7 s on
    fresh sweeps), the nose turns out on the spot, the leader waiting; cleared, it stands
    with the leader let go until the leader moves (at most 1 s), then the law again."""
    cfg = DefaultConfig()
    turning = "nose on the leader, standing beside: turning it out"
    waiting = "nose turned out, standing beside: waiting for the leader to move"

    ctl = locked_beside()
    cmds = run_pairs(ctl, [(12, 16)] * 8 + [(14, 16)] * 7, mode=BESIDE, t0=1.2)
    reasons = [c.terms.reason for c in cmds]
    assert all(r.startswith("gap ") for r in reasons[:5])  # the law's own 1 s first
    for cmd in cmds[5:8]:
        assert (cmd.speed_pct, cmd.rotation_pct) == (0, cfg.nose_square_pct) > (0, 0)
        assert cmd.terms.reason == turning and cmd.leader_speed_scale == 0.0
    assert reasons[8:13] == [waiting] * 5  # the front over 13 cm: the leader let go
    assert all((c.speed_pct, c.rotation_pct) == (0, 0) for c in cmds[8:13])
    assert all(c.leader_speed_scale == 1.0 for c in cmds[8:13])
    assert reasons[13].startswith("gap ")  # 1 s on: the law's again

    ctl = locked_beside()
    cmds = run_pairs(ctl, [(12, 16)] * 40, mode=BESIDE, t0=1.2)
    turned = [c.terms.reason == turning for c in cmds]
    # At most 4 s, and not again until the readings say otherwise.
    assert turned[5:26] == [True] * 21 and not any(turned[26:])

    for pairs, leader in [
        ([(12, 13)] * 8, (0, 0)),  # square within 2 cm: the law's to square up
        ([(12, 0)] * 8, (0, 0)),  # the tail off the leader: one ranger, a search's
        ([(12, 16)] * 8, (20, 0)),  # the leader moving: the law heads out as it goes
        ([(14, 18)] * 8, (0, 0)),  # the nose past the fold-back zone
    ]:
        ctl = locked_beside(leader)
        cmds = run_pairs(ctl, pairs, mode=BESIDE, leader=leader, t0=1.2)
        assert all(c.terms.reason not in (turning, waiting) for c in cmds), (pairs, leader)


def test_beside_a_heading_loop_that_swings_is_detuned_until_it_settles() -> None:
    """The detune counts sign changes of the heading error after a peak past
    ``swing_deg``, driving forward: a wobble below that, a single transient, or swings
    while backing up leave the gains alone; ``swing_count`` swings within the window cut
    them by ``swing_cut`` (to ``swing_floor`` at most), and once the swings stop they
    grow back whole."""
    ctl = DefaultController()
    cfg = ctl.config
    t = 0.0

    def feed(errors_deg, blend=1.0, dt_s=0.2):
        nonlocal t
        for e in errors_deg:
            ctl._watch_swings(e, t, dt_s, blend)
            t += dt_s

    def halves(n):  # n half-periods of ±20°, 0.6 s each
        return [20.0 if k % 2 == 0 else -20.0 for k in range(n) for _ in range(3)]

    quiet = [1.0] * int(cfg.swing_window_s / 0.2 + 2)
    feed([8.0, -8.0] * 20)  # a wobble under the threshold
    feed([25.0, 10.0, -2.0, -1.0, 0.5])  # one transient: a single swing
    feed(quiet)
    feed(halves(cfg.swing_count + 4), blend=-1.0)  # backing up: not counted
    feed(quiet)
    feed(halves(cfg.swing_count))  # one sign change short (it ends at −20°)
    assert ctl._detune == 1.0
    feed([20.0] * 3)  # the next sign change
    assert ctl._detune == pytest.approx(cfg.swing_cut)
    feed(halves(cfg.swing_count * 4))
    assert ctl._detune == pytest.approx(cfg.swing_floor)
    feed([1.0] * int((cfg.swing_window_s + cfg.swing_recover_s) / 0.2 + 1))
    assert ctl._detune == 1.0

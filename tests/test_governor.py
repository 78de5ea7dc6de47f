"""The formation governor: the leader's command shaped to the envelope (controllers/governor.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from emir_console.controllers.governor import (
    FollowerState,
    Governor,
    GovernorConfig,
    behind_max_rotation_pct,
    behind_min_radius_cm,
    beside_rotation_bounds,
)
from emir_console.formation import FormationMode

BEHIND, BESIDE, OFF = FormationMode.BEHIND, FormationMode.BESIDE, FormationMode.OFF
BLUE = [FollowerState("blue")]


def settle(gov: Governor, command, mode=BEHIND, followers=BLUE, steps=30):
    """Hold ``command`` long enough for the ramps; return the last result."""
    result = None
    for _ in range(steps):
        result = gov.step(command, 0.2, mode, followers)
    return result


def test_the_smallest_behind_radius_comes_from_the_geometry() -> None:
    """formation-envelope.md: 0.49 m with no margin, ~0.72 m clear of fold-back (12 cm,
    2 cm from the edges), ~1.1 m at 14 cm; this project's default asks 15 cm (two cm
    clear of the guard's slow zone, which starts below 13): ~1.67 m."""
    cfg = GovernorConfig()
    no_margin = dataclasses.replace(cfg, behind_min_ray_cm=0.0, behind_edge_margin_cm=0.0)
    at_12 = dataclasses.replace(cfg, behind_min_ray_cm=12.0)
    at_14 = dataclasses.replace(cfg, behind_min_ray_cm=14.0)
    assert behind_min_radius_cm(no_margin) == pytest.approx(49, abs=2)
    assert behind_min_radius_cm(at_12) == pytest.approx(74, abs=4)
    assert behind_min_radius_cm(at_14) == pytest.approx(110, abs=6)
    at_13 = dataclasses.replace(cfg, behind_min_ray_cm=13.0)
    assert behind_min_radius_cm(at_12) < behind_min_radius_cm(at_13) < behind_min_radius_cm(cfg)
    at_15 = dataclasses.replace(cfg, behind_min_ray_cm=15.0)
    assert behind_min_radius_cm(at_14) < behind_min_radius_cm(cfg)
    assert behind_min_radius_cm(cfg) == behind_min_radius_cm(at_15)
    assert behind_min_radius_cm(at_15) == pytest.approx(167, abs=8)
    # a narrower plate keeps the rays on it only on a gentler turn
    narrow = dataclasses.replace(cfg, robot_width_cm=21.0)
    assert behind_min_radius_cm(narrow) > behind_min_radius_cm(cfg)


def test_behind_the_turn_is_held_to_the_curvature_limit() -> None:
    cfg = GovernorConfig()
    limit = behind_max_rotation_pct(40, cfg)
    assert 2.2 < limit < 3.0  # R ≥ ~1.67 m at v 40 %
    result = settle(Governor(cfg), (40, 10))
    assert result.speed_pct == 40 and result.rotation_pct == math.trunc(limit)
    assert "turn" in result.kinds and "R ≥" in result.message
    # a gentle turn inside the envelope passes untouched
    gentle = settle(Governor(cfg), (40, 2))
    assert (gentle.speed_pct, gentle.rotation_pct) == (40, 2) and not gentle.notes
    # it scales with speed: faster, the same radius allows more turn
    assert settle(Governor(cfg), (60, 10)).rotation_pct > result.rotation_pct


def test_a_spin_behind_is_refused_with_a_message() -> None:
    result = settle(Governor(), (0, 10))
    assert (result.speed_pct, result.rotation_pct) == (0, 0)
    assert "spin refused behind" in result.message


def test_beside_the_outer_follower_limits_a_turn_away_and_the_inner_one_a_turn_toward() -> None:
    cfg = GovernorConfig()
    d_cm = cfg.robot_width_cm + cfg.reference_gap_cm
    lo, hi = beside_rotation_bounds(60, 1, cfg)
    # turning right (away from the follower on the left): it rides 0.42 m outside, at
    # most beside_follower_extra_pct above the leader (and under the absolute cap)
    outer_pct = min(cfg.beside_follower_max_pct, 60 + cfg.beside_follower_extra_pct)
    assert -lo * cfg.rad_s_per_pct * d_cm == pytest.approx((outer_pct - 60) * cfg.cm_s_per_pct)
    # turning left, toward it, it keeps its share of the leader's speed
    inner = (1 - cfg.beside_follower_min_share) * 60 * cfg.cm_s_per_pct
    assert hi * cfg.rad_s_per_pct * d_cm == pytest.approx(inner)
    # two followers: the outermost is twice as far out, the bounds halve
    lo2, hi2 = beside_rotation_bounds(60, 2, cfg)
    assert lo2 == pytest.approx(lo / 2) and hi2 == pytest.approx(hi / 2)
    away = settle(Governor(cfg), (60, -30), mode=BESIDE)
    assert away.rotation_pct == math.trunc(lo) and "turn held" in away.message
    # near the cap there is no speed left for the outside: no turn away at all
    assert beside_rotation_bounds(cfg.beside_follower_max_pct, 1, cfg)[0] == 0.0
    assert settle(Governor(cfg), (0, 10), mode=BESIDE).rotation_pct == 0


def test_with_the_formation_off_nothing_is_shaped() -> None:
    gov = Governor()
    for command in [(0, 100), (100, 0), (-100, 50)]:
        result = gov.step(command, 0.2, OFF, ())
        assert (result.speed_pct, result.rotation_pct) == command and not result.notes


def test_speed_is_capped_and_rises_at_a_bounded_rate_but_falls_at_once() -> None:
    cfg = GovernorConfig(speed_rise_pct_per_s=50.0, leader_speed_max_pct=80.0)
    gov = Governor(cfg)
    speeds = [gov.step((100, 0), 0.2, BEHIND, BLUE).speed_pct for _ in range(10)]
    assert speeds[:4] == [10, 20, 30, 40] and speeds[-1] == 80
    assert "speed held to +80 %" in gov.step((100, 0), 0.2, BEHIND, BLUE).message
    assert gov.step((0, 0), 0.2, BEHIND, BLUE).speed_pct == 0  # a stop is never delayed
    # a reverse goes through zero and rises again
    gov.step((40, 0), 0.2, BEHIND, BLUE)
    assert gov.step((-40, 0), 0.2, BEHIND, BLUE).speed_pct == -10


def test_a_lagging_follower_or_one_the_guard_holds_slows_the_leader() -> None:
    gov = Governor()
    settle(gov, (40, 0))
    lagging = gov.step((40, 0), 0.2, BEHIND, [FollowerState("blue", speed_scale=0.7)])
    assert lagging.speed_pct == 28
    assert "leader slowed to 70% of the asked speed for blue" in lagging.message
    held = gov.step(
        (40, 0), 0.2, BEHIND, [FollowerState("blue", held_by_guard="one ranger on the leader")]
    )
    assert held.speed_pct == 0 and "guard: one ranger" in held.message


def test_a_re_centring_turn_is_added_only_while_the_leader_backs_up_behind() -> None:
    recentre = [FollowerState("blue", turn_add_pct=-2.6)]
    backing = settle(Governor(), (-30, 0), followers=recentre)
    assert (backing.speed_pct, backing.rotation_pct) == (-30, -2)
    assert "turn -2 % to re-centre blue" in backing.message
    # on top of the operator's (shaped) turn, not instead of it
    arc = settle(Governor(), (-30, 1), followers=recentre)
    assert arc.rotation_pct == -1
    for command, mode in [((30, 0), BEHIND), ((-30, 0), BESIDE), ((0, 0), BEHIND)]:
        result = settle(Governor(), command, mode=mode, followers=recentre)
        assert result.rotation_pct == 0, (command, mode)
        assert "re-centre" not in result.message
    # a guard that holds the follower holds the leader: nothing turns it in place
    held = [FollowerState("blue", held_by_guard="stop: bb reads 9 cm", turn_add_pct=-3.0)]
    assert settle(Governor(), (-30, 0), followers=held).rotation_pct == 0
    off = settle(Governor(), (-30, 0), mode=OFF, followers=recentre)
    assert (off.speed_pct, off.rotation_pct) == (-30, 0)


def test_without_the_envelope_only_the_followers_requests_apply() -> None:
    gov = Governor()
    result = gov.step(
        (100, 30), 0.2, BEHIND, [FollowerState("blue", turn_scale=0.5)], envelope=False
    )
    assert (result.speed_pct, result.rotation_pct) == (100, 15)


def test_the_envelope_is_solved_when_the_governor_is_made_not_on_the_loops_first_turn() -> None:
    """Regression: solving it took 0.94 s inside the control loop's first behind turn,
    a stalled step close to the robots' own 1 s watchdog."""
    cfg = dataclasses.replace(GovernorConfig(), behind_min_ray_cm=12.5)  # a fresh cache entry
    before = behind_min_radius_cm.cache_info().misses
    gov = Governor(cfg)
    assert behind_min_radius_cm.cache_info().misses == before + 1
    gov.step((40, 10), 0.2, BEHIND, BLUE)
    assert behind_min_radius_cm.cache_info().misses == before + 1  # nothing solved in step
    assert gov.behind_min_radius_cm == behind_min_radius_cm(cfg)


def test_a_chain_follower_s_turn_is_held_for_its_successor_behind_only() -> None:
    from emir_console.controllers.governor import behind_max_rotation_pct, link_rotation_pct

    cfg = GovernorConfig()
    limit = behind_max_rotation_pct(100, cfg)  # the envelope, above the allowance
    assert limit > cfg.link_turn_allowance_pct
    rotation, note = link_rotation_pct((100, 30), FormationMode.BEHIND, cfg)
    assert rotation == int(limit) and note == f"turn held to {int(limit):+d} %"
    # Standing still it may still square up, a little, either way.
    assert link_rotation_pct((0, -30), FormationMode.BEHIND, cfg) == (-5, "turn held to -5 %")
    assert link_rotation_pct((0, 4), FormationMode.BEHIND, cfg) == (4, None)
    # Beside a flank follower turns to correct its heading: not shaped.
    assert link_rotation_pct((0, 30), FormationMode.BESIDE, cfg) == (30, None)

"""The behind formation's reversing law (emir_console/controllers/reversing.py)."""

from __future__ import annotations

import math

import pytest

from emir_console.controllers.odometry import compose, inverse
from emir_console.controllers.reversing import (
    LeaderTurnScale,
    ReverseGains,
    feasible_curvature_per_cm,
    follower_in_leader,
    reverse_heading_reference,
    reverse_rotation,
)

G_CM = 32.0  # reference gap 17 cm + half a 30 cm robot: follower axle to Q
FACE_X = -15.0  # Q, the centre of the leader's rear plate, in the leader's frame
V = 9.0  # 30 % of 0.30 m/s


GAINS = ReverseGains()


def _ref(state, v, w=0.0, gains=GAINS):
    return reverse_heading_reference(*state, v, w, G_CM, FACE_X, gains)


def test_follower_in_leader_is_the_inverse_pose():
    state = (47.0, -3.0, math.radians(10))
    big_x, big_y = follower_in_leader(*state)
    ix, iy, _ = inverse(state)
    assert (big_x, big_y) == pytest.approx((ix, iy))
    assert follower_in_leader(47.0, 0.0, 0.0) == pytest.approx((-47.0, 0.0))


def test_lateral_correction_sign_follows_the_direction_of_travel():
    # Leader 3 cm to the follower's right: the follower sits 3 cm left of the leader's axis.
    state = (47.0, -3.0, 0.0)
    back, y_err = _ref(state, -V)
    ahead, _ = _ref(state, +V)
    assert y_err == pytest.approx(3.0)
    assert back < 0 < ahead  # backing up it must turn the other way
    assert back == pytest.approx(-ahead)


def test_aligned_and_centred_is_an_equilibrium():
    psi_ref, y_err = _ref((47.0, 0.0, 0.0), -V)
    assert psi_ref == pytest.approx(0.0, abs=1e-9)
    assert y_err == pytest.approx(0.0, abs=1e-9)
    assert reverse_rotation(0.0, 0.0, 0.05) == pytest.approx(0.05)  # leader's turn fed forward


def test_feasible_reverse_arc_feeds_forward_the_common_arc_heading():
    # r = 1 % (R ≈ 3.3 m): sin ψ* = −ω·X / v.
    w = 0.0273
    psi_ref, y_err = _ref((47.0, 0.0, 0.0), -V, w)
    expected = math.asin(-w * -47.0 / -V)
    assert psi_ref < 0
    assert abs(psi_ref) >= abs(expected) * 0.99  # plus the correction toward Y* = g·sin ψ*
    assert y_err == pytest.approx(-G_CM * math.sin(expected))


def test_unreachable_arc_keeps_the_plate_in_view():
    # r = 5 % (R ≈ 0.66 m): Y* is ~23 cm out, beyond what the rays can follow.
    gains = ReverseGains()
    psi_ref, _ = _ref((47.0, 0.0, 0.0), -V, 0.136, gains)
    assert abs(psi_ref) <= math.asin(gains.narrow_band_cm / G_CM) + 1e-9


def _simulate_reverse(y0_cm: float, seconds: float, law) -> list[float]:
    """Both robots back up at V on a straight line; the follower steers by ``law``."""
    leader = (0.0, 0.0, 0.0)
    follower = (-47.0, y0_cm, 0.0)  # behind the leader; backing up, it is the one in front
    dt, out = 0.02, []
    for _ in range(int(seconds / dt)):
        rel = compose(inverse(follower), leader)
        w_f = law(rel)
        leader = (leader[0] - V * dt, leader[1], leader[2])
        c, s = math.cos(follower[2]), math.sin(follower[2])
        follower = (follower[0] - V * c * dt, follower[1] - V * s * dt, follower[2] + w_f * dt)
        out.append(follower_in_leader(*compose(inverse(follower), leader))[1])
    return out


def test_reversing_law_removes_a_lateral_offset_where_pointing_diverges():
    def reversing(rel):
        psi_ref, _ = _ref(rel, -V)
        return reverse_rotation(rel[2], psi_ref, 0.0)

    def pointing(rel):  # the forward look-ahead law, used backing up
        x, y, psi = rel
        qx, qy = x - 15 * math.cos(psi), y - 15 * math.sin(psi)
        return (-V * math.sin(psi) + qy) / qx

    ys = _simulate_reverse(3.0, 20.0, reversing)
    assert abs(ys[-1]) < 0.3
    assert max(abs(y) for y in ys) < 3.5
    diverging = _simulate_reverse(3.0, 20.0, pointing)
    assert max(abs(y) for y in diverging) > 10.0


RAD_S_PER_PCT = 2 * 0.30 / 0.22 / 100


def test_feasible_curvature_keeps_the_arc_offset_inside_the_view_band():
    kappa = feasible_curvature_per_cm(G_CM, 47.0, GAINS)
    room = GAINS.view_band_cm - GAINS.narrow_band_cm
    assert G_CM * kappa * 47.0 == pytest.approx(room)  # Y* = g·sin ψ*, sin ψ* = κ·|X|
    # r = 1 % at −30 % is feasible (feed-forward kept), the course's 5 % is not.
    w1 = 1 * RAD_S_PER_PCT
    assert w1 / V < kappa < 5 * RAD_S_PER_PCT / V
    _, y_err = _ref((47.0, 0.0, 0.0), -V, w1)
    assert y_err == pytest.approx(G_CM * w1 * 47.0 / V)  # −Y*: the common arc's offset


def _loop(scaler: LeaderTurnScale, raw_pct: int, v_cm_s: float, backing: float, steps: int):
    """The loop: the leader's turn is round(raw · previous scale); the scaler sees that."""
    kappa = feasible_curvature_per_cm(G_CM, 47.0, GAINS)
    applied, scales = [], []
    for _ in range(steps):
        turn = round(raw_pct * scaler.scale)
        applied.append(turn)
        scaler.scale = scaler.update(v_cm_s, turn * RAD_S_PER_PCT, RAD_S_PER_PCT, kappa, backing)
        scales.append(scaler.scale)
    return applied, scales


def test_turn_scale_backing_on_a_tight_arc_settles_without_chattering():
    applied, scales = _loop(LeaderTurnScale(), 5, -V, 1.0, 30)
    assert applied[0] == 5 and set(applied[1:]) == {1}  # then 1 % every step, not 1 ↔ 2
    assert len(set(scales)) == 1 and scales[0] == pytest.approx(0.219, abs=1e-3)


def test_turn_scale_is_one_forward_standing_and_on_a_feasible_arc():
    assert set(_loop(LeaderTurnScale(), 5, +V, 0.0, 5)[1]) == {1.0}  # forward: no backing
    assert set(_loop(LeaderTurnScale(), 5, 0.0, 0.0, 5)[1]) == {1.0}
    assert set(_loop(LeaderTurnScale(), 1, -V, 1.0, 5)[1]) == {1.0}
    # blended with the backing weight: continuous as the speed crosses zero
    half = _loop(LeaderTurnScale(), 5, -V, 0.5, 3)[1][-1]
    assert 0.219 < half < 1.0

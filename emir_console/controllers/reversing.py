"""Behind formation while the pair backs up: a stable heading-reference law.

Pure: no I/O, no clock. Used by :mod:`emir_console.controllers.default`.

Kinematics. The follower F sees the centre Q of the leader L's rear plate;
the state is L's axle pose (x, y, ψ) in F's frame (x forward, y left, ψ = L's
heading relative to F's). With F's and L's speeds v_f, v_l and turn rates
ω_f, ω_l, Q's lateral offset in F's frame obeys

    q̇_y = v_l·sin ψ − ω_l·a·cos ψ − ω_f·q_x        (a: L's axle to Q, 15 cm)
    ψ̇   = ω_l − ω_f.

Forward, the look-ahead law picks ω_f to make q̇_y = −k·q_y. Its zero
dynamics are ψ̇ ≈ −(v/q_x)·ψ: stable for v > 0, *unstable* for v < 0 (time
constant q_x/|v| ≈ 32 cm / 9 cm/s ≈ 3.5 s), because backing up, F is the
leading robot and Q trails it. So in reverse ψ must be the regulated variable.

Write F's axle position in L's frame, (X, Y) = the translation of inverse(x,
y, ψ), i.e. Y = x·sin ψ − y·cos ψ. Y does not depend on F's heading, and

    Ẏ = −ω_l·X − v_f·sin ψ                        (backing: −v_f = |v_f|).

F's heading is the fast input (ω_f = ω_l + k_ψ·(ψ − ψ_ref) gives
ψ̇ = −k_ψ·(ψ − ψ_ref), ω_l fed forward), and Y is the slow state driven by
sin ψ with gain −v_f. A heading reference

    sin ψ_ref = (−ω_l·X + (Y − Y*)·|v_f|/ℓ) / v_f

gives Ẏ = −(|v_f|/ℓ)·(Y − Y*): the lateral offset decays over a distance ℓ
travelled, whatever the direction (the sign of v_f sets the sign of the
correction, as when reversing a car with a trailer). The first term is the
feed-forward that keeps both robots on a common arc: with ω_f = ω_l and
sin ψ* = −ω_l·X / v_f both turn about one centre, rigidly. The target Y*
puts Q on F's axis at the reference gap g (Q seen at bearing 0): F's axle
at Q − g·(cos ψ, −sin ψ) in L's frame, so Y* = g·sin ψ*. On the course's
reverse arc (R ≈ 66 cm) that is ψ* ≈ 40°: aligning the headings instead
(ψ → 0) makes Ẏ = −ω_l·X ≠ 0, a steady sideways drift until a ray leaves
the plate, which is what lost the leader before.

Near standstill the division by v_f is meaningless and there is no zero
dynamics to fear (nothing moves), so the caller blends this law with the
look-ahead law by speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ReverseGains:
    """The reversing law's constants."""

    heading_gain_per_s: float = 1.5
    """Inner loop: relative-heading error to rotation (rad/s per rad)."""
    correction_length_cm: float = 30.0
    """ℓ: the lateral offset decays by 1/e per this distance travelled."""
    correction_max_deg: float = 15.0
    """Largest heading offset used to correct the lateral offset."""
    max_heading_deg: float = 50.0
    """Largest heading reference (feed-forward plus correction)."""
    min_speed_cm_s: float = 3.0
    """Speed floor in the division by v_f."""
    view_band_cm: float = 7.0
    """ψ_ref is kept where Q would sit within this of F's axis (the rays stay on the plate)."""
    narrow_band_cm: float = 2.0
    """The same band when the arc cannot be held (|g·sin ψ*| > view_band_cm): then no
    feed-forward, and Q is kept near the axis for as long as the geometry allows."""
    recentre_time_s: float = 1.0
    """The leader's share of the lateral correction: a turn added to the leader's that
    would take the offset Y − Y* away in this long (Ẏ = −ω_l·X: the leader's turn
    swings the follower sideways in its frame at once, while the follower's own
    steering backing up must first turn its rays off the plate's centre)."""
    recentre_max_pct: float = 4.0
    """The largest turn added to the leader's for it (%)."""


def follower_in_leader(x: float, y: float, psi: float) -> tuple[float, float]:
    """(X, Y): the follower's axle in the leader's frame, from the leader's pose in its own."""
    c, s = math.cos(psi), math.sin(psi)
    return -c * x - s * y, s * x - c * y


def reverse_heading_reference(
    x: float,
    y: float,
    psi: float,
    v_f_cm_s: float,
    w_l_rad_s: float,
    gap_to_q_cm: float,
    face_x_cm: float,
    gains: ReverseGains = ReverseGains(),
) -> tuple[float, float]:
    """(ψ_ref, Y − Y*) for a follower moving at ``v_f_cm_s`` (negative: backing up).

    ``gap_to_q_cm``: g, the reference distance from the follower's axle to Q
    (reference gap + half the follower's length); ``face_x_cm``: Q in the
    leader's frame (−half its length).
    """
    big_x, big_y = follower_in_leader(x, y, psi)
    speed = math.copysign(max(abs(v_f_cm_s), gains.min_speed_cm_s), v_f_cm_s or -1.0)
    s_max = math.sin(math.radians(gains.max_heading_deg))
    sin_ff = max(-s_max, min(s_max, -w_l_rad_s * big_x / speed))
    view = gains.view_band_cm
    if abs(gap_to_q_cm * sin_ff) > view:
        # The arc's Y* is further out than the rays can follow: it is not reachable
        # without losing the plate (see the module's docstring), so keep Q in view.
        sin_ff, view = 0.0, gains.narrow_band_cm
    y_err = big_y - gap_to_q_cm * sin_ff
    corr_max = math.sin(math.radians(gains.correction_max_deg))
    corr = max(-corr_max, min(corr_max, y_err / gains.correction_length_cm))
    # sin ψ_ref = sin ψ* + (Y − Y*)·|v|/(ℓ·v): the correction's sign follows travel.
    sin_ref = sin_ff + (corr if speed > 0 else -corr)
    psi_ref = math.asin(max(-s_max, min(s_max, sin_ref)))
    # Visibility first: turning in place keeps (X, Y); Q − F's axle in L's frame is
    # (face_x − X, −Y), so Q is at F's bearing 0 when tan ψ = Y / (face_x − X).
    dx = face_x_cm - big_x
    psi_p = math.atan2(big_y, dx)
    band = math.asin(min(1.0, view / max(math.hypot(dx, big_y), 1.0)))
    return max(psi_p - band, min(psi_p + band, psi_ref)), y_err


def leader_recentre_rad_s(
    x: float, y: float, psi: float, y_err_cm: float, gains: ReverseGains = ReverseGains()
) -> float:
    """The turn to add to the leader's (rad/s) so that Y − Y* decays in
    ``recentre_time_s``: Ẏ = −ω_l·X, X < 0 behind (unbounded: the caller caps it)."""
    big_x, _ = follower_in_leader(x, y, psi)
    return y_err_cm / (min(big_x, -1.0) * gains.recentre_time_s)


def reverse_rotation(
    psi: float, psi_ref: float, w_l_rad_s: float, gains: ReverseGains = ReverseGains()
) -> float:
    """ω_f = ω_l + k_ψ·(ψ − ψ_ref): ψ̇ = −k_ψ·(ψ − ψ_ref), the leader's turn fed forward."""
    return w_l_rad_s + gains.heading_gain_per_s * (psi - psi_ref)


def feasible_curvature_per_cm(
    gap_to_q_cm: float, axle_gap_cm: float, gains: ReverseGains = ReverseGains()
) -> float:
    """Largest leader curvature |ω_l / v_l| (1/cm) whose common arc the follower can hold.

    On the arc sin ψ* = κ·|X| (|X|: axle to axle) and Y* = g·sin ψ*. The rays stay on
    the plate while |Y*| is inside the view band; the narrow band is kept free for the
    lateral correction: |κ| ≤ (view − narrow) / (g·|X|). 32 cm / 47 cm: R ≥ 3 m.
    """
    room = max(gains.view_band_cm - gains.narrow_band_cm, 0.0)
    return min(room / max(gap_to_q_cm, 1.0), 1.0) / max(axle_gap_cm, 1.0)


class LeaderTurnScale:
    """``leader_turn_scale`` backing up: min(1, feasible / commanded curvature).

    The predecessor's command the follower sees is already scaled by what it returned
    the step before (rounded to whole %), so the commanded turn is estimated as the
    set of raw turns consistent with that: the estimate is kept while it fits
    [(r − ½)/s, (r + ½)/s] and moved to that interval's nearer end when it does not.
    Dividing by s naively chatters (1 % ↔ 2 %). The scale is blended out with the
    backing weight (1 at a standstill and forward), so it is continuous in speed.
    """

    def __init__(self) -> None:
        self.scale = 1.0
        """What the follower returned last step (the caller keeps it current)."""
        self.turn_pct = 0.0
        """Estimated unscaled turn of the predecessor (%)."""

    def update(
        self, v_cm_s: float, w_rad_s: float, rad_s_per_pct: float, kappa: float, backing: float
    ) -> float:
        """The scale for the seen command (``v_cm_s``, ``w_rad_s``), ``backing`` in 0..1."""
        s, turn_pct = self.scale, round(w_rad_s / rad_s_per_pct, 6)
        if s >= 1.0:
            self.turn_pct = turn_pct
        else:
            lo, hi = (turn_pct - 0.5) / s, (turn_pct + 0.5) / s
            self.turn_pct = max(-100.0, min(100.0, max(lo, min(hi, self.turn_pct))))
        need = abs(self.turn_pct) * rad_s_per_pct
        allow = kappa * abs(v_cm_s)
        target = 1.0 if need <= allow else allow / need
        return round(1.0 - max(0.0, min(1.0, backing)) * (1.0 - target), 3)

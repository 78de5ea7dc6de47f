"""Where is the leader? Ray geometry and a small EKF for formation driving.

Pure: no I/O, no clock. The follower sees its predecessor with two parallel IR
rangers. Two rays hitting one flat surface give its distance and its tilt
(the relative heading) but not where along the surface they hit: that
coordinate is carried by dead reckoning from both robots' motion and pinned
whenever a ray falls off the surface's edge. The filter's state is the
leader's axle centre and heading in the follower's frame (x forward, y left,
centimetres; heading in radians, positive = leader turned counter-clockwise
relative to the follower).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from emir_console.controllers.odometry import compose, inverse

State = tuple[float, float, float]
"""Leader pose in the follower's frame: x_cm, y_cm, heading_rad."""


@dataclass(frozen=True)
class Ray:
    """One ranger on the follower: its origin (cm, follower axle frame) and unit boresight."""

    origin_x_cm: float
    origin_y_cm: float
    dir_x: float
    dir_y: float


@dataclass(frozen=True)
class Surface:
    """The leader's reflecting face as a segment in the leader's own axle frame."""

    center_x_cm: float
    center_y_cm: float
    tangent_x: float
    tangent_y: float
    half_length_cm: float


@dataclass(frozen=True)
class PairGeometry:
    """A formation's sensing geometry: the two rays, the face they see, the target pose."""

    rays: tuple[Ray, Ray]
    surface: Surface
    reference: State
    """The leader pose (x_cm, y_cm, heading_rad) at which both rays read the reference gap."""
    others: tuple[Surface, ...] = ()
    """The leader's other faces a ray can meet when the leader turns (data association)."""
    back_ray: Ray | None = None
    """Behind: the leader's rear ranger (ff), in the *leader's* axle frame, looking back
    at the follower (None: the formation has no such view)."""
    follower_face: Surface | None = None
    """Behind: the follower's front face, in the follower's own axle frame, that the
    leader's rear ranger reads."""


def behind_geometry(
    length_cm: float, width_cm: float, spacing_cm: float, gap_cm: float
) -> PairGeometry:
    """Front pair (s1 left, s2 right) facing forward at the leader's rear plate."""
    front = length_cm / 2
    half = spacing_cm / 2
    rays = (Ray(front, half, 1.0, 0.0), Ray(front, -half, 1.0, 0.0))
    plate = Surface(-length_cm / 2, 0.0, 0.0, 1.0, width_cm / 2)
    sides = _body_faces(length_cm, width_cm)
    others = (sides["left"], sides["right"])
    back = Ray(-length_cm / 2, 0.0, -1.0, 0.0)
    reference = (front + gap_cm + length_cm / 2, 0.0, 0.0)
    return PairGeometry(rays, plate, reference, others, back, sides["front"])


def beside_geometry(
    length_cm: float, width_cm: float, spacing_cm: float, gap_cm: float
) -> PairGeometry:
    """Right-side pair (s1 front, s2 rear) facing right at the leader's left flank."""
    side = width_cm / 2
    half = spacing_cm / 2
    rays = (Ray(half, -side, 0.0, -1.0), Ray(-half, -side, 0.0, -1.0))
    flank = Surface(0.0, width_cm / 2, 1.0, 0.0, length_cm / 2)
    faces = _body_faces(length_cm, width_cm)
    others = (faces["rear"], faces["front"])
    return PairGeometry(rays, flank, (0.0, -(side + gap_cm + width_cm / 2), 0.0), others)


def side_pair_on_rear_geometry(
    length_cm: float, width_cm: float, spacing_cm: float, gap_cm: float
) -> PairGeometry:
    """The right-side pair (s1 front, s2 rear) facing the leader's *rear plate*: what
    that pair sees of the leader when the follower, behind it, has turned 90° left to
    drive out to beside (a move between formations). Its reference pose has the leader
    on the follower's right, turned −90°, its plate ``gap_cm`` from the right face."""
    side = width_cm / 2
    half = spacing_cm / 2
    rays = (Ray(half, -side, 0.0, -1.0), Ray(-half, -side, 0.0, -1.0))
    faces = _body_faces(length_cm, width_cm)
    others = (faces["left"], faces["right"], faces["front"])
    reference = (0.0, -(side + gap_cm + length_cm / 2), -math.pi / 2)
    return PairGeometry(rays, faces["rear"], reference, others)


def _body_faces(length_cm: float, width_cm: float) -> dict[str, Surface]:
    """The leader's four faces in its own axle frame (a 30 × 25 cm box by default)."""
    half_l, half_w = length_cm / 2, width_cm / 2
    return {
        "rear": Surface(-half_l, 0.0, 0.0, 1.0, half_w),
        "front": Surface(half_l, 0.0, 0.0, 1.0, half_w),
        "left": Surface(0.0, half_w, 1.0, 0.0, half_l),
        "right": Surface(0.0, -half_w, 1.0, 0.0, half_l),
    }


def associate(
    ray: Ray, geometry: PairGeometry, state: State, margin_cm: float = 1.0
) -> Surface | None:
    """The face the ray meets first at ``state``: the formation's face, another, or None.

    A face counts when the ray's hit lies on it (within ``margin_cm`` of its
    ends); the nearest such face wins. None: at this pose the ray passes the
    leader by.
    """
    best: tuple[float, Surface] | None = None
    for face in (geometry.surface, *geometry.others):
        hit = ray_hit(ray, face, state)
        if hit is None or abs(hit[1]) > face.half_length_cm + margin_cm:
            continue
        if best is None or hit[0] < best[0]:
            best = (hit[0], face)
    return None if best is None else best[1]


def pair_spacing_cm(geometry: PairGeometry) -> float:
    """The distance between the two rays' origins."""
    r1, r2 = geometry.rays
    return math.hypot(r1.origin_x_cm - r2.origin_x_cm, r1.origin_y_cm - r2.origin_y_cm)


def max_pair_difference_cm(geometry: PairGeometry, margin_cm: float = 1.0) -> float:
    """The largest |s2 − s1| two parallel rays can read while both hit the face.

    Tilted by ψ, the face carries the two hits ``spacing / cos ψ`` apart, and
    they must both lie on it, ``margin_cm`` inside its ends: cos ψ ≥ spacing /
    (face − 2·margin), so |s2 − s1| = spacing · tan ψ has a bound. Behind (a
    25 cm plate, rays 14 cm apart) that is 18 cm, at ψ = 52°; beside (the 30 cm
    flank), 24 cm. A pair further apart has one ray off the face: on its side
    wall, or past it.
    """
    spacing = pair_spacing_cm(geometry)
    usable = 2 * (geometry.surface.half_length_cm - margin_cm)
    if usable <= spacing:
        return 0.0
    psi = math.acos(spacing / usable)
    return spacing * math.tan(psi)


def ray_hit(ray: Ray, surface: Surface, state: State) -> tuple[float, float] | None:
    """(range_cm, along_cm) where the ray meets the face's line, or None if it cannot.

    ``along_cm`` is the signed position of the hit along the face from its
    centre, unbounded: |along_cm| > half_length_cm means the ray misses.
    """
    x, y, psi = state
    c, s = math.cos(psi), math.sin(psi)
    cx = x + c * surface.center_x_cm - s * surface.center_y_cm
    cy = y + s * surface.center_x_cm + c * surface.center_y_cm
    tx = c * surface.tangent_x - s * surface.tangent_y
    ty = s * surface.tangent_x + c * surface.tangent_y
    denom = ray.dir_x * ty - ray.dir_y * tx  # cross(dir, tangent)
    if abs(denom) < 0.2:  # face nearly edge-on to the ray: no usable reading
        return None
    dx, dy = cx - ray.origin_x_cm, cy - ray.origin_y_cm
    range_cm = (dx * ty - dy * tx) / denom
    along_cm = (dx * ray.dir_y - dy * ray.dir_x) / denom
    if range_cm <= 0:
        return None
    return range_cm, along_cm


def back_hit(geometry: PairGeometry, state: State) -> tuple[float, float] | None:
    """(range_cm, along_cm) the leader's rear ranger reads on the follower's front face
    when the leader is at ``state`` (the follower's frame); None without that view."""
    if geometry.back_ray is None or geometry.follower_face is None:
        return None
    return ray_hit(geometry.back_ray, geometry.follower_face, inverse(state))


def turn_to_face(
    geometry: PairGeometry,
    state: State,
    reach_rad: float,
    range_cm: tuple[float, float],
    step_rad: float = math.radians(2.0),
) -> float | None:
    """A turn on the spot (rad, + left) that points the pair at the middle of the
    leader's face, with the leader at ``state``: the middle of the span of turns after
    which both rays meet the formation's face within ``range_cm`` (the span nearest no
    turn, within ±``reach_rad``); None if no turn within reach does (the follower must
    move, not turn, to see it). Aimed at the span's edge, a degree of odometry error
    would leave one ray off the face.

    Turning cannot change which of the leader's faces is toward the follower, only
    where the rays point: from behind its rear plate, no turn shows the rays of the
    right-side pair the leader's left flank (they meet the plate edge-on, or its
    rear); from beside, no turn shows the front pair the rear plate.
    """
    steps = int(max(reach_rad, 0.0) / step_rad)
    seen = {
        k for k in range(-steps, steps + 1) if _sees_face(geometry, state, k * step_rad, range_cm)
    }
    if not seen:
        return None
    nearest = min(seen, key=lambda k: (abs(k), k))  # a tie: the right turn, as before
    low = high = nearest
    while low - 1 in seen:
        low -= 1
    while high + 1 in seen:
        high += 1
    return (low + high) / 2 * step_rad


def _sees_face(
    geometry: PairGeometry, state: State, turn_rad: float, range_cm: tuple[float, float]
) -> bool:
    """Both rays meet the formation's face within ``range_cm`` after the follower turns
    by ``turn_rad`` on the spot, the leader at ``state`` before it."""
    c, s = math.cos(turn_rad), math.sin(turn_rad)
    x, y, psi = state
    turned = (c * x + s * y, -s * x + c * y, psi - turn_rad)  # the leader, seen after it
    return rays_read_face(geometry, turned, range_cm) is not None


def rays_read_face(
    geometry: PairGeometry, state: State, range_cm: tuple[float, float]
) -> tuple[float, float] | None:
    """The ranges both rays read on the formation's face with the leader at ``state``,
    or None if either meets another face first, misses, or reads outside ``range_cm``."""
    low, high = range_cm
    ranges = []
    for ray in geometry.rays:
        if associate(ray, geometry, state, margin_cm=0.0) is not geometry.surface:
            return None
        hit = ray_hit(ray, geometry.surface, state)
        if hit is None or not low <= hit[0] <= high:
            return None
        ranges.append(hit[0])
    return ranges[0], ranges[1]


def _face_name(geometry: PairGeometry, face: Surface) -> str:
    """ "rear", "front", "left" or "right" for one of the leader's other faces."""
    if face.tangent_x == 0.0:
        return "rear" if face.center_x_cm < 0 else "front"
    return "left" if face.center_y_cm > 0 else "right"


@dataclass(frozen=True)
class FilterNoise:
    """Noise model: ranger noise grows like d² (the Sharp's ~1/d characteristic)."""

    range_sigma_cm: float = 1.0
    """Ranger noise at range_ref_cm."""
    range_ref_cm: float = 17.0
    pair_bias_sigma_cm: float = 0.5
    """Prior σ of the pair's differential bias b (s2 − s1 reads 14·tan ψ + b): unequal
    gains and whole-cm rounding of two Sharp rangers; 0.5 cm ≈ 2° of apparent tilt.
    Only the plate's edges (and their absence) separate it from the relative heading."""
    aligned_gate_sigma: float = 2.5
    """A start tilt beyond this many sigmas of "placed parallel" drops that prior."""
    gate_sigma: float = 3.5
    """Readings whose innovation exceeds this many sigmas are spikes."""
    spike_accept_after: int = 3
    """After this many consecutive spikes on one ray the filter believes the ray again."""
    edge_sigma_cm: float = 2.0
    """Uncertainty of the "this ray just left the face" pseudo-measurement."""
    edge_confirm_readings: int = 2
    """Blank readings in a row (with the partner on the face) before a ray is past the edge."""
    edge_push_cm: float = 1.0
    """Each further blank reading puts the ray this much further past the edge…"""
    edge_push_max_cm: float = 6.0
    """…up to this. A blank ray says only "past the edge", and pinned just past it the
    estimate made a small correction of what was a drift: a follower whose heading was
    15° wrong (an uncalibrated pair's false tilt) slid its pair 4 cm off the plate
    while it believed one, turned at −2…−6 %, and the guard stopped it on one ranger
    after 1.2 s (world sweep draw 30, circle behind: path 76 %, 1.94 cm RMS; with the
    push 81 %, 1.42 cm). A ray that stays blank while the follower turns to bring it
    back is further off than the first blank said."""
    initial_along_sigma_cm: float = 3.0
    odometry_position_sigma_cm_per_sqrt_s: float = 3.0
    """With odometry increments (``predict_motion``), scaled by their quality."""
    odometry_heading_sigma_deg_per_sqrt_s: float = 1.0
    odometry_slip_fraction: float = 0.03
    """Position noise per cm travelled (counter quantisation, scale errors)."""
    odometry_turn_fraction: float = 0.05
    """Heading noise per radian turned."""
    beyond_margin_cm: float = 4.0
    """A reading this much (plus the gate) past the predicted face counts as "past the edge"."""
    unseen_curvature_deg_per_m: float = 30.0
    """σ of the curvature a robot may drive without its counters seeing it, as white
    noise, when ``curvature_states`` is off: a ±4 % left/right tyre mismatch on a
    0.22 m track curves it by up to 21°/m."""
    consistency_window: int = 10
    """Range innovations kept to judge whether the estimate still explains the readings."""
    back_bias_sigma_cm: float = 2.0
    """Prior σ of the leader's rear ranger's (ff) offset at the reference gap, a filter
    state: the calibration measures the follower's pair, not its leader's ff, whose
    own gain (±8 %) and offset (±1.5 cm) read up to 3 cm off at 17 cm. Standing square,
    the pair pins down its offset less the pair's common one (``pair_offset_sigma_cm``:
    with that state inert, all of it); turned, ff then reads what the pair cannot:
    where along the plate the follower is (the plate's centre gap is ff's range × cos ψ)."""
    pair_offset_sigma_cm: float = 0.0
    """Prior σ of the pair's common offset c (both rays read their range + c), the
    eighth state. No ranger of the follower's pair sees it: standing square it is a
    shift of the whole gap. The leader's rear ranger (ff) reads the same gap with its
    own, independent offset, so with ff fused the filter weighs the two sensors by
    their priors instead of taking the pair's level as the truth. 0: the pair's level
    is exact (calibrated, or no ff) and the state is inert."""
    back_edge_margin_cm: float = 2.0
    """ff is used only while it is predicted to hit the follower's front this far inside
    its corners (the beam is a cone: near a corner it reads the side or nothing)."""
    divergence_median_nis: float = 6.0
    """A median normalised innovation² above this over the window: the estimate is wrong
    (a consistent filter's median is about 0.45)."""
    curvature_states: bool = True
    """Estimate each robot's unseen curvature as a filter state (the follower's and the
    leader's), not as noise alone. A tyre mismatch is a constant of the robot: as white
    noise it let every tilt the rays saw move the estimate, and a follower backing up
    on a mismatched plant drove on a heading 13° wrong (robustness draw 208: 5.3 cm RMS).
    As states, the filter learns the drift the counters miss from how the tilt and the
    plate's edges move with the distance driven (figures: benchmarks/formation_notes.md)."""
    unseen_curvature_prior_deg_per_m: float = 8.0
    """Prior σ of each curvature state. A ±4 % mismatch on a 0.22 m track curves a robot
    by up to 21°/m (σ ≈ 12°/m over the plants); a prior that wide let the states soak up
    the model's own transient errors on a nominal plant (beside, RMS bearing 4.4° →
    10°). Measured 8, 12 and 20: 8 keeps the nominal courses and most of the gain."""
    unseen_curvature_walk_deg_per_m_per_sqrt_m: float = 2.0
    """The states' random walk per √m travelled (floors, battery, wear)."""
    residual_curvature_deg_per_m: float = 12.0
    """With the states, the white part left over (σ per m travelled): uneven floors and
    slip. (Without them, ``unseen_curvature_deg_per_m`` is all of it.)"""


@dataclass
class UpdateReport:
    """What one measurement update did with each ray."""

    used: list[bool]
    spikes: list[bool]
    edge: list[bool]


_STATES = 8
"""x, y, ψ, the pair's bias, both curvatures, the leader's rear ranger's offset, the
pair's common offset."""
_BIAS, _BACK_BIAS, _PAIR_OFFSET = 3, 6, 7
"""Indices of the sensor offsets among the states (the curvatures are 4 and 5)."""


def _pose_vector(x: float, y: float, psi: float) -> np.ndarray:
    """A state-sized vector with the pose's three entries set, the rest zero."""
    v = np.zeros(_STATES)
    v[:3] = (x, y, psi)
    return v


class LeaderPoseFilter:
    """Extended Kalman filter on the leader's pose relative to the follower."""

    def __init__(self, geometry: PairGeometry, noise: FilterNoise = FilterNoise()) -> None:
        self.geometry = geometry
        self.noise = noise
        self.bias_cm = 0.0
        """The pair's differential bias b (a fourth filter state, kept across losses)."""
        self._bias_var = noise.pair_bias_sigma_cm**2
        self.back_bias_cm = 0.0
        """The offset of the leader's rear ranger (ff), the seventh state (kept across losses)."""
        self._back_bias_var = noise.back_bias_sigma_cm**2
        self.pair_offset_cm = 0.0
        """The pair's common offset c, the eighth state (kept across losses)."""
        self._pair_offset_var = noise.pair_offset_sigma_cm**2
        self.curvature_per_cm = [0.0, 0.0]
        """Unseen curvature of the follower and of the leader, rad per cm travelled
        (states five and six, kept across losses: they are the robots' own)."""
        k0 = (math.radians(noise.unseen_curvature_prior_deg_per_m) / 100.0) ** 2
        self._curv_var = [k0, k0]
        self.reset()

    def reset(self) -> None:
        """Forget the leader (after a loss): the next valid pair re-initialises."""
        if hasattr(self, "cov"):  # the rangers' bias outlives the leader
            self._bias_var = min(float(self.cov[_BIAS, _BIAS]), self.noise.pair_bias_sigma_cm**2)
            self._curv_var = [float(self.cov[4, 4]), float(self.cov[5, 5])]
            self._back_bias_var = float(self.cov[_BACK_BIAS, _BACK_BIAS])
            self._pair_offset_var = float(self.cov[_PAIR_OFFSET, _PAIR_OFFSET])
        self.state: State = self.geometry.reference
        self.cov = np.diag(
            [
                1.0,
                1.0,
                1.0,
                self._bias_var,
                *self._curv_var,
                self._back_bias_var,
                self._pair_offset_var,
            ]
        )
        """Covariance of (x_cm, y_cm, heading_rad, bias_cm, follower's and leader's
        unseen curvature in rad/cm, the leader's rear ranger's offset in cm, the pair's
        common offset in cm)."""
        self.initialized = False
        self._spike_runs = [0, 0]
        self._blank_runs = [0, 0]
        self.nis: deque[float] = deque(maxlen=self.noise.consistency_window)
        """Normalised innovation squared of the last range readings (gated ones too)."""
        self.faces: list[str] = ["", ""]
        """Which face each ray was taken to see at the last update ("" = the formation's)."""

    def seed(self, source: LeaderPoseFilter, sensors: bool) -> None:
        """Start from another filter's estimate of the same leader (another pair's):
        its pose and both robots' curvatures, with their covariance; with ``sensors``
        (the same pair) its ranger offsets too, else this filter's own priors."""
        self.reset()
        keep = list(range(_STATES)) if sensors else [0, 1, 2, 4, 5]
        index = np.ix_(keep, keep)
        self.cov[index] = source.cov[index]
        self.state = source.state
        self.curvature_per_cm = list(source.curvature_per_cm)
        if sensors:
            self.bias_cm = source.bias_cm
            self.back_bias_cm = source.back_bias_cm
            self.pair_offset_cm = source.pair_offset_cm
        self.initialized = True

    def range_sigma_cm(self, range_cm: float) -> float:
        n = self.noise
        return n.range_sigma_cm * max(1.0, (range_cm / n.range_ref_cm) ** 2) + 0.3

    def predicted(self, state: State | None = None) -> list[tuple[float, float] | None]:
        """(range_cm, along_cm) for each ray at ``state`` (default: the estimate)."""
        s = self.state if state is None else state
        return [ray_hit(ray, self.geometry.surface, s) for ray in self.geometry.rays]

    def gap_cm(self, state: State | None = None) -> float:
        """The mean range the two rays would read at ``state``, as the thesis averages them."""
        hits = [h[0] for h in self.predicted(state) if h is not None]
        return sum(hits) / len(hits) if hits else math.inf

    def initialize(
        self, s1_cm: float, s2_cm: float, aligned_sigma_deg: float | None = None
    ) -> None:
        """Start from a pair of valid readings: tilt from their difference, gap from their mean.

        ``aligned_sigma_deg``: the robots were placed in formation, parallel to
        within this — a prior on the relative heading that, with the rays'
        tilt, tells the pair's bias from a real heading (None: no such prior).
        """
        rx, ry, rpsi = self.geometry.reference
        r1 = self.geometry.rays[0]
        spacing = pair_spacing_cm(self.geometry)
        psi = rpsi + math.atan((s2_cm - s1_cm) / spacing)
        boresight = (r1.dir_x, r1.dir_y)
        excess = (s1_cm + s2_cm) / 2 - self.pair_offset_cm - self.gap_cm(self.geometry.reference)
        x, y = rx + boresight[0] * excess, ry + boresight[1] * excess
        # Prior: the face is centred on the pair (slide it along itself so the
        # rays' mean hit is at its centre); the rays cannot tell where it is.
        hits = [ray_hit(r, self.geometry.surface, (x, y, psi)) for r in self.geometry.rays]
        if hits[0] is not None and hits[1] is not None:
            shift = (hits[0][1] + hits[1][1]) / 2
            t = self.geometry.surface
            # ``along`` grows against the tangent (see ray_hit), so add.
            x += shift * (math.cos(psi) * t.tangent_x - math.sin(psi) * t.tangent_y)
            y += shift * (math.sin(psi) * t.tangent_x + math.cos(psi) * t.tangent_y)
        psi -= math.atan(self.bias_cm / spacing)
        self.state = (x, y, psi)
        along = self.noise.initial_along_sigma_cm**2
        kept = self.cov[3:, 3:].copy()  # the bias and the curvatures, as learned so far
        self.cov = np.diag(_pose_vector(along, along, math.radians(5.0) ** 2))
        self.cov[3:, 3:] = kept
        self.initialized = True
        for _ in range(2):
            self.update((round(s1_cm), round(s2_cm)))
        if aligned_sigma_deg is not None:
            # Gated: a pair that reads a clear tilt says the robots were *not* parallel.
            self.heading_prior(rpsi, aligned_sigma_deg)

    def heading_prior(self, psi_rad: float, sigma_deg: float) -> bool:
        """Fold in a prior on the relative heading (placed parallel, or what a move's
        dead reckoning says), gated at ``aligned_gate_sigma``: a pair that reads a clear
        tilt away from it overrules it. Returns whether it was taken."""
        sigma = math.radians(sigma_deg)
        return self._generic_update(lambda st: st[2], psi_rad, sigma, self.noise.aligned_gate_sigma)

    def predict_motion(
        self, follower: State, leader: State, dt_s: float, noise_scale: float = 1.0
    ) -> None:
        """Move the estimate by both robots' odometry increments (each in its own frame).

        The leader's pose becomes inverse(follower) ∘ pose ∘ leader: exact rigid
        motion, so the follower's own turning swings the leader sideways as it
        really does. ``noise_scale`` < 1 says the increments came from
        counters rather than from commands.
        """
        if not self.initialized or dt_s <= 0:
            return

        n = self.noise
        use_k = n.curvature_states

        def moved(state: State, k_f: float, k_l: float) -> State:
            f = (follower[0], follower[1], follower[2] + (k_f * follower[0] if use_k else 0.0))
            lead = (leader[0], leader[1], leader[2] + (k_l * leader[0] if use_k else 0.0))
            return compose(compose(inverse(f), state), lead)

        k_f, k_l = self.curvature_per_cm
        base = moved(self.state, k_f, k_l)
        jac = np.eye(_STATES)
        for k in range(3):
            bumped = list(self.state)
            bumped[k] += 1e-4
            jac[:3, k] = (np.array(moved(tuple(bumped), k_f, k_l)) - base) / 1e-4  # type: ignore[arg-type]
        if use_k:
            step = 1e-7
            jac[:3, 4] = (np.array(moved(self.state, k_f + step, k_l)) - base) / step
            jac[:3, 5] = (np.array(moved(self.state, k_f, k_l + step)) - base) / step
        travel = abs(follower[0]) + abs(leader[0])
        turn = abs(follower[2]) + abs(leader[2])
        q_pos = (n.odometry_position_sigma_cm_per_sqrt_s * noise_scale) ** 2 * dt_s
        q_pos += (n.odometry_slip_fraction * travel) ** 2
        q_psi = (math.radians(n.odometry_heading_sigma_deg_per_sqrt_s) * noise_scale) ** 2 * dt_s
        q_psi += (n.odometry_turn_fraction * turn) ** 2
        q = np.diag(_pose_vector(q_pos, q_pos, q_psi))
        # Each robot may curve without knowing it (unequal tyres: its own counters say
        # straight). The follower's unseen turn swings the leader sideways by x·δθ as well
        # as tilting it, the leader's only tilts it: so a tilt the rays see also moves
        # the lateral estimate, by the share the follower's turn likely had in it.
        x, y, _ = base
        white = n.residual_curvature_deg_per_m if use_k else n.unseen_curvature_deg_per_m
        curve = math.radians(white) / 100.0
        sig_f = curve * abs(follower[0])
        sig_l = curve * abs(leader[0])
        g_f = _pose_vector(y, -x, -1.0)
        g_l = _pose_vector(0.0, 0.0, 1.0)
        q += sig_f**2 * np.outer(g_f, g_f) + sig_l**2 * np.outer(g_l, g_l)
        if use_k:
            walk = math.radians(n.unseen_curvature_walk_deg_per_m_per_sqrt_m) / 100.0
            q[4, 4] = walk**2 * abs(follower[0]) / 100.0
            q[5, 5] = walk**2 * abs(leader[0]) / 100.0
        self.cov = jac @ self.cov @ jac.T + q
        self.state = base

    def _scalar_update(
        self,
        index: int,
        value: float,
        sigma: float,
        gate: float | None,
        along: bool = False,
        face: Surface | None = None,
    ) -> bool:
        """One scalar EKF update of ray ``index``'s range (its along-face hit if ``along``).

        ``face``: the leader's face the ray is taken to see (default: the
        formation's). Returns False if the ray cannot hit the face's line or
        the innovation exceeds ``gate`` sigmas (None: no gate).
        """
        kind = 1 if along else 0
        surface = self.geometry.surface if face is None else face

        def h(state: State) -> float | None:
            hit = ray_hit(self.geometry.rays[index], surface, state)
            return None if hit is None else hit[kind]

        # A range reads s1 − b/2 + c or s2 + b/2 + c; an along-face position has no bias.
        biases = () if along else ((_BIAS, -0.5 if index == 0 else 0.5), (_PAIR_OFFSET, 1.0))
        return self._generic_update(h, value, sigma, gate, biases)

    def update(self, readings: tuple[int | None, int | None]) -> UpdateReport:
        """Correct with one pair of readings; None means the ray saw nothing (out of range)."""
        report = UpdateReport([False, False], [False, False], [False, False])
        # A Sharp that reads far beyond the face, while its partner reads the face, has
        # passed the face's edge and sees what lies behind: that is an edge, not a range.
        beyond = [self._beyond(i, v) for i, v in enumerate(readings)]
        if beyond[0] != beyond[1] and None not in readings:
            readings = tuple(None if b else v for b, v in zip(beyond, readings, strict=True))  # type: ignore[assignment]
        for i, value in enumerate(readings):
            if value is None:
                continue
            sigma = self.range_sigma_cm(value)
            # Data association: the rear plate (beside: the flank), another face of the
            # leader when it has turned, or — if the ray should pass it by — the
            # formation's face's line, whose misses the edge updates explain.
            face = associate(self.geometry.rays[i], self.geometry, self.state)
            if face is self.geometry.surface:
                face = None
            self.faces[i] = "" if face is None else _face_name(self.geometry, face)
            if self._scalar_update(i, float(value), sigma, self.noise.gate_sigma, face=face):
                report.used[i] = True
                self._spike_runs[i] = 0
                continue
            self._spike_runs[i] += 1
            report.spikes[i] = True
            if self._spike_runs[i] >= self.noise.spike_accept_after:
                # Persistent "spikes" are a real change: widen belief and take it.
                self.cov[:3, :] *= 3.0
                self.cov[:, :3] *= 3.0
                self._spike_runs[i] = 0
                report.used[i] = self._scalar_update(i, float(value), sigma, None, face=face)
        for i, value in enumerate(readings):
            other = readings[1 - i]
            if value is None and other is not None:
                report.edge[i] = self._edge_update(i)
            elif value is not None:
                self._blank_runs[i] = 0
        if all(report.used):
            self._on_face_update()
        return report

    def back_update(
        self, value_cm: int, motion: Callable[[State], State] | None = None
    ) -> bool | None:
        """Correct with the leader's rear ranger (ff) reading the follower's front.

        ``motion``: maps the estimate to the pose when ff was read (both robots'
        tracks between the two packets; None: the same instant). Returns None when
        ff is not expected on the follower's front (no such view, the front turned
        too far, or the hit near a corner), else whether the reading passed the gate.
        """
        if not self.initialized:
            return None
        margin = self.noise.back_edge_margin_cm
        face = self.geometry.follower_face

        def h(state: State) -> float | None:
            hit = back_hit(self.geometry, state if motion is None else motion(state))
            return None if hit is None else hit[0]

        at = self.state if motion is None else motion(self.state)
        hit = back_hit(self.geometry, at)
        if face is None or hit is None or abs(hit[1]) > face.half_length_cm - margin:
            return None
        sigma = self.range_sigma_cm(value_cm)
        gate = self.noise.gate_sigma
        return self._generic_update(
            h, float(value_cm), sigma, gate, ((_BACK_BIAS, 1.0),), consistency=False
        )

    def _beyond(self, index: int, value: int | None) -> bool:
        """Does ``value`` lie well past where ray ``index`` should meet the leader?"""
        if value is None:
            return False
        hit = self.predicted()[index]
        if hit is None:
            return False
        # The estimate's own spread along the ray (behind x, beside y) widens the margin.
        ray = self.geometry.rays[index]
        var = ray.dir_x**2 * self.cov[0, 0] + ray.dir_y**2 * self.cov[1, 1]
        spread = float(np.sqrt(max(var, 0.0)))
        sigma = math.hypot(self.range_sigma_cm(hit[0]), spread)
        excess = value - hit[0] - self.pair_offset_cm
        return excess > self.noise.gate_sigma * sigma + self.noise.beyond_margin_cm

    def _on_face_update(self) -> None:
        """Both rays hit the face, so its centre lies within ± (half − spacing/2) of theirs.

        That is a bound, not a measurement: folding it in as a Gaussian at every
        update would pull the (unobservable) along-face coordinate to the centre
        again and again and overrule the motion model. So it acts only when the
        estimate has left the band, pulling it back to the band's edge.
        """
        hits = self.predicted()
        if hits[0] is None or hits[1] is None:
            return
        spacing = pair_spacing_cm(self.geometry)
        band = max(self.geometry.surface.half_length_cm - spacing / 2, 1.0)
        mean_along = (hits[0][1] + hits[1][1]) / 2
        if abs(mean_along) > band:
            self._mean_along_update(math.copysign(band, mean_along), self.noise.edge_sigma_cm)

    def _mean_along_update(self, value: float, sigma: float) -> None:
        """Scalar update of the mean along-face position of both rays' hits."""

        def h(state: State) -> float | None:
            hits = [ray_hit(r, self.geometry.surface, state) for r in self.geometry.rays]
            return None if None in hits else (hits[0][1] + hits[1][1]) / 2  # type: ignore[index]

        self._generic_update(h, value, sigma)

    def _generic_update(
        self,
        h,
        value: float,
        sigma: float,
        gate: float | None = None,
        biases: Sequence[tuple[int, float]] = (),
        consistency: bool = True,
    ) -> bool:
        """EKF scalar update: ``value`` = h(pose) + Σ coefficient · offset state over
        ``biases`` ((state index, coefficient) pairs; numeric Jacobian in pose).

        Returns False if ``h`` is undefined there or the innovation exceeds
        ``gate`` sigmas (None: no gate). A gated update with ``consistency`` keeps
        its normalised innovation for the divergence check (the pair's ranges).
        """
        base = h(self.state)
        if base is None:
            return False
        row = np.zeros(_STATES)
        for index, coefficient in biases:
            row[index] = coefficient
        for k in range(3):
            bumped = list(self.state)
            bumped[k] += 1e-4
            other = h(tuple(bumped))
            if other is None:
                return False
            row[k] = (other - base) / 1e-4
        now = np.array(
            [
                *self.state,
                self.bias_cm,
                *self.curvature_per_cm,
                self.back_bias_cm,
                self.pair_offset_cm,
            ]
        )
        innovation = value - base - float(row[3:] @ now[3:])
        s_var = float(row @ self.cov @ row) + sigma**2
        if gate is not None and consistency:
            self.nis.append(innovation**2 / s_var)
        if gate is not None and innovation**2 > gate**2 * s_var:
            return False
        gain = self.cov @ row / s_var
        new = now + gain * innovation
        self.state = (float(new[0]), float(new[1]), float(new[2]))
        self.bias_cm = float(new[_BIAS])
        self.curvature_per_cm = [float(new[4]), float(new[5])]
        self.back_bias_cm = float(new[_BACK_BIAS])
        self.pair_offset_cm = float(new[_PAIR_OFFSET])
        self.cov = (np.eye(_STATES) - np.outer(gain, row)) @ self.cov
        self.cov = (self.cov + self.cov.T) / 2
        return True

    def _edge_update(self, index: int) -> bool:
        """Ray ``index`` sees nothing while its partner sees the face: it is past the edge."""
        hits = self.predicted()
        mine, partner = hits[index], hits[1 - index]
        if mine is None or partner is None:
            return False
        n = self.noise
        limit = self.geometry.surface.half_length_cm
        side = 1.0 if mine[1] >= partner[1] else -1.0
        # A lone blank reading is as likely a spike (an out-of-range voltage) as an
        # edge; a real edge stays blank, so it must repeat before it moves the estimate.
        self._blank_runs[index] += 1
        further = n.edge_push_cm * max(0, self._blank_runs[index] - n.edge_confirm_readings)
        past = 1.0 + min(further, n.edge_push_max_cm)
        if side * mine[1] >= limit + past:
            return False  # already believed that far off the face
        if self._blank_runs[index] < n.edge_confirm_readings:
            return False
        target = side * (limit + past)
        return self._scalar_update(index, target, self.noise.edge_sigma_cm, None, along=True)

    def divergent(self) -> bool:
        """The last readings are far from what the estimate predicts, persistently.

        One spike moves the median of the window not at all; an estimate that
        has locked onto the wrong pose (a spiked start, the leader's side taken
        for its plate) keeps every innovation large.
        """
        if len(self.nis) < self.nis.maxlen:  # type: ignore[operator]
            return False
        return statistics.median(self.nis) > self.noise.divergence_median_nis

    def steering_curvatures_per_cm(self) -> tuple[float, float]:
        """The follower's and the leader's unseen curvature (rad/cm) to steer by: each
        state shrunk by k² / (k² + σ²), so a state the readings have not yet pinned
        down (the prior, a nominal plant's noise) steers by little, a learned one by
        nearly all of it. Without the states: (0, 0)."""
        if not self.noise.curvature_states:
            return 0.0, 0.0
        shrunk = []
        for k, var in zip(self.curvature_per_cm, (self.cov[4, 4], self.cov[5, 5]), strict=True):
            shrunk.append(k**3 / (k**2 + float(var)) if k else 0.0)
        return shrunk[0], shrunk[1]

    def std(self) -> tuple[float, float, float]:
        """Standard deviations of x_cm, y_cm, heading_deg."""
        d = np.sqrt(np.clip(np.diag(self.cov)[:3], 0.0, None))
        return float(d[0]), float(d[1]), math.degrees(float(d[2]))

"""The simulated polygon: robots, their bodies, sensors and firmware, on a virtual clock.

Pure: :meth:`World.step` advances virtual time (``world.now_s``) by the
``dt_s`` it is given; nothing here reads the clock, sleeps or does I/O. The
same seed gives the same run, byte for byte.

Each sub-step (≤ ``max_step_s``, 10 ms by default): every robot's firmware runs
to the new time and reports its wheel travel; the bodies move; overlapping
bodies are put back where they were and their wheels stall (contact *events*
are counted in :attr:`World.collisions`); rangers due for a refresh (~26 Hz)
are ray-cast in one vectorised batch and their noisy readings handed to the
firmware.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from emir_console.controllers.types import REFERENCE_GAP_CM
from emir_console.robots import robot_colour
from emir_console.sim.firmware import OUTPUT_BUFFER_BYTES, Firmware
from emir_console.sim.model import (
    Pose,
    RobotParams,
    advance_pose,
    body_corners,
    separation_m,
    wrap_angle_rad,
)
from emir_console.sim.sensors import RayBundle, SensorBank, cast_rays, cone_offsets_rad
from emir_console.sim.variation import vary_params

FORMATIONS = ("behind", "beside")


def start_placement(formation: str) -> str:
    """How simulated robots start for a formation (off, behind or beside): side by side
    beside, else in a column."""
    return "beside" if formation == "beside" else "behind"


CONTACT_M = 0.003
"""Bodies closer than this are in contact."""
RELEASE_M = 0.01
"""A contact ends once the bodies are this far apart (hysteresis)."""
FACE_TOLERANCE_M = 0.005
"""A ranger's hit within this of a face (or of its ends) is on that face."""

Wall = tuple[float, float, float, float]
"""A wall segment (x1, y1, x2, y2) in metres."""


@dataclass(frozen=True)
class WorldConfig:
    """Everything that sets up a world; defaults are the doc's decisions."""

    robots: tuple[str, ...] = ("red", "blue")
    """Robot names; the first leads, each next one follows the previous."""
    formation: str = "behind"
    """"behind": a column along +x; "beside": each robot on the previous one's left."""
    gap_cm: float = REFERENCE_GAP_CM
    """Start gap between facing body faces."""
    start_gap_error_cm: float = 0.0
    """Added to each follower's start gap."""
    start_lateral_error_cm: float = 0.0
    """Each follower's start offset across the formation: behind, + = to the left;
    beside, + = ahead."""
    start_heading_error_deg: float = 0.0
    """Each follower's start heading error, + = counter-clockwise."""
    walls: tuple[Wall, ...] = ()
    """Wall segments, metres."""
    arena_size_m: tuple[float, float] | None = None
    """If given, a rectangular arena (x size, y size) centred on the start formation."""
    seed: int = 0
    """Seed of every random draw (sensor noise, gain errors)."""
    status_rate_hz: float = 10.0
    long_status: bool = True
    """34-digit status packets if True, else the manual's 30-digit form."""
    params: Mapping[str, RobotParams] = field(default_factory=dict)
    """Per-robot parameters; robots not named get :class:`RobotParams` defaults
    (or a varied plant, with ``vary_seed``)."""
    vary_seed: int | None = None
    """If given, robots not named in ``params`` get a varied plant,
    :func:`~emir_console.sim.variation.vary_params` (seed, robots); None = nominal."""
    max_step_s: float = 0.01
    """Largest physics sub-step."""
    radio_latency_s: float = 0.0
    """Each way, the radio's delay: bytes written reach the robot, and bytes it sends
    reach the console, this much later (Bluetooth serial: tens of milliseconds). The
    console cannot see it: its packets are older than they look."""

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("a world needs at least one robot")
        if len(set(self.robots)) != len(self.robots):
            raise ValueError(f"robot names must be unique, got {', '.join(self.robots)}")
        if self.formation not in FORMATIONS:
            raise ValueError(f"formation must be behind or beside, got {self.formation!r}")
        if self.max_step_s <= 0:
            raise ValueError("max_step_s must be > 0")
        if not 0.0 <= self.radio_latency_s <= 1.0:
            raise ValueError(f"radio_latency_s must be 0..1 s, got {self.radio_latency_s!r}")
        if self.vary_seed is not None and (
            isinstance(self.vary_seed, bool)
            or not isinstance(self.vary_seed, int)
            or self.vary_seed < 0
        ):
            raise ValueError(
                f"vary_seed must be None or a whole number >= 0, got {self.vary_seed!r}"
            )

    def robot_params(self) -> dict[str, RobotParams]:
        """Every robot's parameters, in robot order: ``params``, else varied or default."""
        varied = {} if self.vary_seed is None else vary_params(self.vary_seed, self.robots)
        return {
            name: self.params[name] if name in self.params else varied.get(name, RobotParams())
            for name in self.robots
        }


@dataclass(frozen=True, slots=True)
class FormationTruth:
    """True formation errors of a follower with respect to its leader.

    behind: gap along the follower's heading from its front face to the centre
    of the leader's rear edge; bearing of that point seen from the centre of
    the follower's front face (0 = dead ahead, + = to the left); lateral = its
    offset to the left of the follower's centre line.

    beside: gap along the follower's rightward axis from its right face to the
    centre of the leader's left side; bearing of that point seen from the
    centre of the follower's right face (0 = straight right, + = ahead);
    lateral = how far ahead of the follower's centre it lies.

    heading_error_deg: leader heading minus follower heading, + = leader turned
    counter-clockwise.

    pair_on_plate: both rangers of the formation's pair (bb/cc behind, dd/ee beside)
    read the leader's rear plate (behind) or left side (beside): the nearest thing in
    each beam is on that face, not on the leader's other faces, nor elsewhere.
    """

    gap_cm: float
    bearing_deg: float
    lateral_cm: float
    heading_error_deg: float
    pair_on_plate: bool = True
    axis_gap_cm: float | None = None
    """The gap along the middle of the formation pair (the follower's centre line),
    from its face to the leader's plate line: what the two rangers' mean measures.
    Differs from ``gap_cm`` by lateral × tan(heading error) when the follower sits to
    one side of a turned leader."""


@dataclass(frozen=True, slots=True)
class RayView:
    """One ranger's beam as truth for an arena view: from the sensor to what it sees."""

    sensor: str
    origin_xy: tuple[float, float]
    end_xy: tuple[float, float]
    """Nearest hit, or the end of the central ray at the sharp model's range."""
    length_m: float
    """inf if nothing is hit within range."""


class _Robot:
    """The world's record of one robot: body pose, firmware, sensors."""

    __slots__ = (
        "bank",
        "firmware",
        "index",
        "local_dirs",
        "local_origins",
        "name",
        "next_sample_s",
        "params",
        "pose",
    )

    def __init__(
        self,
        index: int,
        name: str,
        params: RobotParams,
        pose: Pose,
        firmware: Firmware,
        bank: SensorBank,
    ) -> None:
        self.index = index
        self.name = name
        self.params = params
        self.pose = pose
        self.firmware = firmware
        self.bank = bank
        self.next_sample_s = 0.0
        offsets = cone_offsets_rad(params.sharp)
        origins, dirs = [], []
        for s in params.sensor_layout.sensors:
            base = math.radians(s.angle_deg)
            for off in offsets:
                origins.append((s.x_m, s.y_m))
                dirs.append((math.cos(base + off), math.sin(base + off)))
        self.local_origins = np.array(origins)
        self.local_dirs = np.array(dirs)


class World:
    """Any number of simulated eMIR robots on one virtual clock."""

    def __init__(self, config: WorldConfig | None = None, **overrides: object) -> None:
        if config is None:
            config = WorldConfig(**overrides)  # type: ignore[arg-type]
        elif overrides:
            raise TypeError("pass either a WorldConfig or keyword options, not both")
        self.config = config
        self.now_s = 0.0
        self.collisions = 0
        """Robot–robot contact events (a lasting contact counts once)."""
        self.wall_collisions = 0
        """Robot–wall contact events."""
        self._contact: set[tuple[int, int]] = set()
        seeds = np.random.SeedSequence(config.seed).spawn(len(config.robots))
        self._params = config.robot_params()
        self._robots: list[_Robot] = []
        for i, (name, pose) in enumerate(zip(config.robots, self._start_poses(), strict=True)):
            params = self._params[name]
            fw = Firmware(
                params, status_rate_hz=config.status_rate_hz, long_status=config.long_status
            )
            bank = SensorBank(params.sharp, np.random.default_rng(seeds[i]))
            self._robots.append(_Robot(i, name, params, pose, fw, bank))
        self._by_name = {r.name: r for r in self._robots}
        self._to_robot: dict[str, deque[tuple[float, bytes]]] = {n: deque() for n in config.robots}
        self._from_robot: dict[str, deque[tuple[float, bytes]]] = {
            n: deque() for n in config.robots
        }
        """With a radio latency: bytes in flight, each with the time it arrives."""
        walls = list(config.walls)
        if config.arena_size_m is not None:
            walls += self._arena_walls(*config.arena_size_m)
        self.walls: tuple[Wall, ...] = tuple(walls)
        self._wall_a = np.array([(w[0], w[1]) for w in walls]).reshape(-1, 2)
        self._wall_b = np.array([(w[2], w[3]) for w in walls]).reshape(-1, 2)
        self._wall_polys = [[(w[0], w[1]), (w[2], w[3])] for w in walls]
        self._wall_contact: set[tuple[int, int]] = set()
        self._sample_sensors([r for r in self._robots])

    # ----------------------------------------------------------------- setup

    def _start_poses(self) -> list[Pose]:
        c = self.config
        poses: list[Pose] = []
        for name in c.robots:
            params = self._params[name]
            if not poses:
                poses.append(Pose())
                continue
            prev = poses[-1]
            prev_params = self._params[c.robots[len(poses) - 1]]
            gap_m = (c.gap_cm + c.start_gap_error_cm) / 100
            lateral_m = c.start_lateral_error_cm / 100
            if c.formation == "behind":
                back = prev_params.length_m / 2 + gap_m + params.length_m / 2
                x, y = prev.to_world(-back, lateral_m)
            else:
                side = prev_params.width_m / 2 + gap_m + params.width_m / 2
                x, y = prev.to_world(lateral_m, side)
            heading = wrap_angle_rad(prev.heading_rad + math.radians(c.start_heading_error_deg))
            poses.append(Pose(x, y, heading))
        return poses

    def _arena_walls(self, size_x_m: float, size_y_m: float) -> list[Wall]:
        poses = self._start_poses()
        cx = sum(p.x_m for p in poses) / len(poses)
        cy = sum(p.y_m for p in poses) / len(poses)
        x0, x1 = cx - size_x_m / 2, cx + size_x_m / 2
        y0, y1 = cy - size_y_m / 2, cy + size_y_m / 2
        return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]

    # ----------------------------------------------------------------- access

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self._robots)

    def colour(self, name: str) -> str:
        """The robot's top-plate colour (a palette colour for a name not a colour's)."""
        return robot_colour(name)

    def _robot(self, name: str) -> _Robot:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no robot named {name!r}; robots: {', '.join(self.names)}") from None

    def firmware(self, name: str) -> Firmware:
        return self._robot(name).firmware

    def params(self, name: str) -> RobotParams:
        return self._robot(name).params

    def pose(self, name: str) -> Pose:
        """Ground-truth pose."""
        return self._robot(name).pose

    def set_pose(self, name: str, pose: Pose) -> None:
        """Place a robot (tests, scenarios); no collision check."""
        self._robot(name).pose = pose

    def write(self, name: str, data: bytes) -> None:
        """Bytes from the console to robot ``name``, arriving now (or after the latency)."""
        robot = self._robot(name)
        if self.config.radio_latency_s > 0:
            self._to_robot[name].append((self.now_s + self.config.radio_latency_s, bytes(data)))
            return
        robot.firmware.receive(bytes(data), self.now_s)

    def read(self, name: str) -> bytes:
        """Bytes robot ``name`` has sent since the last read (that have arrived)."""
        robot = self._robot(name)
        if self.config.radio_latency_s <= 0:
            return robot.firmware.read()
        self._radio_out(robot)
        arrived, flight = bytearray(), self._from_robot[name]
        while flight and flight[0][0] <= self.now_s + 1e-12:
            arrived += flight.popleft()[1]
        return bytes(arrived)

    def _radio_out(self, robot: _Robot) -> None:
        """Put what the robot has sent by now in flight."""
        sent = robot.firmware.read()
        if not sent:
            return
        flight = self._from_robot[robot.name]
        flight.append((self.now_s + self.config.radio_latency_s, sent))
        # A reader that lags gets no more than the firmware itself would keep for it.
        held = sum(len(data) for _, data in flight)
        while held > OUTPUT_BUFFER_BYTES and len(flight) > 1:
            held -= len(flight.popleft()[1])

    def commands_received(self, name: str) -> int:
        return self._robot(name).firmware.commands_total

    # ----------------------------------------------------------------- time

    def step(self, dt_s: float) -> None:
        """Advance virtual time by ``dt_s`` (in sub-steps of at most ``max_step_s``)."""
        if dt_s < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        end = self.now_s + dt_s
        h = self.config.max_step_s
        while self.now_s < end - 1e-12:
            t = min(end, self.now_s + h)
            if end - t < 1e-9:
                t = end
            self._substep(t)

    def run_until(self, t_s: float) -> None:
        """Advance to virtual time ``t_s``."""
        self.step(max(0.0, t_s - self.now_s))

    def _substep(self, t: float) -> None:
        robots = self._robots
        old = [r.pose for r in robots]
        new = []
        for r in robots:
            dl, dr = r.firmware.tick(t)
            if dl == 0.0 and dr == 0.0:
                new.append(r.pose)
            else:
                new.append(advance_pose(r.pose, dl, dr, r.params.track_m))
        self.now_s = t
        blocked = self._resolve_contacts(old, new)
        for r, pose in zip(robots, new, strict=True):
            r.pose = pose
        if self.config.radio_latency_s > 0:
            # In flight, by the substep: what has arrived by t reaches the robot at t
            # (its firmware is there already, so no wheel travel goes uncounted).
            for r in robots:
                flight = self._to_robot[r.name]
                while flight and flight[0][0] <= t + 1e-12:
                    r.firmware.receive(flight.popleft()[1], t)
                self._radio_out(r)
        for i in blocked:
            robots[i].firmware.drive.block()
        due = [r for r in robots if t >= r.next_sample_s - 1e-12]
        if due:
            self._sample_sensors(due)

    # ----------------------------------------------------------------- contacts

    def _resolve_contacts(self, old: list[Pose], new: list[Pose]) -> set[int]:
        """Put back robots whose move would overlap; count new contact events."""
        robots = self._robots
        blocked: set[int] = set()
        touching: set[tuple[int, int]] = set()
        wall_touching: set[tuple[int, int]] = set()
        for _ in range(len(robots) + 1):
            corners = [
                body_corners(p, r.params.length_m, r.params.width_m)
                for p, r in zip(new, robots, strict=True)
            ]
            changed = False
            for i in range(len(robots)):
                for j in range(i + 1, len(robots)):
                    reach = robots[i].params.half_diagonal_m + robots[j].params.half_diagonal_m
                    if (
                        math.hypot(new[i].x_m - new[j].x_m, new[i].y_m - new[j].y_m)
                        > reach + RELEASE_M
                    ):
                        continue
                    gap = separation_m(corners[i], corners[j])
                    if gap < CONTACT_M:
                        touching.add((i, j))
                    if gap > 0:
                        continue
                    for k in self._revert_order(i, j, old, new):
                        new[k] = old[k]
                        blocked.add(k)
                        corners[k] = body_corners(
                            old[k], robots[k].params.length_m, robots[k].params.width_m
                        )
                        if separation_m(corners[i], corners[j]) > 0:
                            break
                    changed = True
                for w, wall in enumerate(self._wall_polys):
                    gap = separation_m(corners[i], wall)
                    if gap < CONTACT_M:
                        wall_touching.add((i, w))
                    if gap <= 0 and new[i] is not old[i]:
                        new[i] = old[i]
                        blocked.add(i)
                        corners[i] = body_corners(
                            old[i], robots[i].params.length_m, robots[i].params.width_m
                        )
                        changed = True
            if not changed:
                break
        self.collisions += len(touching - self._contact)
        self.wall_collisions += len(wall_touching - self._wall_contact)
        self._contact = touching | {c for c in self._contact if self._near(c, new)}
        self._wall_contact = wall_touching
        return blocked

    def _near(self, pair: tuple[int, int], poses: list[Pose]) -> bool:
        i, j = pair
        ri, rj = self._robots[i], self._robots[j]
        a = body_corners(poses[i], ri.params.length_m, ri.params.width_m)
        b = body_corners(poses[j], rj.params.length_m, rj.params.width_m)
        return separation_m(a, b) < RELEASE_M

    @staticmethod
    def _revert_order(i: int, j: int, old: list[Pose], new: list[Pose]) -> list[int]:
        """Put back first the robot that moved more toward the other."""

        def approach(k: int, other: int) -> float:
            dx, dy = new[k].x_m - old[k].x_m, new[k].y_m - old[k].y_m
            tx, ty = old[other].x_m - old[k].x_m, old[other].y_m - old[k].y_m
            return dx * tx + dy * ty

        first, second = (i, j) if approach(i, j) >= approach(j, i) else (j, i)
        return [k for k in (first, second) if new[k] is not old[k]] or [first, second]

    # ----------------------------------------------------------------- sensors

    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All surfaces a ray can hit: 4 edges per robot, then the walls."""
        a_list, b_list, owner = [], [], []
        for r in self._robots:
            c = body_corners(r.pose, r.params.length_m, r.params.width_m)
            for k in range(4):
                a_list.append(c[k])
                b_list.append(c[(k + 1) % 4])
                owner.append(r.index)
        seg_a = np.vstack([np.array(a_list), self._wall_a])
        seg_b = np.vstack([np.array(b_list), self._wall_b])
        seg_owner = np.array(owner + [-1] * len(self._wall_a), dtype=np.int64)
        return seg_a, seg_b, seg_owner

    def _bundle(self, robots: Sequence[_Robot]) -> RayBundle:
        origins, dirs, owner = [], [], []
        for r in robots:
            c, s = math.cos(r.pose.heading_rad), math.sin(r.pose.heading_rad)
            rot = np.array([[c, -s], [s, c]])
            origins.append(r.local_origins @ rot.T + (r.pose.x_m, r.pose.y_m))
            dirs.append(r.local_dirs @ rot.T)
            owner.append(np.full(len(r.local_dirs), r.index, dtype=np.int64))
        return RayBundle(np.vstack(origins), np.vstack(dirs), np.concatenate(owner))

    def _true_lengths(self, robots: Sequence[_Robot]) -> tuple[RayBundle, np.ndarray]:
        bundle = self._bundle(robots)
        seg_a, seg_b, seg_owner = self._segments()
        sharp = robots[0].params.sharp
        lengths = cast_rays(
            bundle, seg_a, seg_b, seg_owner, sharp.max_range_m, sharp.max_incidence_deg
        )
        return bundle, lengths

    def _sample_sensors(self, robots: Sequence[_Robot]) -> None:
        """One ranger refresh for ``robots`` (all at this instant), then hold."""
        for r in robots:  # keep the schedule (not now + period): 26 Hz on average
            r.next_sample_s = max(r.next_sample_s + r.params.sharp.period_s, self.now_s)
        active = [r for r in robots if r.firmware.powered and r.firmware.sensors_on]
        if not active:
            return
        _, lengths = self._true_lengths(active)
        start = 0
        for r in active:
            n = len(r.local_dirs)
            per_sensor = lengths[start : start + n].reshape(6, -1).min(axis=1)
            start += n
            r.firmware.set_readings(r.bank.sample(per_sensor * 100.0))

    def true_distances_cm(self, name: str) -> tuple[float, ...]:
        """What each ranger's beam truly hits (nearest over its cone), cm; inf = nothing."""
        _, lengths = self._true_lengths([self._robot(name)])
        return tuple(float(x) * 100 for x in lengths.reshape(6, -1).min(axis=1))

    def rays(self, name: str) -> list[RayView]:
        """Each ranger's nearest true hit, for drawing an arena view."""
        robot = self._robot(name)
        bundle, lengths = self._true_lengths([robot])
        per = lengths.reshape(6, -1)
        origins = bundle.origins.reshape(6, -1, 2)
        dirs = bundle.directions.reshape(6, -1, 2)
        out = []
        mid = per.shape[1] // 2
        for k, spec in enumerate(robot.params.sensor_layout.sensors):
            j = int(np.argmin(per[k]))
            length = float(per[k, j])
            if not math.isfinite(length):
                j, reach = mid, robot.params.sharp.max_range_m
            else:
                reach = length
            o = origins[k, j]
            end = o + dirs[k, j] * reach
            out.append(
                RayView(
                    spec.name, (float(o[0]), float(o[1])), (float(end[0]), float(end[1])), length
                )
            )
        return out

    # ----------------------------------------------------------------- truth

    @staticmethod
    def _sees_face(ray: RayView, pose: Pose, params: RobotParams, face: str) -> bool:
        """The ranger's nearest hit is on the leader's rear plate or left side (its
        corners included), not on another face, another body or nothing."""
        if not math.isfinite(ray.length_m):
            return False
        x, y = pose.to_local(*ray.end_xy)
        half_l, half_w = params.length_m / 2, params.width_m / 2
        if face == "rear":
            return abs(x + half_l) <= FACE_TOLERANCE_M and abs(y) <= half_w + FACE_TOLERANCE_M
        return abs(y - half_w) <= FACE_TOLERANCE_M and abs(x) <= half_l + FACE_TOLERANCE_M

    def formation_error(self, follower: str, leader: str, formation: str) -> FormationTruth:
        """True errors of ``follower`` holding ``formation`` on ``leader`` (see FormationTruth)."""
        f, lead = self._robot(follower), self._robot(leader)
        fp, lp = f.pose, lead.pose
        heading_error = math.degrees(wrap_angle_rad(lp.heading_rad - fp.heading_rad))
        theta = math.radians(heading_error)
        seen = {ray.sensor: ray for ray in self.rays(follower)}
        if formation == "behind":
            qx, qy = fp.to_local(*lp.to_world(-lead.params.length_m / 2, 0.0))
            ahead = qx - f.params.length_m / 2
            on_plate = all(self._sees_face(seen[n], lp, lead.params, "rear") for n in ("bb", "cc"))
            return FormationTruth(
                gap_cm=ahead * 100,
                bearing_deg=math.degrees(math.atan2(qy, ahead)),
                lateral_cm=qy * 100,
                heading_error_deg=heading_error,
                pair_on_plate=on_plate,
                axis_gap_cm=(ahead + qy * math.tan(theta)) * 100,
            )
        if formation == "beside":
            qx, qy = fp.to_local(*lp.to_world(0.0, lead.params.width_m / 2))
            right = -qy - f.params.width_m / 2
            on_plate = all(self._sees_face(seen[n], lp, lead.params, "left") for n in ("dd", "ee"))
            return FormationTruth(
                gap_cm=right * 100,
                bearing_deg=math.degrees(math.atan2(qx, right)),
                lateral_cm=qx * 100,
                heading_error_deg=heading_error,
                pair_on_plate=on_plate,
                axis_gap_cm=(right + qx * math.tan(theta)) * 100,
            )
        raise ValueError(f"formation must be behind or beside, got {formation!r}")

"""The guard: a veto under every controller, from the raw ranger readings alone.

Pure: no I/O, no clock (time arrives as ``now_s``). Modelled on Nav2's
collision monitor: it sits last before the motors and trusts no estimate.

* **Stop** — a ranger facing the direction of travel reads at or below
  ``stop_cm``: no motion toward it (backing away and turning stay allowed).
  Readings in ``10…fold_cm`` count as "may be nearer than it says" (the
  Sharp's fold-back: closer than ~7 cm it reads *farther*), so such a
  reading latches the ranger as near until the readings recede
  continuously, as a real object does; a jump from near to far is what
  fold-back looks like and keeps the latch.
* **Slow** — between ``stop_cm`` and ``slow_cm`` the speed toward it is
  scaled down linearly, and wherever the closing speed (two successive
  readings) projects contact sooner than ``time_to_contact_s`` the speed
  is scaled by the time left: the faster it closes, the slower it may go.
* **Spikes** — as Nav2's ``min_points``: a near reading counts only when a
  second ranger agrees or the same ranger said so on its previous sample.
* **Blind time** — a follower whose formation pair sees nothing may drive
  forward on prediction for at most ``prediction_max_s``, and on one
  ranger of the pair for at most ``single_ranger_max_s``.
* **Turns** — no turn that swings a corner into what a side ranger sees
  near (``turn_hazards``); no forward while the side nears at the nose
  (dd near and nearer than ee), no reversing while it nears at the tail
  (ee near and nearer than dd); near something only one ranger sees, no
  forward surge above the speed the robot reports.
* **The predecessor** — :meth:`Guard.successor_near` lets a follower's raw
  readings forbid its predecessor to move toward it (the loop applies it):
  the leader has one rear ranger and none on its left. Beside, a follower
  whose nose is angled across the leader's path (its dd near, clearly
  nearer than its ee) stops the leader driving on into it.

* **No overtaking** — :func:`overtake_limit` (the loop applies it, behind): a
  follower whose pair reads its predecessor within ``overtake_near_cm`` may be sent
  at most ``overtake_margin_pct`` above the predecessor's command. From the raw
  readings and the two commands alone: the thesis's follower at 100 % overtook a
  leader at 60 % from 21 cm, and hit it when it stopped.

Every activation is returned as a short sentence for the snapshot, the log
and the screen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from emir_console.protocol import Telemetry

RANGER_NAMES = ("aa", "bb", "cc", "dd", "ee", "ff")
"""The six rangers by their status fields, as the operator knows them."""


@dataclass(frozen=True)
class GuardConfig:
    """Zones, in cm and s, and which rangers face where (indices into ``distances_cm``)."""

    front: tuple[int, ...] = (0, 1, 2)
    """aa (front-left corner), bb, cc: what forward motion approaches."""
    forward_pair: tuple[int, int] = (1, 2)
    """bb, cc: the forward pair, both on the leader's plate when following behind."""
    rear: tuple[int, ...] = (5,)
    """ff: what reversing approaches."""
    right: tuple[int, ...] = (3, 4)
    """dd, ee: what a turn to the right swings the front-right corner toward."""
    range_min_cm: int = 10
    """Below this a Sharp reading is not a distance (very near, or fold-back)."""
    range_max_cm: int = 80
    """Above this a reading means "nothing seen"."""
    stop_cm: float = 11.0
    """At or below: no motion toward it."""
    fold_cm: float = 12.0
    """At or below: fold-back territory, the object may be nearer than it reads (latched)."""
    slow_cm: float = 13.0
    """Below: speed toward it scaled down, reaching 0 at ``stop_cm``."""
    side_stop_cm: float = 11.0
    """A ranger in ``turn_hazards`` at or below this: no turn that swings toward it."""
    turn_hazards: tuple[tuple[int, int], ...] = ((0, 1), (3, -1), (4, 1))
    """(ranger, the sign of r whose turn swings the body toward what it sees): aa on the
    front-left corner and a left turn (the nose swings left), dd on the right front and a
    right turn (the nose swings right), ee on the right rear and a left turn (the tail
    swings right)."""
    side_pair: tuple[int, int] = (3, 4)
    """The side's (front, rear) rangers: dd, ee."""
    converge_cm: float = 2.0
    """The side's front ranger this much nearer than its rear one: the nose closes in."""
    rear_side: tuple[int, ...] = (4,)
    """Of the turn hazards, the rangers at the body's rear half (their end is the tail)."""
    swing_speed_pct: float = 10.0
    """Moving faster than this, the swinging end is carried away from what it swings at
    (forward for the tail, backward for the nose): no veto."""
    near_cm: float = 15.0
    """Within this, forward speed may not surge…"""
    near_rise_pct: float = 12.0
    """…above the robot's reported speed by more than this (per step)."""
    time_to_contact_s: float = 0.6
    """Closing faster than (distance − stop_cm) / this: speed scaled by the time left."""
    closing_noise_cm_s: float = 4.0
    """Two whole-cm readings a sample apart: closing speeds below this are noise."""
    max_closing_cm_s: float = 80.0
    """Faster than two robots can close on each other (2 × 30 cm/s + 10 %, and
    margin): a reading that shrinks faster than this jumped (a spike, or something
    swept into the beam) — no closing speed; the zones still judge how near it is."""
    max_recede_cm_s: float = 35.0
    """Faster than any robot drives away (30 cm/s + 10 %): a near reading that grows
    faster than this since it was near is fold-back, not an object receding."""
    recede_noise_cm: float = 3.0
    """Allowance for noise when checking that a near reading receded continuously."""
    overtake_near_cm: float = 19.0
    """Behind, a follower whose pair reads its predecessor this near or nearer…"""
    overtake_margin_pct: float = 20.0
    """…may not be sent more than this above the predecessor's own command (the loop
    knows both): a follower at 100 % behind a leader at 60 % closes 12 cm/s, and a stop
    of the leader then leaves its lagging wheels too little room."""
    prediction_max_s: float = 0.6
    """A follower may drive forward this long with neither ranger of its pair on the leader."""
    single_ranger_max_s: float = 1.0
    """…and this long with only one."""


@dataclass(frozen=True)
class GuardResult:
    """The command after the guard, and what the guard did (empty: nothing)."""

    speed_pct: int
    rotation_pct: int
    actions: tuple[str, ...] = ()
    holds_formation: bool = False
    """True if the guard held a follower back because it cannot see well enough to
    follow (blind, one ranger): the leader should wait for it. (A follower held
    back because it is too near is not: the leader driving on opens the gap.)"""

    @property
    def active(self) -> bool:
        return bool(self.actions)


@dataclass
class _Ranger:
    """One ranger's recent history as the guard saw it."""

    last_cm: int | None = None
    last_t_s: float | None = None
    prev_cm: int | None = None
    prev_t_s: float | None = None
    closed_before: bool = False
    """The previous pair of samples showed this ranger closing in too."""
    latched: bool = False
    """Seen at or below fold_cm; near until it recedes continuously."""
    latched_cm: float = 0.0
    latched_t_s: float = 0.0
    """When the ranger last read near."""


@dataclass
class Guard:
    """The veto for one robot; keeps a short memory of its rangers."""

    config: GuardConfig = field(default_factory=GuardConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the rangers' history and the blind timers."""
        self._rangers = [_Ranger() for _ in range(6)]
        self._both_seen_s: float | None = None
        self._any_seen_s: float | None = None
        self._pair: tuple[int, int] | None = None
        self._telemetry: Telemetry | None = None

    # ------------------------------------------------------------- readings

    def _observe(self, now_s: float, tel: Telemetry) -> None:
        cfg = self.config
        for i, ranger in enumerate(self._rangers):
            closing = self._closing_cm_s(ranger)
            ranger.closed_before = closing is not None and closing > 0
            ranger.prev_cm, ranger.prev_t_s = ranger.last_cm, ranger.last_t_s
            ranger.last_cm, ranger.last_t_s = tel.distances_cm[i], now_s
        for group in (cfg.front, cfg.rear, cfg.right):
            for i in group:
                ranger = self._rangers[i]
                near = self._near_value(ranger.last_cm)  # type: ignore[arg-type]
                if near is not None and near <= cfg.fold_cm:
                    if self._confirmed(i, group, cfg.fold_cm):
                        if not ranger.latched or near < ranger.latched_cm:
                            ranger.latched_cm = near
                        ranger.latched, ranger.latched_t_s = True, now_s
                elif ranger.latched:
                    # Release only once the object could really have receded this far:
                    # a jump from near to far is what fold-back looks like.
                    reach = ranger.latched_cm + cfg.recede_noise_cm
                    reach += cfg.max_recede_cm_s * (now_s - ranger.latched_t_s)
                    far = cfg.range_max_cm if near is None else near
                    # A Sharp touching an object still reads something (its output
                    # folds back to ~0.5 V, some 50 cm), not "nothing": "nothing"
                    # twice in a row means the object is gone, whatever the reach.
                    gone = near is None and ranger.prev_cm is not None
                    gone = gone and self._near_value(ranger.prev_cm) is None
                    if far <= reach or gone:
                        ranger.latched = False

    def _near_value(self, reading: int) -> float | None:
        """A reading as a distance, as read (under 10 cm too: near, or nearer than it
        says); None: nothing (past the range)."""
        cfg = self.config
        if reading > cfg.range_max_cm:
            return None
        return float(max(reading, 0))

    def _confirmed(self, index: int, group: tuple[int, ...], limit_cm: float) -> bool:
        """Ranger ``index`` reads at or below ``limit_cm``, and a second source agrees."""
        ranger = self._rangers[index]
        if ranger.last_cm is None:
            return False
        now = self._near_value(ranger.last_cm)
        if now is None or now > limit_cm:
            return False
        # Its own previous sample near as well (an object closing in), or a second
        # ranger in the same zone now: not one spike.
        if ranger.prev_cm is not None:
            before = self._near_value(ranger.prev_cm)
            if before is not None and before <= max(limit_cm + 1.0, self.config.slow_cm):
                return True
        for other in group:
            if other == index or self._rangers[other].last_cm is None:
                continue
            value = self._near_value(self._rangers[other].last_cm)  # type: ignore[arg-type]
            if value is not None and value <= limit_cm:
                return True
        return False

    def _limit(self, group: tuple[int, ...]) -> tuple[float, str | None]:
        """The largest fraction (0…1) of speed allowed toward ``group``, and why."""
        cfg = self.config
        scale, why = 1.0, None
        for i in group:
            ranger = self._rangers[i]
            name = RANGER_NAMES[i]
            if ranger.latched:
                return 0.0, f"stop: {name} read {ranger.latched_cm:.0f} cm (fold-back zone)"
            if ranger.last_cm is None:
                continue
            d = self._near_value(ranger.last_cm)
            if d is None:
                continue
            if d <= cfg.stop_cm and self._confirmed(i, group, cfg.stop_cm):
                return 0.0, f"stop: {name} reads {ranger.last_cm} cm"
            if d < cfg.slow_cm and self._confirmed(i, group, cfg.slow_cm):
                s = max(0.0, (d - cfg.stop_cm) / (cfg.slow_cm - cfg.stop_cm))
                if s < scale:
                    scale, why = s, f"slow {s:.0%}: {name} reads {ranger.last_cm} cm"
            closing = self._closing_cm_s(ranger)
            if (
                closing is not None
                and closing > 0
                and d < cfg.range_max_cm
                and self._closing_confirmed(i, group)
            ):
                time_left = (d - cfg.stop_cm) / closing
                if time_left < cfg.time_to_contact_s:
                    s = max(0.0, time_left / cfg.time_to_contact_s)
                    if s < scale:
                        scale = s
                        why = f"slow {s:.0%}: {name} closing {closing:.0f} cm/s at {d:.0f} cm"
        return scale, why

    def _closing_confirmed(self, index: int, group: tuple[int, ...]) -> bool:
        """Closing in is real when it went on over two sample pairs, or a second ranger
        closes in too (one spike alone is a jump, then a jump back)."""
        if self._rangers[index].closed_before:
            return True
        for other in group:
            if other != index:
                closing = self._closing_cm_s(self._rangers[other])
                # A second ranger's whole-cm flicker is no confirmation: it must close
                # by more than the noise allowance again (2 cm in a 5 Hz step).
                if closing is not None and closing > self.config.closing_noise_cm_s:
                    return True
        return False

    def _closing_cm_s(self, ranger: _Ranger) -> float | None:
        """How fast the reading shrinks, from its last two samples (None: unknown)."""
        if ranger.prev_cm is None or ranger.last_cm is None or ranger.prev_t_s is None:
            return None
        a, b = self._near_value(ranger.prev_cm), self._near_value(ranger.last_cm)
        dt = (ranger.last_t_s or 0.0) - ranger.prev_t_s
        if a is None or b is None or dt <= 0:
            return None
        if a > self.config.slow_cm + 10 and b > self.config.slow_cm + 10:
            return None  # far away: the Sharp's noise there is no closing speed
        if (a - b) / dt > self.config.max_closing_cm_s:
            return None  # a jump, not a closing speed
        return (a - b) / dt - self.config.closing_noise_cm_s

    # ------------------------------------------------------------- step

    def step(
        self,
        now_s: float,
        telemetry: Telemetry | None,
        fresh: bool,
        command: tuple[int, int],
        pair: tuple[int, int] | None = None,
        planned_move: bool = False,
    ) -> GuardResult:
        """The command ``(speed_pct, rotation_pct)`` after the veto.

        ``pair``: the formation pair this robot follows with (None for a robot
        not following anything: only the zones apply). ``fresh``: the
        telemetry is a packet not seen before (history advances only then).
        ``planned_move``: the command is a planned move to the formation's place
        (the leader held), not following on a prediction: the blind timers keep
        watching the pair but do not veto it.
        """
        cfg = self.config
        speed, rotation = command
        if telemetry is None:
            if command == (0, 0):
                return GuardResult(0, 0)
            return GuardResult(0, 0, ("stop: no readings from this robot",))
        if fresh or self._telemetry is None:
            self._observe(now_s, telemetry)
            self._telemetry = telemetry
        if pair != self._pair:
            self._pair = pair
            self._both_seen_s = self._any_seen_s = now_s
        actions: list[str] = []
        holds = False

        if speed > 0:
            scale, why = self._limit(cfg.front)
            if why is not None:
                new = int(speed * scale)  # toward zero
                if new != speed:
                    speed = new
                    actions.append(why)
            speed = self._no_surge(speed, telemetry.speed_pct, cfg.front, actions)
            speed = self._side_closes(speed, actions)
        elif speed < 0:
            scale, why = self._limit(cfg.rear)
            if why is not None:
                new = int(speed * scale)
                if new != speed:
                    speed = new
                    actions.append(why.replace("stop:", "no reversing:"))
            speed = self._side_closes(speed, actions)

        if rotation != 0:
            # A turn about the axle swings the body's ends sideways: the nose toward
            # the side it turns to, the tail the other way. No turn swings a corner
            # into what a side ranger sees near.
            for i, toward in cfg.turn_hazards:
                if toward * rotation <= 0:
                    continue
                # Driving on, the end leaves the swing behind: only a nose that swings
                # while the robot stands or drives forward (a tail while it stands or
                # backs up) is a hazard.
                front_end = i not in cfg.rear_side
                if (front_end and speed < -cfg.swing_speed_pct) or (
                    not front_end and speed > cfg.swing_speed_pct
                ):
                    continue
                group = next(g for g in (cfg.front, cfg.rear, cfg.right) if i in g)
                r = self._rangers[i]
                d = None if r.last_cm is None else self._near_value(r.last_cm)
                near = d is not None and d <= cfg.side_stop_cm
                if (near and self._confirmed(i, group, cfg.side_stop_cm)) or r.latched:
                    shown = r.last_cm if near or not r.latched else round(r.latched_cm)
                    rotation = 0
                    actions.append(f"no turn toward {RANGER_NAMES[i]}: it reads {shown} cm")
                    break

        if pair is not None:
            seen = [self._in_range(telemetry.distances_cm[i]) for i in pair]
            # A reading under the Sharp's 10 cm is near, not a distance: alone it may be a
            # spike, and it restarts the one-ranger clock only when that ranger saw
            # something the sample before too. One 7 cm reading of ee (a spike, or a
            # corner swept past) restarted it while a beside follower drove on dd alone
            # for 2 s, yawed 35° into its leader.
            if all(seen) and all(self._distance_or_repeated(i) for i in pair):
                self._both_seen_s = now_s
            if any(seen):
                self._any_seen_s = now_s
            blind = now_s - (self._any_seen_s if self._any_seen_s is not None else now_s)
            single = now_s - (self._both_seen_s if self._both_seen_s is not None else now_s)
            if planned_move:
                pass  # not following: the zones above still apply
            elif speed > 0 and blind > cfg.prediction_max_s + 1e-9:
                speed = 0
                actions.append(f"no forward: leader unseen for {blind:.1f} s")
                holds = True
            elif speed > 0 and single > cfg.single_ranger_max_s + 1e-9:
                speed = 0
                actions.append(f"no forward: one ranger on the leader for {single:.1f} s")
                holds = True
        return GuardResult(speed, rotation, tuple(actions), holds)

    def _side_closes(self, speed: int, actions: list[str]) -> int:
        """A side that nears at one end closes as that end leads (a car drifting into a
        wall): dd near and nearer than ee, driving forward; ee near and nearer than dd,
        backing up. No motion that way then; turning out, and the other way, stay."""
        cfg = self.config
        ends = cfg.side_pair if speed > 0 else cfg.side_pair[::-1]  # (leading, trailing)
        lead_i, trail_i = ends
        lead, trail = self._rangers[lead_i], self._rangers[trail_i]
        if lead.last_cm is None or trail.last_cm is None:
            return speed
        d_lead = self._near_value(lead.last_cm)
        d_trail = self._near_value(trail.last_cm)
        if d_lead is None or d_lead > cfg.side_stop_cm:
            return speed
        if not self._confirmed(lead_i, cfg.right, cfg.side_stop_cm) and not lead.latched:
            return speed
        if d_trail is not None and d_trail - d_lead < cfg.converge_cm:
            return speed  # parallel (or the other end nearer): this way does not close it
        verb = "no forward" if speed > 0 else "no reversing"
        actions.append(
            f"{verb}: {RANGER_NAMES[lead_i]} reads {lead.last_cm} cm, nearer than "
            f"{RANGER_NAMES[trail_i]}"
        )
        return 0

    def _no_surge(
        self, speed: int, reported_pct: int, group: tuple[int, ...], actions: list[str]
    ) -> int:
        """Near something, forward speed rises by at most ``near_rise_pct`` over what the
        robot reports now: its wheels answer a command a few hundred ms late, and a surge
        launched at 14 cm lands before the next reading can stop it."""
        cfg = self.config
        nearest = None
        for i in group:
            ranger = self._rangers[i]
            d = None if ranger.last_cm is None else self._near_value(ranger.last_cm)
            if d is None or d > cfg.near_cm or not self._confirmed(i, group, cfg.near_cm):
                continue
            if nearest is None or d < nearest[1]:
                nearest = (i, d)
        if nearest is None:
            return speed
        # Both forward rays on one face, one nearer (a leader's plate seen on a curve):
        # that is the formation, held by its controller. The surge to fear is toward
        # something only one ranger sees: a corner, an edge, a side.
        pair = [i for i in cfg.forward_pair if i != nearest[0]]
        if nearest[0] in cfg.forward_pair and pair:
            partner = self._rangers[pair[0]]
            seen = partner.last_cm is not None and self._near_value(partner.last_cm) is not None
            if seen:
                return speed
        cap = max(int(reported_pct), 0) + int(cfg.near_rise_pct)
        if speed <= cap:
            return speed
        actions.append(f"no surge: {RANGER_NAMES[nearest[0]]} reads {nearest[1]:.0f} cm")
        return cap

    def successor_near(self, telemetry: Telemetry | None, pair: tuple[int, int]) -> str | None:
        """Does the robot following this guard's robot read its predecessor too near?

        Called on the *follower's* guard: ``pair`` is its formation pair. The
        predecessor cannot see its follower (behind, its one rear ranger; beside,
        it has no left-side rangers at all), so the follower's raw readings guard
        the predecessor's motion toward it. Returns why, or None.
        """
        if telemetry is None:
            return None
        cfg = self.config
        for i in pair:
            ranger = self._rangers[i]
            reading = telemetry.distances_cm[i]
            d = self._near_value(reading)
            if ranger.latched:
                return f"{RANGER_NAMES[i]} read {ranger.latched_cm:.0f} cm (fold-back zone)"
            if d is not None and d <= cfg.fold_cm:
                prev = ranger.last_cm
                other = telemetry.distances_cm[pair[0] if i == pair[1] else pair[1]]
                seen_twice = prev is not None and self._near_value(prev) is not None
                seen_twice = seen_twice and self._near_value(prev) <= cfg.slow_cm  # type: ignore[operator]
                partner = self._near_value(other)
                if seen_twice or (partner is not None and partner <= cfg.slow_cm):
                    return f"{RANGER_NAMES[i]} reads {reading} cm"
        return None

    def _distance_or_repeated(self, index: int) -> bool:
        """Ranger ``index`` reads a distance (``range_min_cm`` or more), or its previous
        sample saw something too."""
        ranger = self._rangers[index]
        if ranger.last_cm is not None and ranger.last_cm >= self.config.range_min_cm:
            return True
        return ranger.prev_cm is not None and self._in_range(ranger.prev_cm)

    def _in_range(self, reading: int) -> bool:
        # Nearer than the Sharp's 10 cm is not "nothing": the leader is there, near (the
        # stop zones handle nearness). Counted as unseen, it froze a beside follower whose
        # rear ray read 9 cm: no forward, and both turns vetoed.
        return 0 < reading <= self.config.range_max_cm


def overtake_limit(
    speed_pct: int,
    predecessor_speed_pct: int,
    telemetry: Telemetry | None,
    pair: tuple[int, int],
    config: GuardConfig,
) -> tuple[int, str | None]:
    """Behind: a follower's forward speed, bounded by its predecessor's command plus a
    margin while its pair reads the predecessor near (from the raw readings and the two
    commands, no estimate); and why, if bounded."""
    if telemetry is None or speed_pct <= 0:
        return speed_pct, None
    readings = [telemetry.distances_cm[i] for i in pair]
    near = [r for r in readings if r <= config.range_max_cm]
    if not near or min(near) > config.overtake_near_cm:
        return speed_pct, None
    limit = max(0, int(predecessor_speed_pct + config.overtake_margin_pct))
    if speed_pct <= limit:
        return speed_pct, None
    return limit, (
        f"no overtaking: held to {limit} % ({predecessor_speed_pct:+d} % ahead,"
        f" {min(near)} cm away)"
    )

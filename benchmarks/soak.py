"""Soak: formation driving for 30 simulated minutes with faults at random.

Three simulated robots (red leads; blue follows red; yellow follows blue) on
the virtual clock, through the real frame parser, control loop and
recorder. Faults are injected at random on any robot's link: silence (out
of range), a dropped link (the port vanished), and line noise. An
"operator" re-arms the formation a few seconds after it breaks. Reports:

* memory growth of the Python heap (tracemalloc) between minute 1 and the end;
* missed heartbeats: any robot whose link was up yet went more than 1 s
  without a command (its own watchdog would have had to stop it);
* faults injected, formation breaks, re-arms, log size, collisions.

Usage: python benchmarks/soak.py [--minutes 30] [--seed 1]
"""

from __future__ import annotations

import argparse
import random
import tempfile
import time
import tracemalloc
from pathlib import Path

from emir_console import control
from emir_console.control import ControlLoop, LoopConfig
from emir_console.formation import FormationMode
from emir_console.joystick import JoystickReading
from emir_console.link import VirtualLink
from emir_console.record import Recorder
from emir_console.sim.world import World, WorldConfig

ROBOTS = ("red", "blue", "yellow")


class WanderingStick:
    """A leader's operator: gentle random speed and turn changes every few seconds."""

    name = "soak"

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.next_s = 0.0
        self.x = self.y = 0

    def read(self, now_s: float) -> JoystickReading:
        if now_s >= self.next_s:
            self.next_s = now_s + self.rng.uniform(3, 10)
            self.y = self.rng.choice([0, 20, 30, 40, 40, -20])
            self.x = self.rng.choice([0, 0, 0, 10, -10, 20, -20])
        return JoystickReading(self.x, self.y, self.name)


class FaultyWire:
    """One robot's radio: records when commands were sent, can go silent or noisy."""

    def __init__(self, world: World, name: str, rng: random.Random) -> None:
        self.world, self.name, self.rng = world, name, rng
        self.silent_until = 0.0
        self.noisy_until = 0.0
        self.last_send_s: float | None = None
        self.max_gap_s = 0.0
        self.missed = 0

    def write(self, data: bytes) -> None:
        now = self.world.now_s
        if now < self.silent_until:
            return
        if self.last_send_s is not None:
            gap = now - self.last_send_s
            self.max_gap_s = max(self.max_gap_s, gap)
            if gap > 1.0:
                self.missed += 1
        self.last_send_s = now
        self.world.write(self.name, data)

    def read(self) -> bytes:
        data = self.world.read(self.name)
        now = self.world.now_s
        if now < self.silent_until:
            return b""
        if now < self.noisy_until and data:
            out = bytearray(data)
            for _ in range(max(1, len(out) // 20)):
                out[self.rng.randrange(len(out))] = self.rng.randrange(256)
            return bytes(out)
        return data

    def reset_heartbeat(self) -> None:
        """A link that was down legitimately sent nothing: do not count that gap."""
        self.last_send_s = None


def _contact_note(world: World, snap) -> str:
    """One line on a collision: when, what each robot was sent and why (for the fix)."""
    parts = [f"t={world.now_s:.2f} s, formation {snap.formation}, broken={bool(snap.broken)}"]
    for view in snap.robots:
        tel = view.telemetry
        seen = "" if tel is None else f" rangers {tel.distances_cm}"
        guard = f" guard: {'; '.join(view.guard)}" if view.guard else ""
        state = "" if view.terms is None else f" {view.terms.state}"
        parts.append(f"{view.name} sent {view.command} asked {view.requested}{state}{seen}{guard}")
    return " | ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=1)
    opts = parser.parse_args()
    rng = random.Random(opts.seed)

    world = World(WorldConfig(robots=ROBOTS, seed=opts.seed))
    clock = lambda: world.now_s  # noqa: E731
    wires = {name: FaultyWire(world, name, rng) for name in ROBOTS}
    links = [VirtualLink(n, wires[n].write, wires[n].read, clock) for n in ROBOTS]
    loop = ControlLoop(
        links,
        WanderingStick(rng),
        LoopConfig(formation=FormationMode.BEHIND, start_armed=True),
        clock=clock,
    )
    log_path = Path(tempfile.mkdtemp()) / "soak.jsonl"
    recorder = Recorder(log_path, list(ROBOTS), source="simulated", config={"soak": True})
    for link in links:
        link.add_listener(recorder.frame_listener(link.name))
    loop.add_listener(recorder.on_snapshot)

    tracemalloc.start()
    end_s = opts.minutes * 60
    next_step = 0.0
    next_fault = 20.0
    down_until: dict[str, float] = {}
    faults = {"silence": 0, "link drop": 0, "noise": 0}
    breaks = rearms = 0
    contacts: list[str] = []
    broken_since: float | None = None
    baseline = None
    started = time.perf_counter()
    while world.now_s < end_s:
        now = world.now_s
        if baseline is None and now >= 60:
            baseline = tracemalloc.take_snapshot()
        if now >= next_fault:
            next_fault = now + rng.uniform(20, 60)
            name = rng.choice(ROBOTS)
            kind = rng.choice(list(faults))
            faults[kind] += 1
            length = rng.uniform(0.5, 5.0)
            if kind == "silence":
                wires[name].silent_until = now + length
            elif kind == "noise":
                wires[name].noisy_until = now + length
            else:
                down_until[name] = now + length
                next(lk for lk in links if lk.name == name).set_connected(False, "soak: dropped")
        for link in links:
            until = down_until.get(link.name)
            if until is not None and now >= until:
                del down_until[link.name]
                link.set_connected(True)
                wires[link.name].reset_heartbeat()
        for name, wire in wires.items():
            if now < wire.silent_until or name in down_until:
                wire.reset_heartbeat()
        if now >= next_step - 1e-9:
            snap = loop.step_safely(now)
            next_step += loop.period_s
            if snap is not None and snap.broken:
                if broken_since is None:
                    broken_since, breaks = now, breaks + 1
                elif now - broken_since > 3.0 and not down_until:
                    loop.post(control.SetFormation(FormationMode.BEHIND))  # the operator
                    rearms += 1
                    broken_since = None
            elif snap is not None:
                broken_since = None
        before = world.collisions
        world.step(0.01)
        if world.collisions > before and loop.snapshot is not None:
            contacts.append(_contact_note(world, loop.snapshot))
        for link in links:
            link.pump()
    wall_s = time.perf_counter() - started
    final = tracemalloc.take_snapshot()
    recorder.close()
    growth = sum(s.size_diff for s in final.compare_to(baseline, "filename")) if baseline else 0
    current, peak = tracemalloc.get_traced_memory()
    missed = {n: w.missed for n, w in wires.items()}
    print(f"soak: {opts.minutes:g} simulated minutes in {wall_s:.1f} s (seed {opts.seed})")
    print(f"faults injected: {faults}; formation breaks {breaks}, operator re-arms {rearms}")
    print(
        f"heap growth minute 1 -> end: {growth / 1024:+.1f} KiB (now {current / 1024:.0f} KiB,"
        f" peak {peak / 1024:.0f} KiB)"
    )
    print(f"missed heartbeats (link up, > 1 s without a command): {missed}")
    print(
        f"longest gap between commands while up: "
        f"{ {n: round(w.max_gap_s, 2) for n, w in wires.items()} } s"
    )
    print(
        f"collisions: {world.collisions}; log: {log_path.stat().st_size / 1e6:.1f} MB,"
        f" {recorder.lines} lines"
    )
    for note in contacts:
        print(f"  collision: {note}")


if __name__ == "__main__":
    main()

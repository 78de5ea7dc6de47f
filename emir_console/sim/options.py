"""Command-line options for a simulated world, shared by ``run`` and ``sim``.

Pure text handling (no I/O): ``--vary SEED``, ``--start-offset
GAP_CM,LATERAL_CM,HEADING_DEG`` and ``--radio-latency MS`` become
:class:`~emir_console.sim.world.WorldConfig` keyword options. A bad value raises
:class:`ValueError` whose message names the value and the fix.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Sequence
from typing import Any

from emir_console.sim.world import WorldConfig

START_OFFSET_EXAMPLE = "5,-3,10"
MAX_HEADING_DEG = 180.0
MAX_RADIO_LATENCY_MS = 1000.0
_NEGATIVE = re.compile(r"-[\d.]")
_DEFAULT_GAP_CM = WorldConfig.__dataclass_fields__["gap_cm"].default


def add_world_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--vary`` and ``--start-offset`` to a subcommand's parser."""
    parser.add_argument(
        "--vary",
        metavar="SEED",
        help="vary each simulated robot's plant (wheel lag, stiction, top speed, wheel"
        " mismatch, counter scales, IR gain/offset/spikes) from SEED, a whole number >= 0;"
        " the controllers are not told (default: nominal robots)",
    )
    parser.add_argument(
        "--start-offset",
        metavar="GAP_CM,LATERAL_CM,HEADING_DEG",
        help="each follower's start error: extra gap (cm), offset across the formation (cm;"
        " behind + = left, beside + = ahead) and heading (deg, + = counter-clockwise),"
        f" e.g. {START_OFFSET_EXAMPLE} (default 0,0,0)",
    )
    parser.add_argument(
        "--radio-latency",
        metavar="MS",
        help="delay each simulated robot's radio by MS milliseconds each way (commands and"
        " status; Bluetooth serial adds tens of ms), 0..1000 (default 0)",
    )


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--start-offset -5,0,0`` as ``--start-offset=-5,0,0``.

    argparse takes a value starting with ``-`` that is not a plain number for an
    option, so a negative gap would otherwise need the ``=`` form. An option
    name after ``--start-offset`` (a forgotten value) is left to argparse.
    """
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        if args[i] == "--start-offset" and i + 1 < len(args) and _NEGATIVE.match(args[i + 1]):
            out.append(f"--start-offset={args[i + 1]}")
            i += 2
            continue
        out.append(args[i])
        i += 1
    return out


def parse_vary_seed(text: str | None, option: str = "--vary") -> int | None:
    """The plant-variation seed from ``text`` (None stays None: nominal robots)."""
    if text is None:
        return None
    word = str(text).strip()
    if not word.isdecimal():
        raise ValueError(
            f"{option} {text!r} is not a seed; give a whole number >= 0, e.g. {option} 3"
        )
    return int(word)


def parse_start_offset(
    text: str | None, option: str = "--start-offset", gap_cm: float = _DEFAULT_GAP_CM
) -> dict[str, float]:
    """WorldConfig start errors from ``GAP_CM,LATERAL_CM,HEADING_DEG`` (None: no offset)."""
    if text is None:
        return {}
    parts = [p.strip() for p in str(text).split(",")]
    usage = f"expected GAP_CM,LATERAL_CM,HEADING_DEG, e.g. {option} {START_OFFSET_EXAMPLE}"
    if len(parts) != 3:
        raise ValueError(
            f"{option} {text!r}: {usage} (three numbers; 0 for no offset, as in 0,5,0)"
        )
    values: list[float] = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise ValueError(f"{option} {text!r}: {part!r} is not a number; {usage}") from None
        if not math.isfinite(value):
            raise ValueError(f"{option} {text!r}: {part!r} is not a finite number; {usage}")
        values.append(value)
    gap, lateral, heading = values
    if gap_cm + gap <= 0:
        raise ValueError(
            f"{option} {text!r}: a gap offset of {gap:g} cm leaves the robots"
            f" {gap_cm + gap:g} cm apart, so they would start touching; use a gap offset"
            f" above {-gap_cm:g}"
        )
    if abs(heading) > MAX_HEADING_DEG:
        raise ValueError(
            f"{option} {text!r}: heading {heading:g} deg is out of range; use"
            f" {-MAX_HEADING_DEG:g}..{MAX_HEADING_DEG:g}"
        )
    return {
        "start_gap_error_cm": gap,
        "start_lateral_error_cm": lateral,
        "start_heading_error_deg": heading,
    }


def parse_radio_latency(text: str | None, option: str = "--radio-latency") -> float | None:
    """The radio's delay each way, in seconds, from milliseconds (None stays None)."""
    if text is None:
        return None
    usage = f"give milliseconds each way, 0..{MAX_RADIO_LATENCY_MS:g}, e.g. {option} 30"
    try:
        ms = float(str(text).strip())
    except ValueError:
        raise ValueError(f"{option} {text!r} is not a number; {usage}") from None
    if not (math.isfinite(ms) and 0.0 <= ms <= MAX_RADIO_LATENCY_MS):
        raise ValueError(f"{option} {text!r} is out of range; {usage}")
    return ms / 1000.0


def world_options(args: argparse.Namespace) -> dict[str, Any]:
    """WorldConfig keyword options from ``--vary``, ``--start-offset`` and
    ``--radio-latency`` (empty: nominal)."""
    world: dict[str, Any] = {}
    seed = parse_vary_seed(getattr(args, "vary", None))
    if seed is not None:
        world["vary_seed"] = seed
    world.update(parse_start_offset(getattr(args, "start_offset", None)))
    latency_s = parse_radio_latency(getattr(args, "radio_latency", None))
    if latency_s is not None:
        world["radio_latency_s"] = latency_s
    return world

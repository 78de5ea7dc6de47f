"""The pure core imports no UI, no serial port, no sockets, no joystick (style.md).

Checked in a fresh interpreter, so what other tests imported does not hide
a dependency.
"""

from __future__ import annotations

import json
import subprocess
import sys

CORE = [
    "emir_console.protocol",
    "emir_console.formation",
    "emir_console.controllers.default",
    "emir_console.controllers.thesis",
    "emir_console.controllers.reversing",
    "emir_console.controllers.estimation",
    "emir_console.controllers.odometry",
    "emir_console.metrics",
    "emir_console.calibration",
    "emir_console.snapshot",
    "emir_console.link_types",
    "emir_console.robots",
    "emir_console.controllers.guard",
    "emir_console.controllers.governor",
    "emir_console.controllers.types",
    "emir_console.sim.model",
    "emir_console.sim.sensors",
    "emir_console.sim.firmware",
    "emir_console.sim.world",
    "emir_console.bus_payloads",
]
FORBIDDEN = ["textual", "rich", "serial", "pygame", "socket", "selectors", "threading"]


def imported(modules: list[str], watched: list[str]) -> list[str]:
    """Which of ``watched`` a fresh interpreter has loaded after importing ``modules``."""
    code = (
        "import importlib, json, sys\n"
        f"for name in {modules!r}: importlib.import_module(name)\n"
        f"print(json.dumps([m for m in {watched!r} if m in sys.modules]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out)


def test_core_modules_import_no_io_or_ui() -> None:
    assert imported(CORE, FORBIDDEN) == []


ENGINE = [
    "emir_console.control",
    "emir_console.session",
    "emir_console.headless",
    "emir_console.record",
    "emir_console.recorded",
    "emir_console.replay",
    "emir_console.bus",
    "emir_console.lab.report",
    "emir_console.lab.mcap_log",
    "emir_console.lab.csv_log",
    "emir_console.lab.serve",
]
"""The second tier: threads and I/O, but never the UI (headless runs and the loop
must not need Textual)."""
UI = ["textual", "rich"]


def test_engine_modules_import_no_ui() -> None:
    assert imported(ENGINE, UI) == []


def test_the_console_needs_no_fleet_extra_until_the_bus_is_asked_for() -> None:
    """Zenoh and cattrs are the [fleet] extra: the console imports them only for --bus."""
    modules = ["emir_console.cli", "emir_console.session", "emir_console.app"]
    assert imported(modules, ["zenoh", "cattrs"]) == []


def test_the_console_needs_no_lab_extra_until_a_lab_command_runs() -> None:
    """matplotlib, mcap and textual-serve are the [lab] extra: imported only when used."""
    modules = [
        "emir_console.cli",
        "emir_console.app",
        "emir_console.record",
        "emir_console.replay",
        "emir_console.lab.report",
        "emir_console.lab.mcap_log",
        "emir_console.lab.serve",
    ]
    assert imported(modules, ["matplotlib", "mcap", "textual_serve", "aiohttp"]) == []

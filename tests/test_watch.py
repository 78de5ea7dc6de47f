"""``emir-console watch``: the fleet drawn from the bus alone, and its e-stop."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from emir_console.bus import BusOptions, BusPublisher, BusWatcher
from emir_console.cli import main
from emir_console.formation import FormationMode
from emir_console.watch import BusStatus, FleetWatch
from emir_console.widgets.formation_panel import FormationPanel
from emir_console.widgets.plot import TimePlot
from emir_console.widgets.robot_panel import RobotPanel
from tests.conftest import until
from tests.test_bus import free_endpoint, simulated_loop


def status_text(app: FleetWatch) -> str:
    return app.query_one(BusStatus).build().plain


@pytest.fixture
def fleet():
    """A driving publisher, a watcher on it, and a function that steps a real loop."""
    made = []

    def make(robots):
        endpoint = free_endpoint()
        estops: list[str] = []
        publisher = BusPublisher(
            BusOptions(listen=(endpoint,)), on_estop=estops.append, console="driver-w"
        ).start()
        watcher = BusWatcher(BusOptions(connect=(endpoint,)), console="watcher-w").start()
        made.append((watcher, publisher))
        loop, links, run = simulated_loop(robots)
        for link in links:
            link.add_listener(publisher.frame_listener(link.name))
        loop.add_listener(publisher.offer_snapshot)
        return publisher, watcher, run, estops

    yield make
    for watcher, publisher in made:
        watcher.close()
        publisher.close()


async def test_watch_draws_the_driver_s_fleet_and_space_stops_it(fleet) -> None:
    publisher, watcher, run, estops = fleet(("red", "blue", "yellow"))
    app = FleetWatch(watcher)
    async with app.run_test(size=(100, 30)) as pilot:

        def drawn() -> bool:
            run(0.4)
            return [p.robot for p in app.query(RobotPanel)] == ["red", "blue", "yellow"] and all(
                p.view is not None for p in app.query(RobotPanel)
            )

        def follower_terms() -> bool:  # the first step has none yet
            run(0.2)
            view = app.query_one("#robot-blue", RobotPanel).view
            return view is not None and view.terms is not None

        assert await until(pilot, drawn, 8.0)
        assert await until(pilot, lambda: "driven by driver-w" in status_text(app))
        assert await until(pilot, follower_terms, 8.0)
        # The formation panel and both plots are drawn from the bus's snapshots alone.
        panel = app.query_one("#formation", FormationPanel)
        assert panel.snapshot is not None and panel.snapshot.formation is FormationMode.BEHIND
        assert "formation behind" in str(panel.border_title)
        assert "blue" in panel.build().plain and "yellow" in panel.build().plain

        def plotted() -> bool:
            run(0.2)
            return all(
                any(v is not None for _, v in app.query_one(f"#{plot}", TimePlot).samples)
                for plot in ("gap-plot", "heading-plot")
            )

        assert await until(pilot, plotted, 8.0)
        await pilot.press("space")
        assert await until(pilot, lambda: estops == ["watcher-w"])
        assert app.estops_sent == 1
        publisher.close()  # the driver goes away
        assert await until(pilot, lambda: "driven by" not in status_text(app))
        assert await until(pilot, lambda: "NO BUS" in status_text(app))


async def test_ten_robots_each_get_a_line_at_80_by_24(fleet) -> None:
    names = tuple(f"r{i}" for i in range(10))
    _publisher, watcher, run, _estops = fleet(names)
    app = FleetWatch(watcher)
    async with app.run_test(size=(80, 24)) as pilot:

        def drawn() -> bool:
            run(0.4)
            return len(app.query(RobotPanel)) == 10

        assert await until(pilot, drawn, 8.0)
        await pilot.pause(0.3)
        for panel in app.query(RobotPanel):
            region = panel.region
            assert region.height >= 1 and region.bottom <= 24 - 3, panel.robot


def test_watch_refuses_a_bad_fleet_name_before_opening_anything(capsys) -> None:
    assert main(["watch", "--fleet", "Lab 2"]) == 2
    err = capsys.readouterr().err
    assert "fleet name 'Lab 2'" in err and "lowercase" in err


def test_the_console_refuses_a_bus_endpoint_it_cannot_read(capsys) -> None:
    assert main(["--bus", "127.0.0.1:7447", "--no-gamepad"]) == 2
    err = capsys.readouterr().err
    assert "'127.0.0.1:7447'" in err and "tcp/127.0.0.1:7447" in err


def test_a_bus_setting_the_config_does_not_know_is_named(tmp_path: Path, capsys) -> None:
    config = tmp_path / "c.toml"
    config.write_text('[bus]\nfleet = "lab"\nlisten_on = "tcp/127.0.0.1:7447"\n', "utf-8")
    assert main(["watch", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "[bus] unknown setting(s) listen_on" in err and "listen" in err


def test_watch_without_the_fleet_extra_says_which_extra_to_install(tmp_path: Path) -> None:
    # A blocker on sys.meta_path hides zenoh as if it were not installed.
    code = (
        "import sys\n"
        "class Hide:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'zenoh' or name.startswith('zenoh.'):\n"
        "            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Hide())\n"
        "from emir_console.cli import main\n"
        "sys.exit(main(['watch']))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=False
    )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "emir-console: the bus needs the fleet extra: pip install 'emir-console[fleet]'"
    ]

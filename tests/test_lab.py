"""The lab tools on a real recorded run: report, MCAP and CSV export, serve.

A simulated three-robot run is recorded once (the real loop, controllers and
recorder); its log is exported and reported as a user would, through the CLI.
The report and the served page are opened in Debian's Chromium, driven by
Playwright with the system browser (Playwright downloads nothing).
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from emir_console.cli import main
from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import load_script
from emir_console.lab import ExtraMissing, require
from emir_console.record import read_log
from emir_console.replay import summarise_log

ROOT = Path(__file__).resolve().parent.parent
COURSE = ROOT / "benchmarks" / "courses" / "s_curve.csv"
CHROMIUM = Path("/usr/bin/chromium")
ROBOTS = ("red", "blue", "yellow")
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists() and not os.environ.get("EMIR_REQUIRE_CHROMIUM"),
    reason="Debian's chromium package is not installed: apt install chromium (.ci/run does)",
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("run") / "run.jsonl"
    run_simulated(
        RunOptions(
            script=load_script(COURSE),
            robots=ROBOTS,
            formation=FormationMode.BEHIND,
            seed=1,
            log=log,
            # Placed 6 cm too near: the guard acts at the start, so the log has events
            # (a run that went cleanly had none, and the events' channel went untested).
            world={"start_gap_error_cm": -6.0},
        )
    )
    assert _records(log, "event"), "the recorded run must hold events for these tests"
    return log


@pytest.fixture(scope="module")
def exported(recorded: Path) -> Path:
    out = recorded.with_suffix(".mcap")
    assert main(["export", str(recorded), "--mcap", str(out)]) == 0
    return out


def _records(path: Path, kind: str) -> list[dict]:
    return [r for r in read_log(path) if r["type"] == kind]


# ---------------------------------------------------------------------- MCAP


def test_the_mcap_export_has_a_schema_on_every_channel_and_the_expected_channels(exported):
    from mcap.reader import make_reader

    with exported.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    topics = {c.topic: c for c in summary.channels.values()}
    expected = {
        *(f"/robots/{r}/telemetry" for r in ROBOTS),
        *(f"/robots/{r}/command" for r in ROBOTS),
        *(f"/formation/{f}/terms" for f in ROBOTS[1:]),
        *(f"/truth/{r}/pose" for r in ROBOTS),
        *(f"/truth/{f}/formation" for f in ROBOTS[1:]),
        "/joystick",
        "/loop/step",
        "/events",
    }
    assert set(topics) == expected
    for channel in topics.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data)["type"] == "object"  # PlotJuggler skips schemaless
    names = {t: summary.schemas[c.schema_id].name for t, c in topics.items()}
    assert names["/events"] == "foxglove.Log"
    assert names["/truth/red/pose"] == "foxglove.PoseInFrame"


def test_mcap_telemetry_comes_at_ten_per_second_per_robot_with_monotonic_log_times(
    recorded, exported
):
    from mcap.reader import make_reader

    by_topic: dict[str, list[int]] = {}
    with exported.open("rb") as stream:
        for _schema, channel, message in make_reader(stream).iter_messages():
            by_topic.setdefault(channel.topic, []).append(message.log_time)
    duration_s = summarise_log(recorded)["duration_s"]
    for robot in ROBOTS:
        times = by_topic[f"/robots/{robot}/telemetry"]
        assert 9.0 <= len(times) / duration_s <= 11.0
        assert times == sorted(times)
        span_s = (times[-1] - times[0]) / 1e9
        assert span_s == pytest.approx(duration_s, abs=0.5)
    for topic, times in by_topic.items():
        assert times == sorted(times), f"{topic}: log times go backwards"
    steps = _records(recorded, "step")
    assert len(by_topic["/loop/step"]) == len(steps)
    assert len(by_topic["/formation/blue/terms"]) == sum("blue" in s["terms"] for s in steps)


def test_mcap_messages_carry_the_logs_values_and_foxglove_fields(recorded, exported):
    from mcap.reader import make_reader

    messages: dict[str, list[dict]] = {}
    with exported.open("rb") as stream:
        for _s, channel, message in make_reader(stream).iter_messages():
            messages.setdefault(channel.topic, []).append(json.loads(message.data))
    telemetry = [r for r in _records(recorded, "telemetry") if r["robot"] == "blue"]
    first = messages["/robots/blue/telemetry"][0]
    assert first == {k: v for k, v in telemetry[0].items() if k != "type"}
    steps = _records(recorded, "step")
    moving = next(s for s in steps if s["commands"]["red"])
    command = next(m for m in messages["/robots/red/command"] if m["t"] == moving["t"])
    assert (command["command"], command["speed_pct"], command["rotation_pct"]) == (
        "move",
        *moving["commands"]["red"],
    )
    events = _records(recorded, "event")
    assert len(messages["/events"]) == len(events)
    for log, event in zip(messages["/events"], events, strict=True):
        assert log["message"] == event["message"]
        assert log["level"] == {"info": 2, "warning": 3, "error": 4}[event["level"]]
        assert set(log["timestamp"]) == {"sec", "nsec"}
    poses = [r for r in _records(recorded, "pose") if r["robot"] == "blue"]
    pose = messages["/truth/blue/pose"][-1]
    assert pose["frame_id"] == "arena"
    assert pose["pose"]["position"]["x"] == pytest.approx(poses[-1]["x_cm"] / 100)
    q = pose["pose"]["orientation"]
    assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)


def test_foxglove_channels_use_the_foxglove_sdks_schemas_and_validate_against_them(exported):
    """Foxglove's Log and 3D panels read these channels only if they are its schemas;
    every message validates against its own channel's schema."""
    import jsonschema
    from mcap.reader import make_reader

    official = {
        name: json.loads((ROOT / "tests" / "data" / "foxglove" / f"{name}.json").read_text())
        for name in ("Log", "PoseInFrame")
    }

    def shape(schema):  # the schema without its prose
        if isinstance(schema, dict):
            return {k: shape(v) for k, v in schema.items() if k not in ("description", "$comment")}
        if isinstance(schema, list):
            return [shape(v) for v in schema]
        return schema

    checked: dict[str, int] = {}
    with exported.open("rb") as stream:
        for schema, _channel, message in make_reader(stream).iter_messages():
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            if not schema.name.startswith("foxglove."):
                continue
            name = schema.name.removeprefix("foxglove.")
            assert shape(json.loads(schema.data)) == shape(official[name])
            jsonschema.validate(json.loads(message.data), official[name])
            checked[name] = checked.get(name, 0) + 1
    assert checked["Log"] >= 1 and checked["PoseInFrame"] > 100


def test_an_mcap_export_reads_back_as_the_log_and_replays_to_the_same_figures(recorded, exported):
    assert list(read_log(exported)) == list(read_log(recorded))
    replayed = summarise_log(exported)
    original = summarise_log(recorded)
    assert replayed["followers"] == original["followers"]
    assert replayed["complete"] and replayed["steps"] == original["steps"]


def test_a_run_killed_with_sigkill_exports_up_to_its_last_step(tmp_path: Path):
    """The recording stays JSON Lines, flushed every step: kill it mid-run, and the log
    still loads and exports, to its last whole step."""
    script = tmp_path / "long.csv"
    script.write_text("t,x,y\n0,0,0\n1,0,40\n10,10,40\n600,0,0\n")
    log = tmp_path / "killed.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "run", "--headless", "--script", str(script),
         "--log", str(log)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (
            not log.exists() or log.read_text().count('"type":"step"') < 50
        ):
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    steps = log.read_text().count('"type":"step"')
    out = tmp_path / "killed.mcap"
    assert main(["export", str(log), "--mcap", str(out), "--csv", str(tmp_path / "csv")]) == 0
    summary = summarise_log(out)
    assert not summary["complete"]
    assert summary["steps"] >= min(steps, 50)
    assert list(read_log(out)) == list(read_log(log))
    assert not list(tmp_path.glob("*.part"))


# ----------------------------------------------------------------------- CSV


def test_the_csv_export_writes_one_file_per_record_type_with_units(recorded, tmp_path):
    out = tmp_path / "csv"
    assert main(["export", str(recorded), "--csv", str(out)]) == 0
    files = {p.stem for p in out.glob("*.csv")}
    assert {"telemetry", "commands", "terms", "events", "steps", "truth", "poses"} <= files

    def rows(name: str) -> list[dict[str, str]]:
        with (out / f"{name}.csv").open(newline="", encoding="utf-8") as handle:
            return list(csv.DictReader(handle))

    telemetry = rows("telemetry")
    logged = _records(recorded, "telemetry")
    assert len(telemetry) == len(logged)
    assert {"t_s", "robot", "aa_cm", "ff_cm", "battery_v", "speed_pct", "pwm_left_pct"} <= set(
        telemetry[0]
    )
    assert {r["robot"] for r in telemetry} == set(ROBOTS)
    row, record = telemetry[-1], logged[-1]
    assert float(row["t_s"]) == record["t"]
    assert float(row["bb_cm"]) == record["distances_cm"][1]
    assert float(row["battery_v"]) == record["battery_v"]
    assert row["raw"] == record["raw"]

    steps = _records(recorded, "step")
    commands = rows("commands")
    assert len(commands) == sum(len(s["commands"]) for s in steps)
    terms = rows("terms")
    assert {"gap_cm", "distance_error_cm", "angle_output_pct", "state"} <= set(terms[0])
    assert len(terms) == sum(len(s["terms"]) for s in steps)
    events = rows("events")
    assert [e["message"] for e in events] == [e["message"] for e in _records(recorded, "event")]


# -------------------------------------------------------------------- report


@pytest.fixture(scope="module")
def report(recorded: Path, tmp_path_factory) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("report")
    page = out / "run.html"
    assert main(["report", str(recorded), "-o", str(page), "--png", str(out / "png")]) == 0
    return page, out / "png"


def test_the_report_holds_the_replay_figures_and_every_plot(recorded, report):
    page, png_dir = report
    text = page.read_text(encoding="utf-8")
    summary = summarise_log(recorded)
    for name, figures in summary["followers"].items():
        assert f'<td class="name">{name}</td>' in text
        assert f"<td>{figures['gap_error_cm']['rms']:.2f}</td>" in text
        assert f"<td>{figures['in_formation_pct']:.2f}</td>" in text
        assert f"<td>{figures['truth']['axis_gap_error_cm']['rms']:.2f}</td>" in text
    plots = ["gap", "bearing", "battery", "tracks"]
    plots += [f"commands_{r}" for r in ROBOTS] + [f"pid_{f}" for f in ROBOTS[1:]]
    for name in plots:
        assert f'<figure id="{name}">' in text
        png = png_dir / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert text.count("<svg") == len(plots)
    for axis in ("start (s)", "gap (cm)", "angle (°)", "speed (%)", "battery (V)", "x (cm)"):
        assert axis in text  # axes in units (matplotlib names each text path in the SVG)
    # self-contained: nothing to fetch (SVG namespaces are names, not loads)
    assert not re.search(r"""(src|href)=["']?(https?:|//)|<link|url\((?!#)""", text)


def test_the_report_reads_an_mcap_export_as_it_reads_the_log(report, exported, tmp_path):
    assert main(["report", str(exported), "-o", str(tmp_path / "m.html")]) == 0
    from_mcap, from_log = (tmp_path / "m.html").read_text(), report[0].read_text()

    def table(page: str) -> str:
        return page.split("<h2>Figures</h2>")[1].split("<figure")[0]

    assert table(from_mcap) == table(from_log)
    assert from_mcap.count("<svg") == from_log.count("<svg")


def _browser(playwright):
    return playwright.chromium.launch(
        executable_path=str(CHROMIUM),
        args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run"],
    )  # fmt: skip


def _not_blank(png: Path) -> float:
    """The share of the screenshot's pixels that differ from its most common colour."""
    import numpy as np
    from matplotlib.image import imread

    pixels = (imread(png)[..., :3] * 255).astype(int).reshape(-1, 3)
    keys = pixels[:, 0] * 65536 + pixels[:, 1] * 256 + pixels[:, 2]
    _values, counts = np.unique(keys, return_counts=True)
    return 1.0 - counts.max() / keys.size


@needs_chromium
def test_the_report_renders_in_chromium_and_loads_nothing(report, tmp_path):
    from playwright.sync_api import sync_playwright

    page_path, _png = report
    requests: list[str] = []
    with sync_playwright() as playwright:
        browser = _browser(playwright)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            page.on("request", lambda r: requests.append(r.url))
            page.goto(page_path.as_uri())
            page.wait_for_load_state("load")
            assert page.locator("figure svg").count() >= 9
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []
    assert _not_blank(shot) > 0.03


# --------------------------------------------------------------------- serve


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _open_tab(browser, port: int, requests: list[str]):
    """A page on the server, and the WebSocket frames it receives (the terminal's bytes:
    the screen is drawn on a canvas, so the frames are what it shows)."""
    frames: list[bytes] = []
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    page.on("request", lambda r: requests.append(r.url))
    page.on(
        "websocket",
        lambda ws: ws.on(
            "framereceived",
            lambda data: frames.append(data if isinstance(data, bytes) else data.encode()),
        ),
    )
    page.goto(f"http://127.0.0.1:{port}/")
    return page, frames


def _wait_for_fleet(page, frames: list[bytes], timeout_s: float = 25.0) -> None:
    shown = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        page.wait_for_timeout(200)
        shown = b"".join(frames)
        if b"red" in shown and b"blue" in shown and b"driven by" in shown:
            return
    assert b"red" in shown and b"blue" in shown, "the robots never reached the page"
    assert b"driven by" in shown, "the page never said which console drives"


def _until(condition, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.1)
    return condition()


def _upgrade(port: int, *, origin: str | None = None, host: str | None = None) -> int:
    """The HTTP status of a WebSocket upgrade to serve's /ws with these headers."""
    host = host or f"127.0.0.1:{port}"
    lines = [
        "GET /ws?width=80&height=24 HTTP/1.1",
        f"Host: {host}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
    ]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        status_line = s.recv(200).split(b"\r\n", 1)[0]
    return int(status_line.split()[1])


def _watchers(bus: str) -> list[int]:
    """The pids of the watch processes on ``bus`` (one per open tab)."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"emir_console.cli" in argv and b"watch" in argv and bus.encode() in argv:
            found.append(int(proc.name))
    return found


@needs_chromium
def test_the_served_page_shows_the_fleet_from_the_bus_in_chromium(tmp_path):
    """A simulated run drives on the bus; serve runs a watch per tab; Chromium shows it,
    in two tabs at once."""
    from playwright.sync_api import sync_playwright

    bus = f"tcp/127.0.0.1:{_free_port()}"
    port = _free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    driver = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "run", "--headless", "--script", str(COURSE),
         "--bus", bus, "--duration", "30"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    server = subprocess.Popen(
        [sys.executable, "-m", "emir_console.cli", "serve", "--port", str(port), "--bus", bus],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
    )  # fmt: skip
    requests: list[str] = []
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert server.poll() is None, server.stderr.read().decode()
            time.sleep(0.1)
        with sync_playwright() as playwright:
            browser = _browser(playwright)
            try:
                first, first_frames = _open_tab(browser, port, requests)
                _wait_for_fleet(first, first_frames)
                # A second tab gets its own watcher process: nothing is shared to fight over.
                second, second_frames = _open_tab(browser, port, requests)
                _wait_for_fleet(second, second_frames)
                assert len(_watchers(bus)) == 2, _watchers(bus)
                shot = tmp_path / "served.png"
                first.wait_for_timeout(500)
                first.screenshot(path=str(shot))
                # Another site's page may not open a watcher, nor a rebound DNS name.
                assert _upgrade(port, origin="http://evil.example") == 403
                assert _upgrade(port, host=f"rebound.example:{port}") == 403
                # A closed tab's watcher ends with it; the server keeps running.
                second.close()
                assert _until(lambda: len(_watchers(bus)) == 1), _watchers(bus)
                assert server.poll() is None
                # Ctrl-C with a tab open: the server and its watcher end promptly.
                server.send_signal(signal.SIGINT)
                server.wait(10)
                assert _until(lambda: _watchers(bus) == []), _watchers(bus)
            finally:
                browser.close()
    finally:
        _stop(server)
        _stop(driver)
    assert [u for u in requests if not u.startswith(f"http://127.0.0.1:{port}")] == []
    assert _not_blank(shot) > 0.03


def test_serve_refuses_other_origins_and_hosts():
    from emir_console.lab.serve import ServeOptions, refusal

    here = ServeOptions(port=8000)
    page = "http://127.0.0.1:8000"
    assert refusal(here, "/ws", "127.0.0.1:8000", page) is None
    assert refusal(here, "/ws", "localhost:8000", "http://localhost:8000") is None
    assert refusal(here, "/ws", "127.0.0.1:8000", None) is None  # a script, not a page
    assert "evil.example" in refusal(here, "/ws", "127.0.0.1:8000", "http://evil.example")
    assert "loopback" in refusal(here, "/", "rebound.example:8000", None)
    lab = ServeOptions(host="0.0.0.0", port=8000)  # the lab network: any name, same origin
    assert refusal(lab, "/ws", "lab-pc.local:8000", "http://lab-pc.local:8000") is None
    assert refusal(lab, "/ws", "lab-pc.local:8000", "https://evil.example") is not None
    assert refusal(lab, "/", "10.0.0.5:8000", "https://evil.example") is None  # the page itself


def test_serve_listens_on_loopback_by_default_and_names_a_bad_port(capsys):
    from emir_console.cli import build_parser
    from emir_console.lab.serve import ServeError, ServeOptions

    args = build_parser().parse_args(["serve"])
    assert (args.host, args.port) == ("127.0.0.1", 8000)
    with pytest.raises(ServeError, match="--port 70000"):
        ServeOptions(port=70000)
    # A bad bus option fails at serve, before it listens, not in every browser tab.
    assert main(["serve", "--port", str(_free_port()), "--bus-config", "/no/such.json5"]) == 2
    assert "/no/such.json5" in capsys.readouterr().err
    command = ServeOptions(watch_args=("--bus", "tcp/127.0.0.1:7447", "--fleet", "lab")).command
    assert command.endswith("-m emir_console.cli watch --bus tcp/127.0.0.1:7447 --fleet lab")


# -------------------------------------------------------------------- extras


def test_a_missing_lab_library_names_the_extra_in_one_line(monkeypatch, recorded, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib fails
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ExtraMissing, match=r"pip install 'emir-console\[lab\]'"):
        require("matplotlib.figure", "report")
    assert main(["report", str(recorded)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "emir-console[lab]" in err and "matplotlib" in err


def test_export_says_what_it_needs(recorded, capsys):
    assert main(["export", str(recorded)]) == 2
    assert "--mcap" in capsys.readouterr().err
    assert main(["export", str(recorded.with_name("missing.jsonl")), "--csv", "x"]) == 1
    assert "missing.jsonl" in capsys.readouterr().err


# --------------------------------------------------------------- odd logs


def _log(path: Path, *records: dict) -> Path:
    header = {"type": "header", "t": 0.0, "schema": "emir-console-log/1",
              "started": "2026-12-17T10:00:00+00:00", "robots": ["red", "blue"],
              "source": "serial", "config": {"formation": "behind"}}  # fmt: skip
    lines = [json.dumps(header)] + [json.dumps(r) for r in records]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_odd_records_export_and_report_without_a_traceback(recorded, tmp_path, capsys):
    """A hand-edited or damaged log: a pose without numbers, a NaN, an unknown level."""
    telemetry = next(r for r in read_log(recorded) if r["type"] == "telemetry")
    step = next(r for r in read_log(recorded) if r["type"] == "step" and r["terms"])
    text = _log(
        tmp_path / "odd.jsonl",
        {**telemetry, "robot": "red", "battery_v": None},
        {**telemetry, "robot": "blue", "t": 0.1},
        {**step, "t": 0.2},
        {"type": "pose", "t": 0.2, "robot": "red", "x_cm": None, "y_cm": 1, "heading_deg": 0},
        {"type": "event", "t": 0.3, "level": "debug", "message": None},
    ).read_text()
    log = tmp_path / "odd.jsonl"
    log.write_text(text.replace('"battery_v": null', '"battery_v": NaN'))
    out = tmp_path / "odd.mcap"
    assert main(["export", str(log), "--mcap", str(out), "--csv", str(tmp_path / "csv")]) == 0
    assert main(["report", str(out), "-o", str(tmp_path / "odd.html")]) == 0
    records = list(read_log(out))
    assert [r["type"] for r in records] == ["header", "telemetry", "telemetry", "step", "event"]
    assert records[1]["battery_v"] is None  # JSON has no NaN
    assert records[-1]["level"] == "debug" and records[-1]["message"] == ""


def test_export_into_a_missing_folder_is_one_clear_line(recorded, tmp_path, capsys):
    target = tmp_path / "no" / "such" / "run.mcap"
    assert main(["export", str(recorded), "--mcap", str(target)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(target) in err and "folder" in err
    assert not list(tmp_path.rglob("*.part"))


def test_a_csv_export_into_a_used_folder_leaves_nothing_of_the_earlier_run(recorded, tmp_path):
    out = tmp_path / "csv"
    assert main(["export", str(recorded), "--csv", str(out)]) == 0
    assert len((out / "truth.csv").read_text().splitlines()) > 10
    real = _log(tmp_path / "real.jsonl", {"type": "event", "t": 1.0, "level": "info",
                                           "message": "hello"})  # fmt: skip
    assert main(["export", str(real), "--csv", str(out)]) == 0
    for name in ("truth", "poses", "telemetry"):
        assert len((out / f"{name}.csv").read_text().splitlines()) == 1, name  # header only


def test_a_one_robot_log_reports_that_it_has_no_formation_figures(tmp_path):
    log = tmp_path / "solo.jsonl"
    header = {"type": "header", "t": 0.0, "schema": "emir-console-log/1", "robots": ["red"],
              "source": "serial", "config": {}}  # fmt: skip
    log.write_text(json.dumps(header) + "\n" + json.dumps({"type": "step", "t": 0.0,
                   "formation": "off", "commands": {"red": None}}) + "\n")  # fmt: skip
    assert main(["report", str(log), "-o", str(tmp_path / "solo.html")]) == 0
    assert "No followers" in (tmp_path / "solo.html").read_text()


def test_serve_hands_each_tab_every_watch_option(tmp_path):
    import shlex

    from emir_console.cli import _watch_args, build_parser
    from emir_console.lab.serve import ServeOptions

    config = tmp_path / "my lab" / "emir.toml"
    args = build_parser().parse_args(
        ["serve", "--bus", "tcp/10.0.0.2:7447", "--bus-connect", "tcp/10.0.0.3:7447",
         "--fleet", "lab2", "--bus-user", "ta", "--config", str(config), "--theme", "nord"]
    )  # fmt: skip
    argv = shlex.split(ServeOptions(watch_args=tuple(_watch_args(args))).command)
    watch = build_parser().parse_args(argv[argv.index("watch") :])
    assert (watch.bus, watch.bus_connect, watch.fleet, watch.bus_user, watch.theme) == (
        "tcp/10.0.0.2:7447", ["tcp/10.0.0.3:7447"], "lab2", "ta", "nord",
    )  # fmt: skip
    assert watch.config == str(config)  # a path with a space survives the shell

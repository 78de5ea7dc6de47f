"""The `emir-console` command line: the console itself and the field-debug subcommands."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from emir_console import __version__, protocol
from emir_console.bus_payloads import BusError
from emir_console.calibration import CalibrationError
from emir_console.config import (
    ConfigError,
    default_config_path,
    load_config,
    parse_port_specs,
    parse_robot_names,
    positive,
)
from emir_console.describe import frame_fields, stats_line, telemetry_line
from emir_console.formation import CONTROLLERS, FormationMode
from emir_console.headless import RunOptions, run_real_time, run_simulated
from emir_console.joystick import LeaderMapping, ScriptError, load_script
from emir_console.link import LinkError, RobotLink, describe_ports, list_ports
from emir_console.record import LogError
from emir_console.replay import summarise_log
from emir_console.sim.options import add_world_options, join_negative_values, world_options
from emir_console.theming import remembered_theme

EXIT_USAGE = 2


def _fail(message: str, status: int = EXIT_USAGE) -> int:
    print(f"emir-console: {message}", file=sys.stderr)
    return status


# ---------------------------------------------------------------- packet


_BOOL_WORDS = {"on": 1, "off": 0, "true": 1, "false": 0, "yes": 1, "no": 0}


def _parse_int(text: str) -> int:
    word = text.strip().lower()
    if word in _BOOL_WORDS:
        return _BOOL_WORDS[word]
    try:
        return int(word, 0)
    except ValueError:
        raise protocol.ArgumentError(f"{text!r} is not a whole number") from None


def cmd_packet(args: argparse.Namespace) -> int:
    try:
        values = [_parse_int(a) for a in args.args]
        packet = protocol.command(args.name, *values)
    except protocol.ArgumentError as exc:
        return _fail(str(exc))
    print(packet.decode("ascii"))
    return 0


# ---------------------------------------------------------------- decode


def cmd_decode(args: argparse.Namespace) -> int:
    try:
        frame = protocol.decode_packet(args.packet, verify_checksum=not args.no_verify_checksum)
    except protocol.PacketError as exc:
        return _fail(f"{args.packet!r}: {exc}", 1)
    kind = "status packet" if isinstance(frame, protocol.Telemetry) else "command packet"
    print(f"{kind} {frame.raw.decode('ascii', 'replace')}")
    fields = frame_fields(frame)
    width = max(len(label) for label, _ in fields)
    for label, value in fields:
        print(f"  {label:<{width}}  {value}")
    return 0


# ---------------------------------------------------------------- ports


def cmd_ports(_args: argparse.Namespace) -> int:
    ports = list_ports()
    if not ports:
        print(describe_ports(ports))
        print("check: is Bluetooth on and the robot paired (bluetoothctl paired-devices)?")
        print("       bind it: sudo rfcomm bind 0 <address> 1  -> /dev/rfcomm0")
        print("       USB adapter: is it plugged in (dmesg | tail)?")
        return 0
    width = max(len(p.device) for p in ports)
    for port in ports:
        extra = f"  [{port.hwid}]" if port.hwid and port.hwid != "n/a" else ""
        print(f"{port.device:<{width}}  {port.description or '-'}{extra}")
    return 0


# ---------------------------------------------------------------- monitor


def cmd_monitor(args: argparse.Namespace) -> int:
    """Print every status packet and the link statistics each second; send no motion."""
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()

    def on_frame(frame: protocol.Frame, _arrived: float) -> None:
        if isinstance(frame, protocol.Telemetry):
            lines.put(f"{time.strftime('%H:%M:%S')} {telemetry_line(frame)}")

    link = RobotLink(
        args.url,
        name=args.name or args.url,
        verify_checksum=not args.no_verify_checksum,
    )
    link.add_listener(on_frame)
    try:
        link.start()
    except LinkError as exc:
        return _fail(str(exc), 1)
    _interrupt_on_hangup()
    print(f"monitoring {args.url} (Ctrl-C to stop; no motion commands are sent)", flush=True)
    started = time.monotonic()
    deadline = float("inf") if args.duration is None else started + args.duration
    next_stats = started + 1.0
    try:
        while time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                print(lines.get(timeout=0.1), flush=True)
            if time.monotonic() >= next_stats:
                print(stats_line(link.stats()), flush=True)
                next_stats += 1.0
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:
        # The reader went away (monitor … | head): close quietly, not with a traceback.
        link.close()
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        link.close()
    print(stats_line(link.stats()), flush=True)
    return 0


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _interrupt_on_hangup() -> None:
    """SIGTERM and SIGHUP (terminal gone) end a plain command like Ctrl-C does."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, _raise_interrupt)


# ---------------------------------------------------------------- run


def _mapping(args: argparse.Namespace) -> LeaderMapping:
    limit = LeaderMapping().turn_limit_pct
    if args.turn_limit is not None:
        limit = positive("--turn-limit", args.turn_limit, high=100.0)
    return LeaderMapping(turn_limit_pct=limit)


def _world_options(args: argparse.Namespace, *, simulated: bool) -> dict[str, object]:
    """WorldConfig options from --vary, --start-offset and --radio-latency; raises
    ConfigError."""
    flags = (
        ("--vary", args.vary),
        ("--start-offset", args.start_offset),
        ("--radio-latency", getattr(args, "radio_latency", None)),
    )
    given = [f for f, v in flags if v is not None]
    if not simulated and given:
        flags = " and ".join(given)
        verb = "apply" if len(given) > 1 else "applies"
        raise ConfigError(
            f"{flags} {verb} only to simulated robots, not to robots on --port;"
            f" drop {flags}, or drop --port"
        )
    try:
        return world_options(args)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def cmd_run(args: argparse.Namespace) -> int:
    """A scripted leader and the formation loop, headless; one JSON line at the end."""
    if not args.headless:
        return _fail("run needs --headless for now (the console opens with plain emir-console)")
    try:
        rows = load_script(args.script)
        positive("--rate", args.rate, high=100.0)
        if args.duration is not None:
            positive("--duration", args.duration)
        ports = parse_port_specs(args.port) if args.port else None
        if ports and (args.no_guard or args.no_governor):
            flag = "--no-guard" if args.no_guard else "--no-governor"
            return _fail(
                f"{flag} is for measuring controllers on simulated robots; real robots always "
                "run with the guard and the governor (drop the flag or the --port)"
            )
        robots = list(ports) if ports else parse_robot_names(args.robots)
        world = _world_options(args, simulated=not ports)
        calibration = _run_calibration(args, robots, ports, world)
        options = RunOptions(
            script=rows,
            robots=robots,
            formation=FormationMode(args.formation),
            controller=args.controller,
            rate_hz=args.rate,
            mapping=_mapping(args),
            duration_s=args.duration,
            log=Path(args.log) if args.log else None,
            seed=args.seed,
            world=world,
            ports=ports,
            guard=not args.no_guard,
            governor=not args.no_governor,
            calibration=calibration,
            bus=bus_options(
                args,
                load_config(Path(args.config), required=True).bus if args.config else {},
                driver=True,
            ),
        )
        summary = run_real_time(options) if ports else run_simulated(options)
    except (ScriptError, ConfigError, LogError, LinkError, CalibrationError, BusError) as exc:
        return _fail(str(exc))
    print(json.dumps(summary), flush=True)
    return 0


def _run_calibration(args, robots, ports, world) -> dict:
    """Real robots: the config file's calibration. Simulated: measured now, if asked."""
    from emir_console.calibrate import simulated_calibration

    if ports:
        if args.calibrate:
            raise ConfigError(
                "--calibrate measures simulated robots; calibrate real ones once with"
                " emir-console calibrate --port …, and run reads the config file"
            )
        cfg = load_config(Path(args.config) if args.config else None, required=bool(args.config))
        return {name: c for name, c in cfg.calibration.items() if name in robots}
    if not args.calibrate:
        return {}
    return simulated_calibration(
        robots,
        FormationMode(args.formation),
        seed=args.seed,
        vary_seed=world.get("vary_seed"),
    )


# ---------------------------------------------------------------- calibrate


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure each follower's formation rangers at known gaps; save the corrections."""
    from emir_console.calibrate import (
        Plan,
        calibrations,
        describe,
        fit,
        measure_real,
        measure_simulated,
    )
    from emir_console.calibration import RobotCalibration
    from emir_console.config import save_table

    try:
        ports = parse_port_specs(args.port) if args.port else None
        robots = list(ports) if ports else parse_robot_names(args.robots)
        distances = [args.at] + ([args.second] if args.second is not None else [])
        plan = Plan(tuple(robots), FormationMode(args.formation), tuple(distances), args.samples)
        config_path = Path(args.config) if args.config else default_config_path()
        existing = load_config(config_path).calibration if ports else {}
        world = _world_options(args, simulated=not ports)
        if "radio_latency_s" in world:
            return _fail(
                "--radio-latency does not apply to calibrate: the robots stand still and"
                " each status is read for itself; drop --radio-latency"
            )
        if ports:
            links = [RobotLink(url, name=name) for name, url in ports.items()]
            started = []
            try:
                for link in links:
                    started.append(link.start())
                stages = measure_real(plan, links, _prompt)
            finally:
                for link in started:
                    link.close()
        else:
            stages = measure_simulated(plan, seed=args.seed, vary_seed=world.get("vary_seed"))
        fits = fit(plan, stages)
    except (ConfigError, CalibrationError, LinkError) as exc:
        return _fail(str(exc))
    for line in describe(plan, fits):
        print(line)
    fitted = calibrations(fits)
    if not ports:
        print(
            "simulated robots: nothing saved (run --calibrate measures them before a run);"
            " on real robots give --port NAME=URL for each"
        )
        return 0
    if args.dry_run:
        print(f"--dry-run: {config_path} left as it was")
        return 0
    when = time.strftime("%Y-%m-%d %H:%M")
    for name, calibration in fitted.items():
        merged = existing.get(name, RobotCalibration()).merged(calibration)
        gaps = ", ".join(f"{d:g}" for d in distances)
        comment = f"emir-console calibrate {when}, {plan.formation} at {gaps} cm"
        try:
            save_table(config_path, f"[calibration.{name}]", merged.to_toml(name, comment))
        except OSError as exc:
            return _fail(f"cannot write {config_path}: {exc.strerror or exc}", 1)
    print(f"saved to {config_path}: {', '.join(f'[calibration.{n}]' for n in fitted)}")
    return 0


def _prompt(message: str) -> None:
    print(message, end=": ", flush=True)
    try:
        input()
    except EOFError:
        raise CalibrationError("no operator at the terminal to place the robots") from None


# ---------------------------------------------------------------- replay


def cmd_replay(args: argparse.Namespace) -> int:
    """Open a recorded run in the console's panels, or print its figures."""
    if args.summary or not sys.stdout.isatty():
        try:
            summary = summarise_log(args.log)
        except LogError as exc:
            return _fail(str(exc), 1)
        print(json.dumps(summary), flush=True)
        return 0
    from emir_console.replay_view import RecordedRun, ReplayApp, ReplaySession

    try:
        run = RecordedRun.load(args.log)
    except LogError as exc:
        return _fail(str(exc), 1)
    ReplayApp(ReplaySession(run), theme=args.theme or remembered_theme()).run()
    print(json.dumps(summarise_log(args.log)), flush=True)
    return 0


# ---------------------------------------------------------------- lab tools


def cmd_report(args: argparse.Namespace) -> int:
    """A run's self-contained HTML report, and its plots as PNG files if asked."""
    from emir_console.lab import ExtraMissing

    try:
        from emir_console.lab.report import build_report

        out, pngs = build_report(args.log, args.output, args.png)
    except (LogError, ExtraMissing) as exc:
        return _fail(str(exc), 1)
    print(f"report: {out}")
    for path in pngs:
        print(f"figure: {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """A run log as MCAP (Foxglove, PlotJuggler) and/or CSV files (spreadsheets, pandas)."""
    from emir_console.lab import ExtraMissing
    from emir_console.lab.csv_log import write_csv
    from emir_console.lab.mcap_log import write_mcap
    from emir_console.record import read_log

    if not args.mcap and not args.csv:
        return _fail("export needs --mcap OUT.mcap, --csv DIR, or both")
    try:
        if args.mcap:
            counts = write_mcap(read_log(args.log), args.mcap)
            print(f"mcap: {args.mcap}: {sum(counts.values())} messages on {len(counts)} channels")
        if args.csv:
            counts = write_csv(read_log(args.log), args.csv)
            print(f"csv: {args.csv}: " + ", ".join(f"{k}.csv {v} rows" for k, v in counts.items()))
    except (LogError, ExtraMissing) as exc:
        return _fail(str(exc), 1)
    return 0


def _watch_args(args: argparse.Namespace) -> list[str]:
    """serve's options that each tab's watch takes, as watch's own command line."""
    out: list[str] = []
    for flag, value in (
        ("--bus", args.bus),
        ("--fleet", args.fleet),
        ("--bus-config", args.bus_config),
        ("--bus-user", args.bus_user),
        ("--config", args.config),
        ("--theme", args.theme),
    ):
        if value:
            out += [flag, str(Path(value).resolve()) if flag.endswith("config") else value]
    for endpoint in args.bus_connect or []:
        out += ["--bus-connect", endpoint]
    return out


def cmd_serve(args: argparse.Namespace) -> int:
    """``watch`` in a web browser, one process per tab, through textual-serve."""
    from emir_console.bus import check_options
    from emir_console.bus_payloads import BusError
    from emir_console.lab import ExtraMissing
    from emir_console.lab.serve import ServeError, ServeOptions, serve

    try:
        _file_cfg, watch_bus = _watcher_options(args)
        check_options(watch_bus)  # a bad value fails here, not in every tab
        options = ServeOptions(
            host=args.host,
            port=args.port,
            watch_args=tuple(_watch_args(args)),
            max_tabs=args.max_tabs,
        )
        serve(options)
    except (ConfigError, ServeError, ExtraMissing, BusError) as exc:
        return _fail(str(exc))
    return 0


# ---------------------------------------------------------------- console


def session_options(args: argparse.Namespace):
    """SessionOptions from the command line over the config file; raises ConfigError."""
    from emir_console.gains import GainError, apply_all, default_config
    from emir_console.session import SessionOptions

    config_path = Path(args.config) if args.config else default_config_path()
    file_cfg = load_config(config_path, required=bool(args.config))
    ports = parse_port_specs(args.port) if args.port else (file_cfg.ports or None)
    controller = args.controller or file_cfg.controller or "default"
    if controller not in CONTROLLERS:
        raise ConfigError(f"controller {controller!r}: choose one of {', '.join(CONTROLLERS)}")
    rate = args.rate if args.rate is not None else (file_cfg.rate_hz or 5.0)
    positive("--rate", rate, high=100.0)
    limit = args.turn_limit if args.turn_limit is not None else file_cfg.turn_limit_pct
    mapping = (
        LeaderMapping()
        if limit is None
        else LeaderMapping(turn_limit_pct=positive("--turn-limit", limit, high=100.0))
    )
    configs: dict[str, object] = {}
    for name, table in file_cfg.gains.items():
        try:
            configs[name] = apply_all(default_config(name), table, f"{config_path} [gains.{name}]")
        except GainError as exc:
            raise ConfigError(str(exc)) from None
    options = SessionOptions(
        ports=ports,
        sim_robots=tuple(parse_robot_names(args.robots)),
        formation=FormationMode(args.formation),
        controller=controller,
        rate_hz=rate,
        mapping=mapping,
        joystick_url=args.joystick,
        gamepad=not args.no_gamepad,
        seed=args.seed,
        verify_checksum=not args.no_verify_checksum,
        controller_configs=configs,
        config_path=config_path,
        # The file's ranger corrections are the real robots' (emir-console calibrate);
        # simulated robots are not those robots.
        calibration={n: c for n, c in file_cfg.calibration.items() if n in ports} if ports else {},
        flip_rotation=tuple(
            parse_robot_names(",".join(args.flip_rotation))
            if args.flip_rotation
            else file_cfg.flip_rotation
        ),
    )
    robots = list(ports) if ports else list(options.sim_robots)
    if args.flip_rotation:
        strangers = [n for n in options.flip_rotation if n not in robots]
        if strangers:
            raise ConfigError(
                f"--flip-rotation {','.join(strangers)}: not a robot of this run"
                f" ({', '.join(robots)}); name one of those"
            )
    if args.log_dir:
        options.log_dir = Path(args.log_dir)
    options.bus = bus_options(args, file_cfg.bus, driver=True)
    return options, (args.theme or file_cfg.theme or remembered_theme())


def cmd_console(args: argparse.Namespace) -> int:
    """The operator console (simulated robots unless ports are configured)."""
    from emir_console.session import Session

    try:
        options, theme = session_options(args)
    except ConfigError as exc:
        return _fail(str(exc))
    session = Session(options)
    try:
        session.start(run_loop=False)  # the app runs the loop in a thread worker
    except (LinkError, BusError) as exc:
        return _fail(str(exc), 1)
    try:
        from emir_console.app import GamepadButton, make_app

        app = make_app(session, theme=theme)
        session.on_gamepad_button = lambda action: app.post_message(GamepadButton(action))
        app.run()
    finally:
        session.shutdown()
    names = ", ".join(session.robot_names)
    print(f"emir-console: every robot ({names}) was sent stop.")
    return 0


# ---------------------------------------------------------------- bus


def _add_bus_options(p: argparse.ArgumentParser, *, driver: bool) -> None:
    from emir_console.bus_payloads import DEFAULT_ENDPOINT

    if driver:
        p.add_argument(
            "--bus",
            nargs="?",
            const="",  # on, at the config's [bus] listen or the default
            metavar="ENDPOINT",
            help="publish the fleet on the Zenoh bus, listening at ENDPOINT (the config's"
            f" [bus] listen, else {DEFAULT_ENDPOINT})",
        )
    else:
        p.add_argument(
            "--bus",
            metavar="ENDPOINT",
            help=f"the driving console's bus endpoint ({DEFAULT_ENDPOINT}, unless"
            " --bus-connect names where to join instead)",
        )
    p.add_argument(
        "--bus-connect",
        action="append",
        metavar="ENDPOINT",
        help="also join a Zenoh router or peer here (repeatable)",
    )
    p.add_argument("--fleet", metavar="NAME", help="the fleet's name on the bus (lab)")
    p.add_argument(
        "--bus-config", metavar="FILE", help="a Zenoh JSON5 config: user/password, ACL, TLS"
    )
    p.add_argument("--bus-user", metavar="USER", help="bus user name (password: EMIR_BUS_PASSWORD)")


def bus_options(args: argparse.Namespace, table: dict, *, driver: bool):
    """BusOptions from the command line over the config's [bus]; None: the bus is off.

    The driver listens (at --bus, or the config's listen) and joins --bus-connect;
    a watcher connects to --bus and to --bus-connect (and, given neither, to the
    config's listen or the default endpoint). Raises ConfigError naming a bad value.
    """
    from emir_console.bus import BusOptions
    from emir_console.bus_payloads import DEFAULT_ENDPOINT, DEFAULT_FLEET, BusError

    asked = args.bus is not None or bool(args.bus_connect)
    if driver and not asked and not table.get("enabled", False):
        return None
    connect = tuple(args.bus_connect or table.get("connect", []))
    if driver:
        # Joining a router (--bus-connect) does not listen unless asked (a bare --bus
        # asks): a router on this machine already holds 7447.
        asked_to_listen = args.bus == "" or not connect
        default_listen = [DEFAULT_ENDPOINT] if asked_to_listen else []
        listen = (args.bus,) if args.bus else tuple(table.get("listen", default_listen))
    else:
        listen = ()
        # Told where to join (a router), a watcher goes there only; else to the driver.
        first = args.bus or (None if connect else (table.get("listen") or [DEFAULT_ENDPOINT])[0])
        if first is not None:
            connect = (first, *[c for c in connect if c != first])
    config_file = args.bus_config or table.get("zenoh_config")
    try:
        return BusOptions(
            listen=listen,
            connect=connect,
            fleet=args.fleet or table.get("fleet", DEFAULT_FLEET),
            zenoh_config=Path(config_file) if config_file else None,
            user=args.bus_user or table.get("user"),
            password=table.get("password"),
        )
    except BusError as exc:
        raise ConfigError(str(exc)) from None


def _watcher_options(args: argparse.Namespace):
    """(the config file, the BusOptions) of a watcher: watch, and serve's tabs."""
    file_cfg = load_config(
        Path(args.config) if args.config else default_config_path(),
        required=bool(args.config),
    )
    options = bus_options(args, file_cfg.bus, driver=False)
    assert options is not None  # a watcher's bus is always on
    return file_cfg, options


def cmd_watch(args: argparse.Namespace) -> int:
    """The fleet from the bus, read-only: no links; Space is the fleet e-stop."""
    from emir_console.bus import BusWatcher
    from emir_console.bus_payloads import BusError

    try:
        file_cfg, options = _watcher_options(args)
        watcher = BusWatcher(options).start()
    except (ConfigError, BusError) as exc:
        return _fail(str(exc))
    try:
        from emir_console.watch import make_watch_app

        make_watch_app(watcher, theme=args.theme or file_cfg.theme or remembered_theme()).run()
    finally:
        watcher.close()
    return 0


def _add_console_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port",
        action="append",
        metavar="NAME=URL",
        help="a real robot, repeated, leader first (e.g. red=/dev/rfcomm0)",
    )
    p.add_argument(
        "--config", metavar="FILE", help=f"config file (default {default_config_path()})"
    )
    p.add_argument("--theme", help="a Textual theme or one of the project's (emir-high-contrast…)")
    p.add_argument("--formation", choices=[m.value for m in FormationMode], default="off")
    p.add_argument("--controller", choices=list(CONTROLLERS))
    p.add_argument("--rate", type=float, help="control loop rate, Hz (5, as the thesis)")
    p.add_argument("--turn-limit", type=float, metavar="PCT", help="leader turn limit (10 %%)")
    p.add_argument("--joystick", metavar="URL", help="the eMIR phone app on a serial URL")
    p.add_argument("--no-gamepad", action="store_true", help="do not look for a gamepad")
    p.add_argument("--robots", default="red,blue", help="simulated robots, leader first")
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--no-verify-checksum", action="store_true", help="accept wrong checksums")
    p.add_argument("--log-dir", metavar="DIR", help="where 'r' records logs (./runs)")
    p.add_argument(
        "--flip-rotation",
        action="append",
        metavar="NAME",
        help="a robot whose firmware turns right for positive rotation (repeatable)",
    )
    _add_bus_options(p, driver=True)


# ---------------------------------------------------------------- parser


def _command_help() -> str:
    rows = []
    for spec in protocol.COMMANDS:
        names = " ".join(a.name.upper() for a in spec.args)
        ranges = ", ".join(
            f"{a.name} {a.low}..{a.high}{(' ' + a.unit) if a.unit else ''}" for a in spec.args
        )
        rows.append(f"  {spec.name:<17} {names:<16} {ranges}")
    return "commands:\n" + "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="emir-console",
        description="Terminal operator console for eMIR robots. With no subcommand it starts"
        " the console (on simulated robots unless --port or --config says otherwise).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    _add_console_options(parser)
    parser.set_defaults(func=cmd_console)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "packet",
        help="print a command packet, e.g. 'packet move 50 -20'",
        description="Print the 10-byte command packet for NAME with ARGS.",
        epilog=_command_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", choices=list(protocol.COMMANDS_BY_NAME), metavar="NAME")
    p.add_argument("args", nargs="*", metavar="ARG", help="whole numbers (on/off for 0/1)")
    p.set_defaults(func=cmd_packet)

    p = sub.add_parser(
        "decode",
        help="decode a status or command packet, field by field",
        description="Print every field of PACKET with units, or exactly what is wrong with it.",
    )
    p.add_argument("packet", help="e.g. '#0132ECE1/' or '*1112…/' (quote it in the shell)")
    p.add_argument("--no-verify-checksum", action="store_true", help="accept a wrong checksum")
    p.set_defaults(func=cmd_decode)

    p = sub.add_parser(
        "ports",
        help="list serial ports",
        description="List serial ports with descriptions, and what to check when there are none.",
    )
    p.set_defaults(func=cmd_ports)

    p = sub.add_parser(
        "monitor",
        help="print a robot's status packets and link statistics",
        description="Connect to URL, ask for telemetry, print one line per status packet and"
        " the link statistics every second until Ctrl-C. Sends no motion commands.",
    )
    p.add_argument("url", help="/dev/rfcomm0, COM5, socket://127.0.0.1:7001, loop://")
    p.add_argument("--name", help="a label for the robot")
    p.add_argument("--no-verify-checksum", action="store_true", help="accept wrong checksums")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser(
        "run",
        help="run a scripted leader and the formation loop (--headless)",
        description="Drive the leader from a CSV joystick timeline (header t,x,y; each row"
        " held until the next; the last row marks the end) with the formation loop on. Without"
        " --port the robots are simulated and the run goes faster than real time; with --port"
        " (repeated, leader first) it runs in real time. Prints one JSON line of figures.",
    )
    p.add_argument("--headless", action="store_true", help="no console UI (required for now)")
    p.add_argument("--script", required=True, help="the joystick timeline, CSV t,x,y")
    p.add_argument("--port", action="append", metavar="NAME=URL", help="a real robot")
    p.add_argument("--robots", default="red,blue", help="simulated robots, leader first")
    p.add_argument("--formation", choices=[m.value for m in FormationMode], default="behind")
    p.add_argument("--controller", choices=list(CONTROLLERS), default="default")
    p.add_argument("--rate", type=float, default=5.0, help="control loop rate, Hz (5)")
    p.add_argument("--turn-limit", type=float, metavar="PCT", help="leader turn limit (10 %%)")
    p.add_argument("--duration", type=float, metavar="S", help="run length (the script's)")
    p.add_argument("--log", metavar="FILE", help="record the run (JSON Lines)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument(
        "--no-guard",
        action="store_true",
        help="measure a bare controller: no raw-reading guard (simulated robots only)",
    )
    p.add_argument(
        "--no-governor",
        action="store_true",
        help="do not shape the leader to the formation's envelope (simulated robots only)",
    )
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="simulated robots: calibrate their rangers at the reference gap first, as an"
        " operator would (real robots use the config file's [calibration.NAME])",
    )
    p.add_argument("--config", metavar="FILE", help="config file for real robots' calibration")
    _add_bus_options(p, driver=True)
    add_world_options(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "watch",
        help="watch a fleet from the bus, read-only (Space: fleet e-stop)",
        description="The console's panels, formation panel and plots, drawn from the Zenoh"
        " bus alone: watch opens no links and drives nothing. Space puts the fleet e-stop,"
        " which every robot obeys. Start the driving console with --bus first.",
    )
    _add_bus_options(p, driver=False)
    p.add_argument("--config", metavar="FILE", help=f"config file ({default_config_path()})")
    p.add_argument("--theme", help="a Textual theme or one of the project's")
    p.set_defaults(func=cmd_watch)

    p = sub.add_parser(
        "calibrate",
        help="measure the formation rangers at a known gap and save their corrections",
        description="Stand the robots in formation, still, each follower square to the robot"
        " ahead at --at cm (and, asked for, at --second cm). Each follower's formation pair"
        " (bb/cc behind, dd/ee beside) is read for --samples status packets per gap; the"
        " corrections (reading × scale + offset) go into the config file's"
        " [calibration.NAME] tables, which the console and run use. Without --port the"
        " simulated robots are measured and nothing is saved.",
    )
    p.add_argument("--port", action="append", metavar="NAME=URL", help="a real robot, leader first")
    p.add_argument("--robots", default="red,blue", help="simulated robots, leader first")
    p.add_argument("--formation", choices=["behind", "beside"], default="behind")
    p.add_argument("--at", type=float, default=17.0, metavar="CM", help="the gap (17 cm)")
    p.add_argument("--second", type=float, metavar="CM", help="a second gap, for a scale (30)")
    p.add_argument("--samples", type=int, default=50, help="status packets per gap (50)")
    p.add_argument("--config", metavar="FILE", help=f"config file ({default_config_path()})")
    p.add_argument("--dry-run", action="store_true", help="measure and print, save nothing")
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    add_world_options(p)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser(
        "replay",
        help="replay a recorded run (viewer), or print its figures",
        description="Open a run recorded with --log (or 'r' in the console) in the console's"
        " panels and plots, with play/pause and seeking; with --summary, or when the output"
        " is not a terminal, print its figures as one JSON line.",
    )
    p.add_argument("log", help="a JSON Lines log written by emir-console")
    p.add_argument("--summary", action="store_true", help="print the figures, open no viewer")
    p.add_argument("--theme", help="the viewer's theme")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "report",
        help="a run's report: one self-contained HTML page of its figures and plots",
        description="Write an HTML page (viewable offline) with the run's summary table, the"
        " figures replay prints, and plots: gap and bearing against their bands, commanded"
        " against reported speed and rotation, PID terms, battery, and the simulator's"
        " tracks. LOG is a JSON Lines log or its MCAP export.",
    )
    p.add_argument("log", help="a run log (JSON Lines) or its MCAP export")
    p.add_argument("-o", "--output", metavar="FILE.html", help="the page (LOG with .html)")
    p.add_argument("--png", metavar="DIR", help="also write each plot as DIR/<name>.png")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "export",
        help="a run log as MCAP (Foxglove, PlotJuggler) or CSV (spreadsheets, pandas)",
        description="Convert a run log: --mcap writes one channel per robot's telemetry and"
        " commands, the formation terms, the joystick, events (foxglove.Log) and, for"
        " simulated runs, true poses (foxglove.PoseInFrame), each with a JSON Schema;"
        " --csv writes one CSV per record type, with units in the column names.",
    )
    p.add_argument("log", help="a run log (JSON Lines) or its MCAP export")
    p.add_argument("--mcap", metavar="OUT.mcap", help="write an MCAP file")
    p.add_argument("--csv", metavar="DIR", help="write CSV files into DIR")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "serve",
        help="watch the fleet in a web browser (textual-serve; read-only, one process per tab)",
        description="Serve 'watch' over HTTP with textual-serve: each browser tab runs its own"
        " read-only watcher on the bus, opening no links (Space: the fleet e-stop). Listens"
        " on loopback unless --host says otherwise; the page loads nothing from the internet.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (8000)")
    p.add_argument(
        "--max-tabs", type=int, default=8, help="watchers (browser tabs) at most at once (8)"
    )
    _add_bus_options(p, driver=False)
    p.add_argument("--config", metavar="FILE", help=f"config file ({default_config_path()})")
    p.add_argument("--theme", help="the watcher's theme")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "sim",
        help="serve simulated robots on TCP endpoints or pseudo-terminals",
        description="Serve simulated eMIR robots, each on its own endpoint, until Ctrl-C.",
    )
    try:
        from emir_console.sim import command as sim_command
    except ImportError:  # pragma: no cover - the simulator is part of the package
        sim_command = None
    if sim_command is not None:
        sim_command.configure_parser(p)
        p.set_defaults(func=sim_command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # The reader went away (run … | head): end quietly, as monitor does, not with a
        # traceback; point stdout at /dev/null so the interpreter's final flush is quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""`gcs`: the ground station's command line (thin: the engine is gcs.session).

    gcs [--connect S] [--lockstep] [--signing-key F]      the TUI (gcs.tui.run(args))
    gcs fly --scenario paper-2 --controller rdcdrc [--baselines paper|tuned] [--lockstep]
            [--connect S] [--record PATH] [--signing-key F]
    gcs compare --scenario paper-2 [--baselines paper|tuned] [--lockstep] ...
    gcs recover LOG.mcap
    gcs export LOG.mcap --tlog OUT.tlog
    gcs import IN.tlog --mcap OUT.mcap
    gcs report LOG.mcap... --out DIR [--onboard SITL.mcap]

With no --connect, fly and compare start a local SITL child (gcs.embedded). Exit codes:
0 done, 1 the flight or the tool failed, 2 bad input (a malformed scenario, a bad
--connect string, an unreadable key file, a bad parameter), 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import logging
import sys
from importlib import resources
from pathlib import Path
from typing import Iterator, Sequence

from gcs import __version__

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

log = logging.getLogger("gcs")

#: Events worth a line on stderr during a headless flight.
_SHOWN_EVENTS = ("link_lost", "link_regained", "link_fault", "recv_error", "command_failed", "param_refused",
                 "recorder_error", "vehicle_found")


class UsageError(Exception):
    """Bad input: reported on stderr with exit code 2."""


class FlightFailed(Exception):
    """The vehicle or the flight failed: reported on stderr with exit code 1."""


# --- parser --------------------------------------------------------------------------------


def _add_link_options(p: argparse.ArgumentParser, top: bool = False) -> None:
    # On the sub-commands the defaults are suppressed so `gcs --connect X fly` keeps X.
    d = (lambda value: value) if top else (lambda value: argparse.SUPPRESS)
    p.add_argument("--connect", metavar="CONN", default=d(None),
                   help="pymavlink connection string of a running SITL (e.g. udpout:127.0.0.1:14560); "
                        "default: start a local SITL child")
    p.add_argument("--lockstep", action="store_true", default=d(False),
                   help="the vehicle runs lockstep: a virtual clock, as fast as the link allows")
    p.add_argument("--signing-key", metavar="FILE", default=d(None),
                   help="MAVLink 2 signing key: 32 raw bytes, or a passphrase (its SHA-256)")
    p.add_argument("--vehicle-timeout", type=float, default=d(15.0), metavar="S",
                   help="seconds to wait for the vehicle's HEARTBEAT (default 15)")


def _add_flight_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="paper-1, paper-2, paper-3 or a scenario .toml file")
    p.add_argument("--baselines", default="paper", choices=("paper", "tuned"),
                   help="gain preset of the PID and CDRC baselines (CTRL_PRESET, default paper)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter before flying (repeatable)")
    p.add_argument("--log-dir", default=argparse.SUPPRESS, help="folder of the recordings (default logs/)")
    p.add_argument("--sitl-log-dir", default=None, metavar="DIR",
                   help="embedded SITL: write its onboard log into DIR (default: none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_link_options(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs", description="rdcdrc ground station")
    parser.add_argument("--version", action="version", version=f"gcs {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    _add_link_options(parser, top=True)
    parser.add_argument("--log-dir", default="logs", help="folder of the recordings (default logs/)")
    parser.add_argument("--no-record", dest="record", action="store_false",
                        help="TUI: do not record from the start (R starts and stops a recording)")
    parser.set_defaults(record=True)
    sub = parser.add_subparsers(dest="command")

    p = sub.add_parser("fly", help="fly a scenario headless and print its error table")
    p.add_argument("--controller", default="rdcdrc", help="pid, cdrc or rdcdrc (default rdcdrc)")
    p.add_argument("--record", metavar="PATH", default=None,
                   help="the recording's path (default logs/gcs-<UTC time>.mcap)")
    _add_flight_options(p)

    p = sub.add_parser("compare", help="fly a scenario with PID, CDRC and RDCDRC and print the paper's table")
    p.add_argument("--controllers", default="pid,cdrc,rdcdrc", help="comma-separated (default pid,cdrc,rdcdrc)")
    _add_flight_options(p)

    p = sub.add_parser("recover", help="rebuild LOG.recovered.mcap from a recording whose writer was killed")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--output", "-o", default=None, help="output path (default LOG.recovered.mcap)")

    p = sub.add_parser("export", help="write a recording's frames as a MAVProxy tlog")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--tlog", required=True, metavar="OUT.tlog")

    p = sub.add_parser("import", help="write a recording from a MAVProxy tlog")
    p.add_argument("tlog", metavar="IN.tlog")
    p.add_argument("--mcap", required=True, metavar="OUT.mcap")

    p = sub.add_parser("replay", help="open a recording in the TUI's replay screen")
    p.add_argument("log", metavar="LOG.mcap")

    p = sub.add_parser("report", help="tables (Markdown) and figures (PNG) from recordings")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--onboard", action="append", default=None, metavar="SITL.mcap",
                   help="an onboard log of the SITL (repeatable)")
    return parser


# --- inputs --------------------------------------------------------------------------------


def _load_inputs(args) -> tuple:
    """Scenario, signing key and connection checked before anything starts (UsageError)."""
    from gcs.link import LinkConfigError, load_signing_key, validate_connection_string
    from protocol.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    key = None
    if args.signing_key:
        try:
            key = load_signing_key(args.signing_key)
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
    if args.connect is not None:
        try:
            validate_connection_string(args.connect)
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
    overrides = _parse_params(args.param)
    return scenario, key, overrides


def _parse_params(items: Sequence[str]) -> dict[str, float]:
    from protocol.params import ParamError, spec

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE")
        try:
            spec(name)
            out[name] = float(value)
        except ParamError as exc:
            raise UsageError(f"--param {item!r}: {exc}") from None
        except ValueError:
            raise UsageError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def _controller(name: str) -> str:
    from protocol.params import CONTROLLER_NAMES

    key = name.strip().lower()
    if key not in CONTROLLER_NAMES:
        raise UsageError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}")
    return key


def scenario_text(arg: str) -> str:
    """The TOML text of a scenario argument (a shipped name or a file), for the recording's metadata."""
    path = Path(arg)
    if path.suffix == ".toml" or path.exists():
        return path.read_text()
    return (resources.files("protocol") / "scenarios" / f"{arg}.toml").read_text()


# --- the vehicle -----------------------------------------------------------------------------


@contextlib.contextmanager
def _vehicle_session(args, key: bytes | None, first_recording: tuple[Path, dict] | None = None) -> Iterator:
    """An embedded SITL (unless --connect) and a started session with a vehicle found.
    first_recording (path, metadata): recorded from the link's first frame on."""
    from gcs.embedded import EmbeddedSitl, EmbeddedSitlError
    from gcs.link import LinkConfigError
    from gcs.session import GcsSession, SessionConfig

    with contextlib.ExitStack() as stack:
        connection = args.connect
        if connection is None:
            sitl = EmbeddedSitl(lockstep=args.lockstep, signing_key_path=args.signing_key,
                                log_dir=args.sitl_log_dir)
            try:
                stack.enter_context(sitl)
            except EmbeddedSitlError as exc:
                raise FlightFailed(str(exc)) from None
            connection = sitl.connection_string
        session = GcsSession(SessionConfig(connection=connection, lockstep=args.lockstep, signing_key=key))
        try:
            session.start()
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
        stack.callback(session.close)
        if first_recording is not None:
            session.start_recording(*first_recording)
        if not session.wait_vehicle(args.vehicle_timeout):
            raise FlightFailed(f"no vehicle HEARTBEAT on {connection} within {args.vehicle_timeout:g} s")
        yield session


def _new_recording_path(args, explicit: str | None) -> Path:
    if explicit:
        return Path(explicit)
    from sitl.onboard_log import default_log_path

    folder = Path(args.log_dir)
    folder.mkdir(parents=True, exist_ok=True)
    return default_log_path(folder, "gcs", dt.datetime.now(dt.timezone.utc))


def _set_param(session, name: str, value: float, timeout_s: float = 10.0) -> None:
    res = session.set_param(name, value).result(timeout_s)
    if not res.accepted:
        raise FlightFailed(f"parameter {res.describe()}")


def _prepare_vehicle(session, controller: str, baselines: str, overrides: dict[str, float]) -> dict[str, float]:
    """Controller, preset and overrides set by PARAM_SET while disarmed; returns the table after."""
    from protocol.params import controller_index, preset_index

    session.fetch_params()
    _set_param(session, "CTRL_PRESET", preset_index(baselines))
    _set_param(session, "CTRL_TYPE", controller_index(controller))
    for name, value in overrides.items():
        _set_param(session, name, value)
    return session.fetch_params()


def _flight_metadata(args, scenario, controller: str) -> dict:
    return {"scenario": scenario.name, "scenario_arg": args.scenario, "scenario_toml": scenario_text(args.scenario),
            "controller": controller, "baselines": args.baselines, "command": " ".join(sys.argv[1:]) or "gcs"}


def _fly_one(session, args, scenario, controller: str, overrides: dict[str, float], path: Path, err) -> bool:
    """One flight into one recording (closed at the end; started here unless it already runs at
    `path`); returns whether the recording is whole. A failing recording is reported and the
    flight goes on."""
    rec = session.recorder
    if rec is None or session.recording_path != path:
        rec = session.start_recording(path, _flight_metadata(args, scenario, controller))
    if rec.error:
        err.print(f"gcs: {rec.error}; flying without a recording", markup=False, highlight=False)
    try:
        params = _prepare_vehicle(session, controller, args.baselines, overrides)
        session.update_metadata({"params": params, "thrust_norm": session.thrust_norm()})
        player = session.fly(scenario, info={"controller": controller, "baselines": args.baselines})
        _show_progress(session, player, f"{scenario.name} {controller.upper()}", err, args.no_progress)
        progress = session.wait_flight(10.0)
        if progress is None or progress.state.value != "done":
            raise FlightFailed(f"flight {scenario.name}/{controller} failed: "
                               f"{progress.error if progress else 'no flight'}")
    finally:
        stats = session.stop_recording()
    error = (stats or {}).get("error")
    if error and not rec.error:
        err.print(f"gcs: {error}", markup=False, highlight=False)
    return not error


def _show_progress(session, player, label: str, err, quiet: bool) -> None:
    from rich.progress import BarColumn, Progress, TextColumn

    def status() -> str:
        h = session.health().link
        rtt = f"{h.rtt_p50_ms:.2f} ms" if h.rtt_p50_ms is not None else "-"
        return (f"sp {h.setpoint_rate_hz:5.0f}/s  tel {h.telemetry_rate_hz:5.1f}/s  rtt {rtt}  "
                f"loss {h.rx_loss_pct:.2f}%")

    def on_event(ev) -> None:
        if ev.kind in _SHOWN_EVENTS or (ev.kind == "statustext" and ev.data.get("severity", 6) <= 4):
            err.print(f"[{ev.kind}] {ev.text}", markup=False, highlight=False)

    unsubscribe = session.subscribe(on_event)
    try:
        total = player.scenario.duration_s
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed:6.1f}/{task.total:g} s"),
                      TextColumn("{task.fields[status]}"), console=err, disable=quiet, transient=False) as bar:
            task = bar.add_task(label, total=total, status="")
            while not player.wait(0.1):
                bar.update(task, completed=player.progress().scenario_time_s, status=status())
            bar.update(task, completed=player.progress().scenario_time_s, status=status())
    except KeyboardInterrupt:
        player.abort("interrupted")
        player.wait(5.0)
        raise
    finally:
        unsubscribe()


# --- commands ----------------------------------------------------------------------------------


def _err_console():
    from rich.console import Console

    return Console(stderr=True, soft_wrap=True)


def cmd_fly(args) -> int:
    from gcs.errors import format_error_table, last_flight_errors

    controller = _controller(args.controller)
    scenario, key, overrides = _load_inputs(args)
    err = _err_console()
    path = _new_recording_path(args, args.record)
    with _vehicle_session(args, key, (path, _flight_metadata(args, scenario, controller))) as session:
        recorded = _fly_one(session, args, scenario, controller, overrides, path, err)
    if not recorded:
        raise FlightFailed(f"the flight completed but its recording {path} failed: no error table")
    fl = last_flight_errors(path, scenario)
    mode = "lockstep" if args.lockstep else "real time"
    sys.stdout.write(format_error_table(fl, f"{scenario.name} / {controller.upper()} ({mode}, baselines "
                                            f"{args.baselines}): tracking error from the recording") + "\n")
    sys.stdout.write(f"recording: {path}\n")
    return EXIT_OK


def cmd_compare(args) -> int:
    from gcs.errors import last_flight_errors
    from protocol.metrics import format_table

    controllers = [_controller(c) for c in args.controllers.split(",") if c.strip()]
    if not controllers:
        raise UsageError("--controllers: none given")
    scenario, key, overrides = _load_inputs(args)
    err = _err_console()
    stats = {}
    paths = {}
    first = _new_recording_path(args, None)
    with _vehicle_session(args, key, (first, _flight_metadata(args, scenario, controllers[0]))) as session:
        for i, ctrl in enumerate(controllers):
            path = first if i == 0 else _new_recording_path(args, None)
            if not _fly_one(session, args, scenario, ctrl, overrides, path, err):
                raise FlightFailed(f"the {ctrl} flight's recording {path} failed: no table")
            paths[ctrl] = path
    for ctrl, path in paths.items():
        stats[ctrl] = last_flight_errors(path, scenario).stats
    title = (f"{scenario.paper_table or scenario.name}: max |tracking error| ({scenario.title}, baselines "
             f"{args.baselines}, {'lockstep' if args.lockstep else 'real time'}, from the recordings)")
    sys.stdout.write(format_table(stats, scenario.paper_max_error_deg or None, title) + "\n")
    for ctrl, path in paths.items():
        sys.stdout.write(f"recording {ctrl}: {path}\n")
    return EXIT_OK


def cmd_recover(args) -> int:
    from gcs.recover import recover

    res = recover(args.log, args.output)
    span = ""
    if res.first_log_time_ns is not None and res.last_log_time_ns is not None:
        span = f", {(res.last_log_time_ns - res.first_log_time_ns) / 1e9:.1f} s"
    sys.stdout.write(f"{res.output}: {res.messages} messages in {res.chunks} chunks{span}"
                     f"{f'; {res.bytes_discarded} bytes of a cut tail dropped' if res.truncated else ''}\n")
    return EXIT_OK


def cmd_export(args) -> int:
    from gcs.tlog import export_tlog

    n = export_tlog(args.log, args.tlog)
    sys.stdout.write(f"{args.tlog}: {n} frames\n")
    return EXIT_OK


def cmd_import(args) -> int:
    from gcs.tlog import import_tlog

    res = import_tlog(args.tlog, args.mcap)
    sys.stdout.write(f"{args.mcap}: {res.frames} frames ({res.decoded} decoded, {res.undecoded} kept raw only)"
                     f"{'; the last frame was cut' if res.truncated else ''}\n")
    return EXIT_OK


def cmd_report(args) -> int:
    try:
        from gcs.report import build_report
    except ImportError as exc:
        raise FlightFailed(f"gcs report is not available in this build ({exc})") from None
    onboard = [Path(p) for p in args.onboard] if args.onboard else None
    res = build_report([Path(p) for p in args.logs], Path(args.out), onboard=onboard)
    text = getattr(res, "text", None)
    sys.stdout.write((text if text else str(res)).rstrip("\n") + "\n")
    return EXIT_OK


def cmd_tui(args) -> int:
    from gcs import tui

    return int(tui.run(args) or 0)


def cmd_replay(args) -> int:
    from gcs.tui import run_replay

    return int(run_replay(Path(args.log), args) or 0)


_COMMANDS = {"replay": cmd_replay, "fly": cmd_fly, "compare": cmd_compare, "recover": cmd_recover, "export": cmd_export,
             "import": cmd_import, "report": cmd_report, None: cmd_tui}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from gcs.logerrors import LogError

    try:
        return _COMMANDS[args.command](args)
    except UsageError as exc:
        sys.stderr.write(f"gcs: error: {exc}\n")
        return EXIT_USAGE
    except (FlightFailed, LogError, OSError) as exc:
        sys.stderr.write(f"gcs: {exc}\n")
        return EXIT_FAILED
    except KeyboardInterrupt:
        sys.stderr.write("gcs: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

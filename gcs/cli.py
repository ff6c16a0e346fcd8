"""`gcs`: the ground station's command line (thin: the engine is gcs.engine.session).

    gcs [--connect S] [--lockstep] [--signing-key F] [--no-record]   the TUI (gcs.tui.run(args))
    gcs fly --scenario paper-2 --controller rdcdrc [--baselines paper|tuned] [--lockstep]
            [--connect S] [--record PATH] [--signing-key F] [--json]
    gcs compare --scenario paper-2 [--controllers pid,cdrc,rdcdrc] [--lockstep] [--json] ...
    gcs recover LOG.mcap
    gcs export LOG.mcap --tlog OUT.tlog
    gcs import IN.tlog --mcap OUT.mcap
    gcs report LOG.mcap... --out DIR [--onboard SITL.mcap...] [--json]
    gcs replay LOG.mcap

Options anywhere: every option means the same before or after the sub-command
(`gcs --lockstep fly ...` = `gcs fly ... --lockstep`); one that does not apply to the
sub-command is refused with exit 2 and one line saying so, never ignored. `OPTIONS`
is the one table of options and of the sub-commands each applies to.

`--json` (fly, compare, report): stdout is exactly one JSON document,
protocol.results.results_document(runs); everything for people goes to stderr. The
figures of fly and compare come from their recordings, computed as `gcs report` computes
them, so `gcs fly --json` and `gcs report --json` on the same recording agree.

With no --connect, fly and compare start a local SITL child (gcs.embedded), which
writes its onboard log into the log folder (--sitl-log-dir DIR elsewhere, --no-sitl-log
none). Exit codes: 0 done, 1 the flight or the tool failed, 2 bad input (a malformed
scenario, a bad --connect string, an unreadable key file, a bad parameter, a misplaced
option), 130 interrupted (Ctrl-C: the flight is disarmed and the link closed quietly).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import logging
import signal
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

from gcs import __version__

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
#: how often the progress bar's link figures are computed, s
STATUS_PERIOD_S = 0.5

log = logging.getLogger("gcs")


class UsageError(Exception):
    """Bad input: reported on stderr in one line with exit code 2."""


class FlightFailed(Exception):
    """The vehicle or the flight failed: reported on stderr with exit code 1."""


class FlightCutShort(FlightFailed):
    """A flight that armed and then failed (the vehicle stopped answering, ...): its table from
    the recording is still shown, marked not complete, and then the one line, exit code 1."""


# --- the options -----------------------------------------------------------------------------

TUI = "tui"  #: `gcs` with no sub-command
COMMANDS = ("fly", "compare", "recover", "export", "import", "report", "replay", "link-budget")
_LINKED = frozenset({TUI, "fly", "compare"})
_FLIGHTS = frozenset({"fly", "compare"})
_ALL = frozenset({TUI, *COMMANDS})


@dataclass(frozen=True)
class Option:
    """One command-line option: its flags, argparse keywords, default, and where it applies."""

    flags: tuple[str, ...]
    commands: frozenset[str]
    default: Any = None
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def dest(self) -> str:
        return str(self.kwargs.get("dest") or self.flags[-1].lstrip("-").replace("-", "_"))

    @property
    def action(self) -> str | None:
        return self.kwargs.get("action")


OPTIONS: tuple[Option, ...] = (
    Option(("-v", "--verbose"), _ALL, 0, {"action": "count", "help": "more log output (-vv: debug)"}),
    Option(("--connect",), _LINKED, None,
           {"metavar": "CONN", "help": "pymavlink connection string of a running SITL (e.g. udpout:127.0.0.1:14560); "
                                       "default: start a local SITL child"}),
    Option(("--lockstep",), _LINKED, False,
           {"action": "store_true", "help": "the vehicle runs lockstep: a virtual clock, as fast as the link allows"}),
    Option(("--signing-key",), _LINKED, None,
           {"metavar": "FILE", "help": "MAVLink 2 signing key: 32 raw bytes, or a passphrase (its SHA-256)"}),
    Option(("--target-system",), _LINKED, 1,
           {"type": int, "metavar": "N", "help": "the vehicle's MAVLink system id on a link several systems share "
                                                 "(default 1); the others are counted and ignored"}),
    Option(("--vehicle-timeout",), _LINKED, 15.0,
           {"type": float, "metavar": "S",
            "help": "seconds to wait for the vehicle's HEARTBEAT (default 15); in the TUI, the wait "
                    "before it says `no vehicle yet` (it keeps trying)"}),
    Option(("--log-dir",), _LINKED, "logs",
           {"metavar": "DIR", "help": "folder of the recordings and of the embedded SITL's onboard log "
                                      "(default logs/)"}),
    Option(("--no-record",), _LINKED, False,
           {"action": "store_true", "help": "keep no recording (TUI: R starts one; fly/compare: the table is "
                                            "computed from a temporary one, deleted afterwards)"}),
    Option(("--scenario-dir",), frozenset({TUI}), None,
           {"action": "append", "metavar": "DIR", "dest": "scenario_dir",
            "help": "a folder whose .toml scenarios the TUI and its Foxglove clients may start (repeatable; "
                    "default scenarios/ of the current directory); other paths are refused unread"}),
    Option(("--scenario",), _FLIGHTS, None,
           {"metavar": "NAME|FILE", "help": "paper-1, paper-2, paper-3 or a scenario .toml file (required)"}),
    Option(("--baselines",), _FLIGHTS, "paper",
           {"choices": ("paper", "tuned"), "help": "gain preset of the PID and CDRC baselines (CTRL_PRESET, "
                                                   "default paper)"}),
    Option(("--param",), _FLIGHTS, None,
           {"action": "append", "metavar": "NAME=VALUE", "help": "set a vehicle parameter before flying (repeatable)"}),
    Option(("--preset-file",), _FLIGHTS, None,
           {"metavar": "FILE.toml", "help": "load a preset file (NAME = value; `sitl tune` writes them) after "
                                            "--baselines and before each --param"}),
    Option(("--link",), _FLIGHTS, None,
           {"metavar": "PROFILE", "help": "emulate a radio link in the vehicle's endpoint: perfect, wifi, sik-57k, "
                                          "sik-115k, lossy-bursty (sets its LINK_* parameters before --param)"}),
    Option(("--foxglove",), frozenset({TUI, "fly", "compare", "replay"}), None,
           {"metavar": "[HOST:]PORT", "help": "serve the live channels, parameters and commands (replay: "
                                              "playback) to Foxglove over its WebSocket protocol "
                                              "(default host 127.0.0.1)"}),
    Option(("--sitl-log-dir",), _LINKED, None,
           {"metavar": "DIR", "help": "embedded SITL: write its onboard log into DIR (default: the --log-dir)"}),
    Option(("--no-sitl-log",), _LINKED, False,
           {"action": "store_true", "help": "embedded SITL: write no onboard log"}),
    Option(("--no-progress",), _FLIGHTS, False, {"action": "store_true", "help": "no progress bar"}),
    Option(("--json",), frozenset({"fly", "compare", "report"}), False,
           {"action": "store_true", "help": "print one JSON document of the runs' metrics on stdout "
                                            "(human text on stderr)"}),
    Option(("--controller",), frozenset({"fly"}), "rdcdrc",
           {"help": "pid, cdrc or rdcdrc (default rdcdrc)"}),
    Option(("--record",), frozenset({"fly"}), None,
           {"metavar": "PATH", "dest": "record_path",
            "help": "the recording's path (default <log-dir>/gcs-<UTC time>.mcap)"}),
    Option(("--controllers",), frozenset({"compare"}), "pid,cdrc,rdcdrc",
           {"help": "comma-separated (default pid,cdrc,rdcdrc)"}),
    Option(("--profile",), frozenset({"link-budget"}), None,
           {"metavar": "PROFILE", "help": "the link profile to budget: perfect, wifi, sik-57k, sik-115k, "
                                          "lossy-bursty (required)"}),
    Option(("-o", "--output"), frozenset({"recover"}), None,
           {"metavar": "PATH", "help": "output path (default LOG.recovered.mcap)"}),
    Option(("--tlog",), frozenset({"export"}), None,
           {"metavar": "OUT.tlog", "dest": "tlog_out", "help": "the tlog to write (required)"}),
    Option(("--mcap",), frozenset({"import"}), None,
           {"metavar": "OUT.mcap", "dest": "mcap_out", "help": "the recording to write (required)"}),
    Option(("--out",), frozenset({"report"}), None,
           {"metavar": "DIR", "help": "folder of the report (required unless --json)"}),
    Option(("--onboard",), frozenset({"report"}), None,
           {"action": "extend", "nargs": "+", "metavar": "SITL.mcap",
            "help": "onboard logs of the SITL (one or more files, repeatable); each flight is paired with "
                    "its own by the vehicle's identity and clock"}),
)

#: options a sub-command cannot do without (checked after merging both places)
REQUIRED: dict[str, tuple[str, ...]] = {"fly": ("scenario",), "compare": ("scenario",), "export": ("tlog_out",),
                                        "import": ("mcap_out",),
                                        "link-budget": ("profile",)}

_TOP = "top__"  # the dest prefix of options given before the sub-command


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit 2), no usage dump, no traceback."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")
        raise SystemExit(EXIT_USAGE)


def _add_options(p: argparse.ArgumentParser, prefix: str, commands: str) -> None:
    for opt in OPTIONS:
        kw = dict(opt.kwargs)
        kw["dest"] = prefix + opt.dest
        kw["default"] = argparse.SUPPRESS
        if prefix == _TOP and kw.get("nargs") == "+":
            # before the sub-command a list option takes one value per flag, or it would
            # swallow the sub-command's name; after it, one or more
            kw.pop("nargs")
            kw["action"] = "append"
        if kw.get("action") not in ("store_true", "store_false", "count") and "metavar" not in kw:
            kw["metavar"] = opt.dest.upper()
        where = ", ".join(sorted("gcs" if c == TUI else c for c in opt.commands))
        if commands == "*":
            kw["help"] = f"{kw.get('help', '')} [{where}]"
        elif commands not in opt.commands:
            kw["help"] = argparse.SUPPRESS
        p.add_argument(*opt.flags, **kw)


def build_parser() -> argparse.ArgumentParser:
    """The parser: every option on the top level and on every sub-command (see `parse_args`)."""
    parser = _Parser(prog="gcs", description="rdcdrc ground station",
                     epilog="Options may come before or after the sub-command; one that does not apply is refused.")
    parser.add_argument("--version", action="version", version=f"gcs {__version__}")
    _add_options(parser, _TOP, "*")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    helps = {"fly": "fly a scenario headless and print its error table",
             "compare": "fly a scenario with PID, CDRC and RDCDRC and print the paper's table",
             "recover": "rebuild LOG.recovered.mcap from a recording whose writer was killed",
             "export": "write a recording's frames as a MAVProxy tlog",
             "import": "write a recording from a MAVProxy tlog",
             "report": "tables (Markdown) and figures (PNG) from recordings",
             "replay": "open a recording in the TUI's replay screen",
             "link-budget": "what the 200 Hz setpoints and 66 ms telemetry need against what a link profile carries"}
    for name in COMMANDS:
        p = sub.add_parser(name, help=helps[name], description=helps[name])
        if name in ("recover", "export", "replay"):
            p.add_argument("log", metavar="LOG.mcap")
        elif name == "import":
            p.add_argument("tlog", metavar="IN.tlog")
        elif name == "report":
            p.add_argument("logs", nargs="+", metavar="LOG.mcap")
        _add_options(p, "", name)
    return parser


POSITIONALS = ("log", "tlog", "logs")


def _refuse_unknown_option(argv: Sequence[str]) -> None:
    """UsageError for a `--word` that is no option of gcs, with the closest one (`--scenaro`: did you
    mean --scenario?), before argparse would say something else (a required option missing)."""
    from protocol.suggest import did_you_mean

    takes_value = {f: o.action not in ("store_true", "store_false", "count") for o in OPTIONS for f in o.flags}
    known = {*takes_value, "--help", "--version"}
    words = list(argv)
    i = 0
    while i < len(words):
        word = words[i]
        i += 1
        if word == "--":
            return
        if not word.startswith("--"):
            continue
        flag, eq, _ = word.partition("=")
        if flag not in known:
            hint = did_you_mean(flag, known, n=1)
            raise UsageError(f"unknown option {flag}" + (f": {hint}" if hint else " (see `gcs --help`)"))
        if takes_value.get(flag) and not eq:
            i += 1  # its value, whatever it looks like


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and merge: each option's value whether given before or after the sub-command
    (repeatable ones from both places, in order), its default when absent. UsageError for an
    option that does not apply to the sub-command or a required one missing, or an unknown one
    (with the closest option's name)."""
    _refuse_unknown_option(sys.argv[1:] if argv is None else argv)
    ns = build_parser().parse_args(argv)
    command = ns.command or TUI
    shown = "gcs" if command == TUI else f"gcs {command}"
    out = argparse.Namespace(command=ns.command)
    for key in POSITIONALS:
        if hasattr(ns, key):
            setattr(out, key, getattr(ns, key))
    for opt in OPTIONS:
        missing: Any = object()
        top: Any = getattr(ns, _TOP + opt.dest, missing)
        sub: Any = getattr(ns, opt.dest, missing)
        given = top is not missing or sub is not missing
        if given and command not in opt.commands:
            where = ", ".join(sorted("gcs" if c == TUI else f"gcs {c}" for c in opt.commands))
            raise UsageError(f"{'/'.join(opt.flags)} does not apply to `{shown}` (it is an option of {where})")
        if not given:
            value = list(opt.default) if isinstance(opt.default, list) else opt.default
            if opt.action in ("append", "extend"):
                value = []
        elif opt.action in ("append", "extend"):
            value = (top if top is not missing else []) + (sub if sub is not missing else [])
        elif opt.action == "count":
            value = (top if top is not missing else 0) + (sub if sub is not missing else 0)
        else:
            value = sub if sub is not missing else top
        setattr(out, opt.dest, value)
    for name in REQUIRED.get(command, ()):
        if getattr(out, name) is None:
            flag = next(o.flags[-1] for o in OPTIONS if o.dest == name)
            raise UsageError(f"`{shown}` needs {flag}")
    if command == "report" and out.out is None and not out.json:
        raise UsageError("`gcs report` needs --out DIR (or --json)")
    # the TUI's engine reads args.record: record from the start
    out.record = not out.no_record
    return out


# --- inputs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlightInputs:
    """What fly and compare check before anything starts."""

    scenario: Any
    scenario_toml: str
    signing_key: bytes | None
    overrides: dict[str, float]
    #: --foxglove's address (gcs.foxglove.server.FoxgloveAddress), its port found free; None without it
    foxglove: Any = None


def _load_inputs(args: argparse.Namespace) -> FlightInputs:
    """Scenario, signing key, connection and parameters checked before anything starts (UsageError).
    Light on imports: the embedded SITL is spawned right after, while the GCS loads its engine."""
    from protocol.scenario import ScenarioError, load_scenario
    from runtime.signing_key import SigningKeyFileError, load_signing_key

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    key = None
    if args.signing_key:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyFileError as exc:
            raise UsageError(f"--signing-key: {exc}") from None
    if args.connect is not None:
        from gcs.link import LinkConfigError, validate_connection_string

        try:
            validate_connection_string(args.connect)
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
    if not 1 <= args.target_system <= 255:
        raise UsageError(f"--target-system {args.target_system}: a MAVLink system id is 1-255")
    overrides = _preset_and_link(args)
    overrides.update(_parse_params(args.param))
    return FlightInputs(scenario, scenario_text(args.scenario), key, overrides, _foxglove_address(args))


def _preset_and_link(args: argparse.Namespace) -> dict[str, float]:
    """The preset file's values, then the link profile's LINK_* values (UsageError if either is bad)."""
    from protocol.params import ParamError
    from protocol.presets import PresetFileError, option_values

    try:
        return option_values(args.preset_file, args.link)
    except ParamError as exc:
        raise UsageError(f"{'--preset-file' if isinstance(exc, PresetFileError) else '--link'}: {exc}") from None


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
            from protocol.params import param_specs
            from protocol.suggest import did_you_mean

            hint = did_you_mean(name, (p.name for p in param_specs())) if f"parameter {name!r}" in str(exc) else ""
            raise UsageError(f"--param {item!r}: {exc}" + (f"; {hint}" if hint else "")) from None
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
    """The TOML text of a scenario argument (a shipped name or a file), for the recording."""
    path = Path(arg)
    if path.suffix == ".toml" or path.exists():
        return path.read_text()
    return (resources.files("protocol") / "scenarios" / f"{arg}.toml").read_text()


def timestamped_log_path(folder: str | Path, prefix: str, now_utc: dt.datetime | None = None) -> Path:
    """`<folder>/<prefix>-<YYYYmmddTHHMMSSZ>.mcap` (logio.writer.default_log_path, the name the
    SITL's onboard logs have too), now unless `now_utc` is given."""
    from logio.writer import default_log_path

    return default_log_path(folder, prefix, now_utc or dt.datetime.now(dt.UTC))


# --- the vehicle -----------------------------------------------------------------------------


def _sitl_log_dir(args: argparse.Namespace) -> Path | None:
    if args.no_sitl_log:
        return None
    return Path(args.sitl_log_dir or args.log_dir)


@contextlib.contextmanager
def _embedded_sitl(args: argparse.Namespace) -> Iterator[Any]:
    """The local SITL child (None with --connect), spawned at once (once the inputs are
    checked), so that its Python starts up while the GCS loads its engine; stopped at the end."""
    if args.connect is not None:
        yield None
        return
    from gcs.embedded import EmbeddedSitl, EmbeddedSitlError

    sitl_logs = _sitl_log_dir(args)
    if sitl_logs is not None:
        sitl_logs.mkdir(parents=True, exist_ok=True)
    sitl = EmbeddedSitl(lockstep=args.lockstep, signing_key_path=args.signing_key, log_dir=sitl_logs)
    try:
        sitl.spawn()
    except EmbeddedSitlError as exc:
        raise FlightFailed(str(exc)) from None
    try:
        yield sitl
    finally:
        sitl.stop()


@contextlib.contextmanager
def _vehicle_session(args: argparse.Namespace, inputs: FlightInputs, first_recording: tuple[Path, dict] | None,
                     err: Any, sitl: Any = None) -> Iterator[Any]:
    """A started session with a vehicle found, on `sitl` (an `_embedded_sitl` child; None: --connect).
    first_recording (path, metadata): recorded from the link's first frame on."""
    from gcs.embedded import EmbeddedSitlError
    from gcs.engine.session import GcsSession, SessionConfig
    from gcs.link import LinkConfigError
    from runtime.realtime_policy import RealtimePolicy

    with contextlib.ExitStack() as stack:
        connection = args.connect
        if sitl is not None:
            # after the session closed, the child is told to stop and closes its onboard log while the
            # recording is read back; `_embedded_sitl` waits for it at the very end
            stack.callback(sitl.terminate)
            try:
                sitl.wait_ready()
            except EmbeddedSitlError as exc:
                raise FlightFailed(str(exc)) from None
            connection = sitl.connection_string
            stack.callback(_say_onboard_logs, sitl, err)
        session = GcsSession(SessionConfig(connection=connection, lockstep=args.lockstep,
                                           signing_key=inputs.signing_key, target_system=args.target_system,
                                           realtime=RealtimePolicy.ground_station()))
        if inputs.foxglove is not None:  # attached before the link starts: every frame is served
            _serve_foxglove(stack, session, inputs.foxglove, args, err)
        try:
            session.start()
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
        stack.callback(session.close)
        if first_recording is not None:
            session.start_recording(*first_recording)
        if sitl is None:  # --connect: say at once what it waits for (a port with nothing there is silent)
            _say(err, f"waiting for a vehicle on {connection} (up to {args.vehicle_timeout:g} s; "
                      "--vehicle-timeout S) ...")
        if not session.wait_vehicle(args.vehicle_timeout):
            raise FlightFailed(f"{session.link.state_text()[1]}: giving up after {args.vehicle_timeout:g} s "
                               f"(--vehicle-timeout S waits longer)")
        identity = session.link.identity
        refusal = identity.refusal() if identity is not None else None
        if refusal is not None:
            raise FlightFailed(f"{refusal}; `gcs {args.command}` flies only the rdcdrc SITL")
        stack.callback(_say_link_counts, session, err, getattr(args, "link", None) or "")
        yield session


def _foxglove_address(args: argparse.Namespace) -> Any:
    """--foxglove [HOST:]PORT parsed, its port checked free now (UsageError: exit 2 before anything flies)."""
    if args.foxglove is None:
        return None
    from gcs.foxglove.server import FoxgloveAddressError, check_port, parse_address

    try:
        address = parse_address(args.foxglove)
        check_port(address)
    except FoxgloveAddressError as exc:
        raise UsageError(str(exc)) from None
    return address


def _serve_foxglove(stack: contextlib.ExitStack, session: Any, address: Any, args: argparse.Namespace,
                    err: Any) -> None:
    """The Foxglove bridge on the session (docs/foxglove.md), closed before the session."""
    from gcs.foxglove.live import serve_session
    from gcs.foxglove.server import FoxgloveAddressError
    from gcs.foxglove.services import SessionCommands

    own = (f"`gcs {args.command}` flies its own scenarios (scenario_start is for the TUI: "
           "`gcs --foxglove PORT`)")
    try:
        bridge = serve_session(address, session, SessionCommands(session, own_flights=own))
    except FoxgloveAddressError as exc:
        raise UsageError(str(exc)) from None
    stack.callback(bridge.close)
    _say(err, f"foxglove: {bridge.url}")


def _say_onboard_logs(sitl: Any, err: Any) -> None:
    stopped = sitl.onboard_log_errors()
    for p in sitl.onboard_logs():
        if stopped:  # not whole: the SITL said so (its STATUSTEXT is in the recording too)
            _say(err, f"onboard log: {p} (incomplete: {stopped[0]}; logging stopped there, the file may end "
                      f"without a footer: `gcs recover {p}`)")
        else:
            _say(err, f"onboard log: {p}")


def _say(err: Any, text: str) -> None:
    """Text for people on stderr: each line made safe (a vehicle's words may hold escape sequences), no markup."""
    from protocol.text_safety import safe_text

    err.print("\n".join(safe_text(line, max_chars=2000) for line in text.split("\n")), markup=False,
              highlight=False)


def _make_sure_disarmed(session: Any) -> str:
    """A flight given up: the disarm sent with retries until a HEARTBEAT says so (gcs.commands.ensure_disarmed),
    in words: that the vehicle is disarmed, or plainly that it may still be armed."""
    from gcs.commands import ensure_disarmed

    session.stop_streaming()
    return ensure_disarmed(session.link).text


def _say_link_counts(session: Any, err: Any, profile: str = "") -> None:
    """After the flights: the link as it was (what the GCS sent and yielded, what the vehicle accepted,
    the control plane's retries; docs/link-gcs.md), what it carried that was not the vehicle's good
    frames, and who else was heard."""
    from gcs.engine.stats import ControlPlaneFigures, flight_link_lines

    h = session.link.health()
    link = session.link
    n_cmd, att_cmd, lost_cmd = link.commands.exchanges()
    sets = list(link.params.set_history)
    srtt = link.rtt.srtt_s
    control = ControlPlaneFigures(n_cmd + len(sets), att_cmd + sum(a for a, _ in sets),
                                  lost_cmd + sum(1 for _, ok in sets if not ok),
                                  None if srtt is None else srtt * 1e3)
    for line in flight_link_lines(h.view, session.streamer.stats(), control, profile=profile):
        _say(err, line)
    counts = h.counters.describe()
    if counts:
        _say(err, f"gcs: warning: the link carried {counts} (counted and ignored; the vehicle's own frames were kept)")
    if h.other_systems:
        others = ", ".join(f"sysid {s} ({name})" for s, name in h.other_systems)
        _say(err, f"gcs: warning: other systems on the link: {others}; followed sysid {h.target_system} only "
                  "(--target-system N follows another)")


def _set_param(session: Any, name: str, value: float, timeout_s: float = 10.0) -> None:
    res = session.set_param(name, value).result(timeout_s)
    if not res.accepted:
        raise FlightFailed(f"parameter {res.describe()}")


def _fetch_params(session: Any, timeout_s: float = 15.0) -> dict[str, float]:
    """The vehicle's parameter table; FlightFailed naming what the vehicle did not answer."""
    from concurrent.futures import TimeoutError as FutureTimeout

    from gcs.params_cache import ParamFetchError

    try:
        return session.fetch_params(timeout_s)
    except ParamFetchError as exc:
        raise FlightFailed(f"parameters: {exc}") from None
    except FutureTimeout:
        raise FlightFailed(f"parameters: the vehicle did not answer PARAM_REQUEST_LIST within {timeout_s:g} s"
                           ) from None


def _prepare_vehicle(session: Any, controller: str, baselines: str, overrides: dict[str, float],
                     err: Any = None) -> dict[str, float]:
    """Controller, preset and overrides set by PARAM_SET while disarmed; returns the table after
    (the table before, with a warning, if the vehicle does not send it again: the flight does not need it)."""
    from protocol.params import controller_index, preset_index

    _fetch_params(session)
    _set_param(session, "CTRL_PRESET", preset_index(baselines))
    _set_param(session, "CTRL_TYPE", controller_index(controller))
    for name, value in overrides.items():
        _set_param(session, name, value)
    try:
        return _fetch_params(session)
    except FlightFailed as exc:
        if err is not None:
            _say(err, f"gcs: warning: {exc}; the parameters recorded are the ones known before the sets")
        return session.params()


def _flight_metadata(args: argparse.Namespace, inputs: FlightInputs, controller: str) -> dict:
    return {"scenario": inputs.scenario.name, "scenario_arg": args.scenario, "scenario_toml": inputs.scenario_toml,
            "controller": controller, "baselines": args.baselines, "preset": args.baselines,
            "command": " ".join(sys.argv[1:]) or "gcs"}


def _seed(params: dict[str, float]) -> int | None:
    v = params.get("SIM_SEED")
    return None if v is None else int(v)


def _fly_one(session: Any, args: argparse.Namespace, inputs: FlightInputs, controller: str, path: Path,
             err: Any, sitl: Any = None) -> bool:
    """One flight into one recording (closed at the end; started here unless it already runs at
    `path`); returns whether the recording is whole. A failing recording is reported and the
    flight goes on. A flight that armed and failed raises FlightCutShort once its recording is
    closed; the vehicle is watched while it flies (`session.check_vehicle`: its process `sitl`
    gone, or no frame for --vehicle-timeout, ends the flight there)."""
    from gcs.engine.player import FlightInfo, FlightState

    rec = session.recorder
    if rec is None or session.recording_path != path:
        rec = session.start_recording(path, _flight_metadata(args, inputs, controller))
    if rec.error:
        _say(err, f"gcs: {rec.error}; flying without a recording")
    try:
        params = _prepare_vehicle(session, controller, args.baselines, inputs.overrides, err)
        session.update_metadata({"params": params, "thrust_norm": session.thrust_norm()})
        info = FlightInfo(controller=controller, preset=args.baselines, seed=_seed(params),
                          scenario_toml=inputs.scenario_toml)
        player = session.fly(inputs.scenario, info)
        _show_progress(session, player, f"{inputs.scenario.name} {controller.upper()}", err, args.no_progress,
                       watch=lambda: session.check_vehicle(args.vehicle_timeout,
                                                           sitl.exit_reason() if sitl is not None else None))
        progress = session.wait_flight(10.0)
        if progress is None or progress.state is not FlightState.DONE:
            gone = sitl.exit_reason() if sitl is not None else None
            hint = None if gone is not None else session.link.no_answer_hint()  # no process: nothing armed
            failed = FlightCutShort if player.arm_time_boot_ms is not None else FlightFailed
            raise failed(f"flight {inputs.scenario.name}/{controller} failed: "
                         f"{progress.error if progress else 'no flight'}" + (f"; {hint}" if hint else "")
                         + (f"; {_make_sure_disarmed(session)}" if gone is None else ""))
    finally:
        stats = session.stop_recording()
    error = (stats or {}).get("error")
    if error and not rec.error:
        _say(err, f"gcs: {error}")
    return not error


def _shown(ev: Any) -> bool:
    """Events worth a line on stderr during a headless flight."""
    from gcs.events import (
        CommandFailed,
        FailsafeChanged,
        LinkFault,
        LinkLost,
        LinkRegained,
        ParamRefused,
        RecorderError,
        StatusText,
        VehicleFound,
        VehicleLost,
    )

    if isinstance(ev, StatusText):
        return ev.severity <= 4
    return isinstance(ev, (LinkLost, LinkRegained, LinkFault, CommandFailed, ParamRefused, RecorderError,
                           VehicleFound, FailsafeChanged, VehicleLost))


def _show_progress(session: Any, player: Any, label: str, err: Any, quiet: bool,
                   watch: Any = None) -> None:
    """The flight's progress bar until it ends; `watch()` is called every 0.1 s (the vehicle's watchdog)."""
    from rich.progress import BarColumn, Progress, TextColumn

    from runtime.stop_flag import StopFlag

    def status() -> str:
        h = session.health().link
        rtt = f"{h.rtt_p50_ms:.2f} ms" if h.rtt_p50_ms is not None else "-"
        return (f"sp {h.setpoint_rate_hz:5.0f}/s  tel {h.telemetry_rate_hz:5.1f}/s  rtt {rtt}  "
                f"loss {h.rx_loss_pct:.2f}%")

    def on_event(ev: Any) -> None:
        if _shown(ev):
            _say(err, f"[{ev.kind}] {ev.text}")

    # Ctrl-C sets a flag that the loop below reads: KeyboardInterrupt is raised here, between
    # two waits, never inside a lock of the link, the recorder or the progress bar (where the
    # shutdown that follows could wait on it for ever)
    interrupted = StopFlag()
    previous = signal.signal(signal.SIGINT, lambda _sig, _frame: interrupted.set())
    unsubscribe = session.subscribe(on_event)
    try:
        total = player.scenario.duration_s
        with Progress(TextColumn("{task.description}"), BarColumn(),
                      TextColumn("{task.completed:6.1f}/{task.total:g} s"), TextColumn("{task.fields[status]}"),
                      console=err, disable=quiet, transient=False) as bar:
            task = bar.add_task(label, total=total, status="")
            # the link's figures take a few ms of the GIL the streamer and the link share: twice a
            # second is enough for people, and none without a bar
            next_status = 0.0
            while not player.wait(0.1):
                if interrupted.is_set():
                    raise KeyboardInterrupt
                if watch is not None:
                    watch()
                if quiet:
                    continue
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + STATUS_PERIOD_S
                    bar.update(task, completed=player.progress().scenario_time_s, status=status())
                else:
                    bar.update(task, completed=player.progress().scenario_time_s)
            if not quiet:
                bar.update(task, completed=player.progress().scenario_time_s, status=status())
        if interrupted.is_set():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        unsubscribe()  # stopping on purpose: nothing of the shutdown is news
        player.abort("interrupted")
        player.wait(5.0)
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
        unsubscribe()


# --- results ---------------------------------------------------------------------------------


def runs_from_recording(path: Path) -> list:
    """The runs (protocol.results.RunResult, source "telemetry") of every flight in a recording,
    computed by gcs.flights, as `gcs report` computes them."""
    from gcs.flights import SOURCE_TELEMETRY, flight_result
    from gcs.report.recording import flights_from_recording

    return [flight_result(f, SOURCE_TELEMETRY) for f in flights_from_recording(path)]


def _error_stats(run: Any) -> Any:
    from protocol.metrics import ErrorStats
    from protocol.results import MAX_ABS_ERROR_DEG, RMS_ERROR_DEG

    def axes(name: str) -> tuple[float, float, float]:
        v = run.metrics.get(name)
        vals = v.as_tuple() if v is not None else (None, None, None)
        return tuple(float("nan") if x is None else float(x) for x in vals)  # type: ignore[return-value]

    return ErrorStats(axes(MAX_ABS_ERROR_DEG), axes(RMS_ERROR_DEG), run.metrics.samples)


def _onboard_max_deg(sitl: Any, run: Any) -> tuple[float, float, float] | None:
    """The onboard log's max |error| per axis of the last flight, when the run's table rests on sparse
    telemetry and the embedded SITL's log is at hand (the child is stopped first: its log is closed)."""
    from protocol.metrics import sparse_telemetry_note

    if sitl is None or not sparse_telemetry_note(run.metrics.samples, run.armed_s):
        return None
    from gcs.flights import SOURCE_ONBOARD, flight_result
    from gcs.report.onboard import flights_from_onboard
    from protocol.results import MAX_ABS_ERROR_DEG

    sitl.stop()
    logs = sitl.onboard_logs()
    try:
        flights = flights_from_onboard(logs[-1]) if logs else []
    except Exception:  # noqa: BLE001 - an onboard log that cannot be read: the note goes without its figure
        return None
    if not flights:
        return None
    v = flight_result(flights[-1], SOURCE_ONBOARD).metrics.get(MAX_ABS_ERROR_DEG)
    vals = [x for x in (v.as_tuple() if v is not None else ()) if x is not None]
    if len(vals) != 3:
        return None
    return (float(vals[0]), float(vals[1]), float(vals[2]))


def _sparse_note(run: Any) -> str:
    """The sparse-telemetry note of a run (protocol.metrics.sparse_telemetry_note; '' when dense)."""
    from protocol.metrics import sparse_telemetry_note

    return sparse_telemetry_note(run.metrics.samples, run.armed_s)


def format_run_table(run: Any, title: str = "", onboard_max_deg: tuple[float, float, float] | None = None) -> str:
    """Max |error| and RMS per axis of one run, degrees; a note beside it when it rests on sparse
    telemetry (protocol.metrics.sparse_telemetry_note), with the onboard log's figure when given."""
    from protocol.metrics import sparse_telemetry_note
    from protocol.results import AXIS_NAMES

    st = _error_stats(run)
    lines = [title] if title else []
    lines.append(f"{'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}")
    for ax, name in enumerate(AXIS_NAMES):
        lines.append(f"{name:<8}{_f(st.max_deg[ax]):>15}{_f(st.rms_deg[ax]):>12}")
    lines.append(f"({st.samples} ATTITUDE samples over {run.armed_s:g} s since arming"
                 f"{'' if run.complete else '; the flight did not complete'})")
    note = sparse_telemetry_note(st.samples, run.armed_s, onboard_max_deg=onboard_max_deg)
    if note:
        lines.append(f"note: {note}")
    if run.faults:
        lines.append(_faults_text(run))
    return "\n".join(lines)


def _faults_text(run: Any) -> str:
    """A run's faults (protocol.results.Fault), one a line, and the notes its telemetry gaps put beside the figures."""
    lines = ["faults (the figures above do not show them):"]
    lines += [f"  {f.describe()}" for f in run.faults]
    lines += [f"  note: {n}" for n in run.notes if n.startswith("telemetry gap")]
    return "\n".join(lines)


def _f(x: float) -> str:
    return "n/a" if x != x else f"{x:.3f}"


def _write_results(args: argparse.Namespace, runs: list, human: str, err: Any) -> None:
    """--json: the document on stdout and the human text on stderr; else the text on stdout."""
    if args.json:
        from protocol.results import results_document

        _say(err, human)
        sys.stdout.write(results_document(runs) + "\n")
    else:
        sys.stdout.write(human + "\n")


@contextlib.contextmanager
def _recording_folder(args: argparse.Namespace) -> Iterator[Path]:
    """The folder recordings go to: --log-dir, or with --no-record a temporary one removed after."""
    if args.no_record:
        with tempfile.TemporaryDirectory(prefix="gcs-norecord-") as tmp:
            yield Path(tmp)
    else:
        folder = Path(args.log_dir)
        folder.mkdir(parents=True, exist_ok=True)
        yield folder


# --- commands ----------------------------------------------------------------------------------


def _err_console() -> Any:
    from rich.console import Console

    return Console(stderr=True, soft_wrap=True)


def cmd_fly(args: argparse.Namespace) -> int:
    controller = _controller(args.controller)
    inputs = _load_inputs(args)  # nothing starts (no SITL, no file) before the inputs are checked
    with _embedded_sitl(args) as sitl:
        return _fly(args, sitl, controller, inputs)


def _fly(args: argparse.Namespace, sitl: Any, controller: str, inputs: FlightInputs) -> int:
    from protocol.metrics import format_metrics_table

    err = _err_console()
    with _recording_folder(args) as folder:
        path = Path(args.record_path) if args.record_path and not args.no_record else timestamped_log_path(folder,
                                                                                                             "gcs")
        cut: FlightCutShort | None = None
        with _vehicle_session(args, inputs, (path, _flight_metadata(args, inputs, controller)), err,
                              sitl) as session:
            try:
                recorded = _fly_one(session, args, inputs, controller, path, err, sitl)
            except FlightCutShort as exc:  # the table of what was flown, then the one line
                cut, recorded = exc, True
        if not recorded:
            raise FlightFailed(f"the flight completed but its recording {path} failed: no error table")
        runs = runs_from_recording(path)
    if not runs:
        raise FlightFailed(f"{path}: no flight in the recording")
    run = runs[-1]
    mode = "lockstep" if args.lockstep else "real time"
    human = format_run_table(run, f"{inputs.scenario.name} / {controller.upper()} ({mode}, baselines "
                                  f"{args.baselines}): tracking error from the recording",
                             onboard_max_deg=_onboard_max_deg(sitl, run))
    human += "\n\n" + format_metrics_table({controller: run.metrics}, "Every metric the telemetry gives:")
    human += "\nrecording: " + ("none (--no-record)" if args.no_record else str(path))
    _write_results(args, [run], human, err)
    if cut is not None:
        raise FlightFailed(str(cut))
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    controllers = [_controller(c) for c in args.controllers.split(",") if c.strip()]
    if not controllers:
        raise UsageError("--controllers: none given")
    inputs = _load_inputs(args)  # nothing starts (no SITL, no file) before the inputs are checked
    with _embedded_sitl(args) as sitl:
        return _compare(args, sitl, controllers, inputs)


def _compare(args: argparse.Namespace, sitl: Any, controllers: list[str], inputs: FlightInputs) -> int:
    from protocol.metrics import format_metrics_table, format_table

    err = _err_console()
    runs: dict[str, Any] = {}
    paths: dict[str, Path] = {}
    with _recording_folder(args) as folder:
        first = timestamped_log_path(folder, "gcs")
        with _vehicle_session(args, inputs, (first, _flight_metadata(args, inputs, controllers[0])), err,
                              sitl) as session:
            cut: FlightCutShort | None = None
            for i, ctrl in enumerate(controllers):
                path = first if i == 0 else timestamped_log_path(folder, "gcs")
                try:
                    recorded = _fly_one(session, args, inputs, ctrl, path, err, sitl)
                except FlightCutShort as exc:  # the tables of what was flown, then the one line
                    cut, recorded = exc, True
                if not recorded:
                    raise FlightFailed(f"the {ctrl} flight's recording {path} failed: no table")
                paths[ctrl] = path
                if cut is not None:
                    break
        for ctrl, path in paths.items():
            found = runs_from_recording(path)
            if not found:
                raise FlightFailed(f"{path}: no flight in the recording")
            runs[ctrl] = found[-1]
    scenario = inputs.scenario
    title = (f"{scenario.paper_table or scenario.name}: max |tracking error| ({scenario.title}, baselines "
             f"{args.baselines}, {'lockstep' if args.lockstep else 'real time'}, from the recordings)")
    human = format_table({c: _error_stats(r) for c, r in runs.items()}, scenario.paper_max_error_deg or None, title)
    human += "\n\n" + format_metrics_table({c: r.metrics for c, r in runs.items()},
                                          "Every metric the telemetry gives:")
    human += "".join(f"\n{ctrl.upper()}: " + _faults_text(r) for ctrl, r in runs.items() if r.faults)
    human += "".join(f"\n{ctrl.upper()}: note: {note}" for ctrl, r in runs.items()
                     if (note := _sparse_note(r)))
    for ctrl, path in paths.items():
        human += f"\nrecording {ctrl}: " + ("none (--no-record)" if args.no_record else str(path))
    _write_results(args, list(runs.values()), human, err)
    if cut is not None:
        raise FlightFailed(str(cut))
    return EXIT_OK


def cmd_recover(args: argparse.Namespace) -> int:
    from gcs.recover import recover

    res = recover(args.log, args.output)
    sys.stdout.write(res.describe() + "\n")  # an intact file: nothing written, and it says so
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from gcs.tlog import export_tlog

    n = export_tlog(args.log, args.tlog_out)
    sys.stdout.write(f"{args.tlog_out}: {n} frames\n")
    return EXIT_OK


def cmd_import(args: argparse.Namespace) -> int:
    from gcs.tlog import import_tlog

    res = import_tlog(args.tlog, args.mcap_out)
    sys.stdout.write(f"{args.mcap_out}: {res.frames} frames ({res.decoded} decoded, {res.undecoded} kept raw only)"
                     f"{'; the last frame was cut' if res.truncated else ''}\n")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    paths = [Path(p) for p in args.logs]
    onboard = [Path(p) for p in args.onboard] if args.onboard else None
    err = _err_console()
    human = ""
    res = None
    if args.out is not None:
        from gcs.report import build_report

        res = build_report(paths, Path(args.out), onboard=onboard)
        text = getattr(res, "text", None)
        human = (text if text else str(res)).rstrip("\n")
    if args.json:
        from gcs.report.runs import report_runs, run_results

        # with --out the report has read every file already: its runs, not a second reading
        results = run_results(res.runs) if res is not None else report_runs(paths, onboard or ())
        _write_results(args, results, human, err)
    else:
        sys.stdout.write(human + "\n")
    return EXIT_OK


def cmd_tui(args: argparse.Namespace) -> int:
    from gcs import tui

    address = _foxglove_address(args)
    if address is not None and address.port:  # port 0: the engine's log pane says which port it took
        sys.stderr.write(f"foxglove: {address.url}\n")
    front_ends: tuple[tuple[str, Any], ...] = ()
    if address is not None:
        from gcs.foxglove.live import EngineFrontEnd

        front_ends = (("foxglove", EngineFrontEnd(args.foxglove)),)
    return int(tui.run(args, front_ends) or 0)


def cmd_replay(args: argparse.Namespace) -> int:
    """The replay screen; a file that cannot be replayed (missing, not MCAP, cut short, not a
    GCS recording) is a LogError before the screen opens: one line, exit 1.

    With --foxglove [HOST:]PORT: no screen; the recording is served to Foxglove with playback
    control until Ctrl-C (exit 0); an address it cannot serve on (the port taken): one line,
    exit 2 (docs/foxglove-replay.md)."""
    if getattr(args, "foxglove", None):
        from gcs.foxglove.replay import serve_replay
        from gcs.foxglove.server import FoxgloveAddressError

        try:
            return serve_replay(Path(args.log), args.foxglove, _say_line)
        except FoxgloveAddressError as exc:
            sys.stderr.write(f"gcs: error: {exc}\n")
            return EXIT_USAGE
    from gcs.tui import run_replay

    return int(run_replay(Path(args.log), args) or 0)


def _say_line(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def cmd_link_budget(args: argparse.Namespace) -> int:
    from gcs.link_budget import run

    return run(args)


_COMMANDS = {"replay": cmd_replay, "fly": cmd_fly, "compare": cmd_compare, "recover": cmd_recover,
             "export": cmd_export, "import": cmd_import, "report": cmd_report, "link-budget": cmd_link_budget,
             None: cmd_tui}


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = parse_args(argv)
    except UsageError as exc:
        sys.stderr.write(f"gcs: error: {exc}\n")
        return EXIT_USAGE
    except SystemExit as exc:  # argparse: --help, --version, or its one-line error
        return int(exc.code or 0) if isinstance(exc.code, int) else EXIT_USAGE
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from logio.errors import LogError

    try:
        return _COMMANDS[args.command](args)
    except ModuleNotFoundError as exc:  # an optional part of the install (runtime.extras) missing: one line
        from runtime.extras import missing_extra_line

        line = missing_extra_line(f"gcs {args.command or ''}".rstrip(), exc)
        if line is None:
            raise
        sys.stderr.write(f"{line}\n")
        return EXIT_USAGE
    except UsageError as exc:
        sys.stderr.write(f"gcs: error: {exc}\n")
        return EXIT_USAGE
    except (FlightFailed, LogError, OSError) as exc:
        from protocol.text_safety import safe_text

        sys.stderr.write(f"gcs: {safe_text(str(exc), max_chars=2000)}\n")
        return EXIT_FAILED
    except KeyboardInterrupt:
        sys.stderr.write("gcs: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

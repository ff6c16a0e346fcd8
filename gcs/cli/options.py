"""The one table of `gcs` options (`OPTIONS`, with the sub-commands each applies to) and its parser.

Options anywhere: every option means the same before or after the sub-command; one that does not apply
to the sub-command is refused (UsageError, exit 2), never ignored (docs/architecture.md, CLI).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NoReturn

from gcs import __version__
from gcs.cli.errors import EXIT_USAGE, UsageError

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
    Option(("--no-figures",), frozenset({"report"}), False,
           {"action": "store_true", "dest": "no_figures",
            "help": "with --out: the tables only, no PNG figures (drawing them is most of a report's time)"}),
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
    from protocol.suggest import unknown_option

    takes_value = {f: o.action not in ("store_true", "store_false", "count") for o in OPTIONS for f in o.flags}
    known = {*takes_value, "--help", "--version"}
    found = unknown_option(argv, {**takes_value, "--help": False, "--version": False}, (known,))
    if found is not None:
        flag, hint = found
        raise UsageError(f"unknown option {flag}" + (f": {hint}" if hint else " (see `gcs --help`)"))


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

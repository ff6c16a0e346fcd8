"""`sitl`: the flight controller's command line.

    sitl [--listen HOST:PORT] [--lockstep] ...        the real-time SITL behind MAVLink (see sitl.runners.server)
    sitl sim --scenario paper-2 --controller rdcdrc   the offline runner
    sitl sim --scenario paper-2 --compare             every registered controller side by side (Table 1 layout)
    sitl sim --scenario paper-2 --compare --controllers pid,rdcdrc   those two
    sitl sim --scenario paper-2 --json                one JSON document on stdout (protocol.results)

Options anywhere: every option means the same before or after the sub-command
(`sitl --seed 7 sim ...` = `sitl sim --seed 7 ...`). One that does not apply to the
command is refused with exit status 2 and one line saying so, never ignored. Faults in
the input (a scenario, a parameter) exit 2 with one line; a flight that fails exits 1.

The sub-command is the first word that is not an option or an option's value; the rest of
the line is parsed by that command's own parser, which holds the options of every sitl
command (sitl.options) and its own.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from protocol.params import ParamError
from protocol.scenario import ScenarioError, load_scenario
from runtime.blas import one_blas_thread
from sitl.options import (
    add_common_arguments,
    add_server_arguments,
    add_tick_argument,
    compiled_from_args,
    params_from_args,
)

if TYPE_CHECKING:
    from sitl.runners.offline import OfflineRun
    from sitl.runners.sim_jobs import SimJob

EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

log = logging.getLogger("sitl")


class UsageError(Exception):
    """A command line that cannot run; the message is the one line to print."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage fault as one line (and exit status 2), pointing to --help."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


@dataclass(frozen=True, slots=True)
class Command:
    """One sitl command: its name ('' = no sub-command), help, own options and runner."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], list[argparse.Action]]
    run: Callable[[argparse.Namespace], int]


def _controller_names() -> tuple[str, ...]:
    """The registered controllers' names (the registry loads here: a broken plug-in is a ParamError)."""
    from protocol.controllers import controllers

    return tuple(c.name for c in controllers())


def _add_sim_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("offline runner (sitl sim)")
    return [
        g.add_argument("--scenario", required=True, help="paper-1, paper-2, paper-3 or a scenario .toml file"),
        g.add_argument("--controller", default="rdcdrc", help=f"one of {', '.join(_controller_names())}"),
        g.add_argument("--compare", action="store_true",
                       help=f"fly every registered controller ({', '.join(_controller_names())}; or those of "
                            "--controllers) and print the paper's table"),
        g.add_argument("--controllers", default=None, metavar="A,B,...",
                       help="with --compare, the controllers to fly, comma-separated (default: every registered "
                            "one)"),
        g.add_argument("--json", action="store_true",
                       help="print one JSON document of the runs' metrics on stdout (human text goes to stderr)"),
        g.add_argument("--workers", type=int, default=None, metavar="N",
                       help="with --compare, fly up to N flights side by side in processes (default: one per "
                            "core; the figures and logs do not depend on it)"),
        add_tick_argument(g),
    ]


def _run_server(args: argparse.Namespace) -> int:
    from sitl.runners.server import run_server

    return run_server(args)


def _run_sim(args: argparse.Namespace) -> int:
    from protocol.metrics import format_metrics_table, format_table
    from protocol.results import results_document
    from sitl.onboard.log import default_log_path
    from sitl.runners.offline import OfflineFlightError
    from sitl.runners.sim_jobs import SimJob, fly_jobs

    scenario = load_scenario(args.scenario)
    names = _controller_names()
    if args.controllers is not None and not args.compare:
        raise UsageError("sitl sim: error: --controllers goes with --compare (one controller: --controller NAME)")
    if args.compare:
        controllers = list(names)
        if args.controllers is not None:
            controllers = [c.strip().lower() for c in args.controllers.split(",") if c.strip()]
            if not controllers:
                raise UsageError("sitl sim: error: --controllers: none given")
            for c in controllers:
                if c not in names:
                    raise ParamError(f"unknown controller {c!r} in --controllers; valid: {', '.join(names)}")
            controllers = list(dict.fromkeys(controllers))
    else:
        name = args.controller.strip().lower()
        if name not in names:
            raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(names)}")
        controllers = [name]
    human = sys.stderr if args.json else sys.stdout
    # the link handler's routine notices (armed, disarmed) are the offline ground station's business;
    # what the vehicle refuses still reaches the user as the run's notes
    logging.getLogger("sitl.link").setLevel(logging.WARNING)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"sitl sim: error: --workers {args.workers}: give at least 1")
    try:
        compiled = compiled_from_args(args)  # warmed here: forked workers inherit it
    except ValueError as exc:
        raise UsageError(f"sitl sim: error: {exc}") from None
    jobs = []
    taken: list[Path] = []
    for ctrl in controllers:
        params = params_from_args(args)
        log_path = None
        if not args.no_log:
            folder = Path(args.log_dir)
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(f"sitl sim: error: cannot create the log folder {folder}: "
                                 f"{exc.strerror or exc} (use --log-dir DIR or --no-log)") from None
            log_path = default_log_path(folder, "sitl", dt.datetime.now(dt.UTC), taken=taken)
            taken.append(log_path)
        jobs.append(SimJob(scenario, ctrl, params, log_path,
                           {"scenario": scenario.name, "controller": ctrl, "mode": "offline",
                            "baselines": args.baselines, "params": params.as_dict()}, args.log_rate, compiled))
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    runs = {}
    flown = fly_jobs(jobs, workers)
    try:
        for job in jobs:
            try:
                run = next(flown)
            except OfflineFlightError as exc:
                sys.stderr.write(f"sitl sim: {scenario.name} / {job.controller} failed: {exc}\n")
                return EXIT_FAILED
            runs[job.controller] = run
            _print_run(human, scenario.name, job, run)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the logs being closed
        sys.stderr.write("sitl sim: interrupted; the onboard logs written so far are closed and readable\n")
        return EXIT_INTERRUPTED
    finally:
        flown.close()  # the flights not started are cancelled, those in the air land first
    if args.compare:
        title = (f"{scenario.paper_table or scenario.name}: max |tracking error| ({scenario.title}, "
                 f"baselines {args.baselines})")
        human.write("\n" + format_table({c: r.metrics for c, r in runs.items()},
                                        scenario.paper_max_error_deg or None, title) + "\n")
    human.write("\n" + format_metrics_table({c: r.metrics for c, r in runs.items()},
                                            "Every metric (true = the true attitude, not the estimate):") + "\n")
    human.write(_log_sizes_line([job.log_path for job in jobs if job.log_path is not None]))
    if args.json:
        sys.stdout.write(results_document([r.run_result() for r in runs.values()]) + "\n")
    return 0


def _log_sizes_line(paths: Sequence[Path]) -> str:
    """What the onboard logs of a `sitl sim` took on disk (about 20 MB a 60 s flight: every 1 kHz tick
    of the controller and the plant), and how to write none; '' when none was written."""
    sizes = [p.stat().st_size for p in paths if p.exists()]
    if not sizes:
        return ""
    folders = sorted({str(p.parent) for p in paths})
    what = f"{len(sizes)} onboard log{'s' if len(sizes) > 1 else ''}"
    return (f"\n{what}: {sum(sizes) / 1e6:.1f} MB in {', '.join(f + '/' for f in folders)} "
            f"(--no-log writes none)\n")


def _print_run(human: TextIO, scenario_name: str, job: SimJob, run: OfflineRun) -> None:
    """One flight's lines of `sitl sim`: its speed, max and RMS error per axis, notes, log."""
    from protocol.results import AXIS_NAMES

    human.write(f"{scenario_name} / {job.controller}: {run.duration_s:g} s simulated in {run.wall_s:.2f} s wall "
                f"({run.duration_s / max(run.wall_s, 1e-9):.0f}x real time)\n")
    max_deg, rms_deg = run.max_error_deg, run.rms_error_deg
    for ax, axis in enumerate(AXIS_NAMES):
        human.write(f"  {axis:<5}  max |e| {max_deg[ax]:7.3f} deg   rms {rms_deg[ax]:7.3f} deg\n")
    for note in run.notes:
        human.write(f"  vehicle: {note}\n")
    if job.log_path is not None:
        human.write(f"  onboard log: {job.log_path}\n")
    human.flush()


def _campaign_cli() -> Any:
    from sitl.studies.campaign import cli

    return cli


def _tuning_cli() -> Any:
    from sitl.studies.tuning import cli

    return cli


def _margins_cli() -> Any:
    from sitl.studies import margins_run

    return margins_run


def _edge_cli() -> Any:
    from sitl.studies import edge

    return edge


def _rejection_cli() -> Any:
    from sitl.studies import rejection

    return rejection


def _study_cli() -> Any:
    from sitl.studies import study

    return study


SERVE = Command("", "serve MAVLink: the real-time or lockstep SITL", add_server_arguments, _run_server)
#: the sub-commands, by name
COMMANDS: dict[str, Command] = {
    "sim": Command("sim", "fly a scenario offline, as fast as the CPU allows", _add_sim_arguments, _run_sim),
    "campaign": Command("campaign", "fly every combination of a campaign file offline, on all cores or a cluster",
                        lambda p: _campaign_cli().add_arguments(p), lambda args: _campaign_cli().run(args)),
    "tune": Command("tune", "tune a controller's gains under a chatter budget and robustness constraints",
                    lambda p: _tuning_cli().add_arguments(p), lambda args: _tuning_cli().run(args)),
    "margins": Command("margins", "stability margins of a law's loop, identified on the simulated vehicle "
                       "(docs/margins.md)", lambda p: _margins_cli().add_arguments(p),
                       lambda args: _margins_cli().run(args)),
    "edge": Command("edge", "where a parameter's stable range ends, by bisection over offline flights "
                    "(docs/margins.md)", lambda p: _edge_cli().add_arguments(p), lambda args: _edge_cli().run(args)),
    "rejection": Command("rejection", "sensitivity |S(jw)| to torque disturbances and a gyro-noise sweep "
                         "(docs/margins.md)", lambda p: _rejection_cli().add_arguments(p),
                         lambda args: _rejection_cli().run(args)),
    "study": Command("study", "run a study file's campaigns, margins and edges into one report.html "
                     "(docs/study.md)", lambda p: _study_cli().add_arguments(p), lambda args: _study_cli().run(args)),
}


def build_parser(command: str = "") -> tuple[argparse.ArgumentParser, list[argparse.Action]]:
    """The parser of one command ('' = sitl with no sub-command) and the actions of its options."""
    cmd = COMMANDS[command] if command else SERVE
    if command:
        parser = _Parser(prog=f"sitl {command}", description=cmd.help, allow_abbrev=False)
    else:
        subs = "\n".join(f"  sitl {c.name:<8} {c.help} (sitl {c.name} --help)" for c in COMMANDS.values())
        parser = _Parser(prog="sitl", description="rdcdrc SITL flight controller. With no sub-command: "
                         f"{SERVE.help}.\n\nsub-commands:\n{subs}", allow_abbrev=False,
                         formatter_class=argparse.RawDescriptionHelpFormatter,
                         epilog="Every option means the same before or after the sub-command; one that does not "
                                "apply to a command is refused.")
    actions = cmd.add_arguments(parser) + add_common_arguments(parser)
    return parser, actions


def _option_strings(actions: Sequence[argparse.Action]) -> dict[str, argparse.Action]:
    return {s: a for a in actions for s in a.option_strings}


def split_command(argv: Sequence[str]) -> tuple[str, list[str]]:
    """(sub-command or '', the other words): the first word that is no option nor an option's value."""
    words = list(argv)
    if not any(w in COMMANDS for w in words):
        return "", words  # no word names a sub-command: the parsers (and the studies' imports) are not needed
    if words[0] in COMMANDS:
        return words[0], words[1:]  # the first word is no option's value: the other commands' parsers are not needed
    known: dict[str, argparse.Action] = {}
    for name in ("", *COMMANDS):
        known.update(_option_strings(build_parser(name)[1]))
    i = 0
    while i < len(words):
        w = words[i]
        if w == "--":
            break
        if w.startswith("-"):
            action = known.get(w.split("=", 1)[0])
            takes_value = action is not None and action.nargs != 0 and "=" not in w
            i += 2 if takes_value else 1
            continue
        if w in COMMANDS:
            return w, words[:i] + words[i + 1:]
        return "", words  # a stray word: the parser of `sitl` refuses it
    return "", words


def _refuse_foreign(command: str, leftovers: list[str]) -> None:
    """An option of another command: say where it applies."""
    mine = "sitl " + command if command else "sitl"
    for word in leftovers:
        opt = word.split("=", 1)[0]
        owners = [f"sitl {other}" if other else "sitl (serving MAVLink, no sub-command)"
                  for other in ("", *COMMANDS) if other != command and opt in _option_strings(build_parser(other)[1])]
        if owners:
            raise UsageError(f"{mine}: error: {opt} does not apply to '{mine}'; it is an option of "
                             f"{' and '.join(owners)}")
    raise UsageError(f"{mine}: error: unrecognized arguments: {' '.join(leftovers)} (see {mine} --help)")


def _refuse_unknown_option(command: str, words: Sequence[str]) -> None:
    """UsageError for a `--word` that is an option of no sitl command, with the closest one (`--scenaro`:
    did you mean --scenario?), before argparse says something else (a required option missing)."""
    from protocol.suggest import unknown_option

    mine = "sitl " + command if command else "sitl"
    own_flags = _option_strings(build_parser(command)[1])
    if all(w.split("=", 1)[0] in own_flags or w == "--help" for w in words if w.startswith("--")):
        return  # every option is the command's own: the other commands' parsers are not needed
    known: dict[str, argparse.Action] = {}
    for name in (command, *(c for c in ("", *COMMANDS) if c != command)):
        for option, act in _option_strings(build_parser(name)[1]).items():
            known.setdefault(option, act)
    own = [*_option_strings(build_parser(command)[1]), "--help"]
    found = unknown_option(words, {flag: act.nargs != 0 for flag, act in known.items()}, (own, known),
                           skip=("--help",))
    if found is not None:
        flag, hint = found
        raise UsageError(f"{mine}: error: unknown option {flag}" + (f": {hint}" if hint else f" (see {mine} --help)"))


def parse_args(argv: Sequence[str]) -> tuple[Command, argparse.Namespace]:
    """The command and its options; UsageError with the one line to print (an unknown option with
    the closest one's name)."""
    command, words = split_command(argv)
    _refuse_unknown_option(command, words)
    parser, _ = build_parser(command)
    args, leftovers = parser.parse_known_args(words)
    if leftovers:
        _refuse_foreign(command, leftovers)
    args.command = command or None
    return (COMMANDS[command] if command else SERVE), args


def main(argv: Sequence[str] | None = None) -> int:
    one_blas_thread(os.environ, sys.modules)  # before numpy loads (runtime/blas.py)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    name = "sitl"
    try:
        cmd, args = parse_args(sys.argv[1:] if argv is None else argv)
        name = f"sitl {cmd.name}".rstrip()
        from runtime.extras import missing_extra

        missing = missing_extra(name)
        if missing is not None:
            sys.stderr.write(f"{missing}\n")
            return EXIT_USAGE
        return cmd.run(args)
    except ModuleNotFoundError as exc:  # an optional part of the install (runtime.extras) missing: one line
        from runtime.extras import missing_extra_line

        line = missing_extra_line(name, exc)
        if line is None:
            raise
        sys.stderr.write(f"{line}\n")
        return EXIT_USAGE
    except UsageError as exc:
        sys.stderr.write(f"{exc}\n")
        return EXIT_USAGE
    except (ParamError, ScenarioError) as exc:
        sys.stderr.write(f"sitl: error: {exc}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:  # Ctrl-C before a command's own handling of it (reading its files)
        sys.stderr.write("sitl: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

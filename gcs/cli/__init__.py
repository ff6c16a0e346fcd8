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

With no --connect, fly and compare start a local SITL child (gcs.embedded), which writes its onboard
log into the log folder (--sitl-log-dir DIR elsewhere, --no-sitl-log none); `compare --lockstep`
starts one a flight and flies them side by side. Exit codes: 0 done, 1 the flight or the tool
failed, 2 bad input (a malformed scenario, a bad --connect string, an unreadable key file, a bad
parameter, a misplaced option), 130 interrupted (Ctrl-C: the flight is disarmed and the link closed
quietly).

The package, by job: `options` (the table and its parser), `inputs` (what is checked before anything
starts), `vehicle` (the embedded SITL, the session, one flight), `progress` (the bar and Ctrl-C),
`flights` (fly and compare), `side_by_side` (compare's flights at once, one SITL each), `output`
(tables, JSON, text for people), `files` (the file commands and the TUI), `errors` (exit codes);
`main` here.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence

from gcs.cli.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE, FlightFailed, UsageError
from gcs.cli.files import cmd_export, cmd_import, cmd_link_budget, cmd_recover, cmd_replay, cmd_report, cmd_tui
from gcs.cli.flights import cmd_compare, cmd_fly
from gcs.cli.inputs import scenario_text
from gcs.cli.options import OPTIONS, POSITIONALS, TUI, parse_args
from runtime.blas import one_blas_thread

__all__ = ["OPTIONS", "POSITIONALS", "TUI", "UsageError", "main", "parse_args", "scenario_text"]

_COMMANDS = {"replay": cmd_replay, "fly": cmd_fly, "compare": cmd_compare, "recover": cmd_recover,
             "export": cmd_export, "import": cmd_import, "report": cmd_report, "link-budget": cmd_link_budget,
             None: cmd_tui}


def main(argv: Sequence[str] | None = None) -> int:
    one_blas_thread(os.environ, sys.modules)  # before numpy loads (runtime/blas.py)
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


"""The commands on files and the TUI: recover, export, import, report, replay, link-budget, `gcs`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from gcs.cli.errors import EXIT_OK, EXIT_USAGE
from gcs.cli.inputs import foxglove_address
from gcs.cli.output import err_console, write_results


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
    err = err_console()
    human = ""
    res = None
    if args.out is not None:
        from gcs.report import build_report

        res = build_report(paths, Path(args.out), onboard=onboard, figures=not args.no_figures)
        text = getattr(res, "text", None)
        human = (text if text else str(res)).rstrip("\n")
    if args.json:
        from gcs.report.runs import report_runs, run_results

        # with --out the report has read every file already: its runs, not a second reading
        results = run_results(res.runs) if res is not None else report_runs(paths, onboard or ())
        write_results(args, results, human, err)
    else:
        sys.stdout.write(human + "\n")
    return EXIT_OK


def cmd_tui(args: argparse.Namespace) -> int:
    from gcs import tui

    address = foxglove_address(args)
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

"""`gcs fly` and `gcs compare`: the flights, their recordings and their tables."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gcs.cli.errors import EXIT_OK, FlightCutShort, FlightFailed, UsageError
from gcs.cli.inputs import FlightInputs, controller_name, load_inputs, timestamped_log_path
from gcs.cli.output import (
    err_console,
    error_stats,
    faults_text,
    format_run_table,
    onboard_max_deg,
    recording_folder,
    runs_from_recording,
    sparse_note,
    write_results,
)
from gcs.cli.side_by_side import SideFlight, fly_side_by_side
from gcs.cli.vehicle import embedded_sitl, embedded_sitls, flight_metadata, fly_kept, vehicle_session


def cmd_fly(args: argparse.Namespace) -> int:
    controller = controller_name(args.controller)
    inputs = load_inputs(args)  # nothing starts (no SITL, no file) before the inputs are checked
    with embedded_sitl(args) as sitl:
        return _fly(args, sitl, controller, inputs)


def _fly(args: argparse.Namespace, sitl: Any, controller: str, inputs: FlightInputs) -> int:
    from protocol.metrics import format_metrics_table

    err = err_console()
    with recording_folder(args) as folder:
        path = Path(args.record_path) if args.record_path and not args.no_record else timestamped_log_path(folder,
                                                                                                             "gcs")
        with vehicle_session(args, inputs, (path, flight_metadata(args, inputs, controller)), err,
                             sitl) as session:
            recorded, cut = fly_kept(session, args, inputs, controller, path, err, sitl)
        if not recorded:
            raise FlightFailed(f"the flight completed but its recording {path} failed: no error table")
        runs = runs_from_recording(path)
    if not runs:
        raise FlightFailed(f"{path}: no flight in the recording")
    run = runs[-1]
    mode = "lockstep" if args.lockstep else "real time"
    human = format_run_table(run, f"{inputs.scenario.name} / {controller.upper()} ({mode}, baselines "
                                  f"{args.baselines}): tracking error from the recording",
                             onboard_max_deg=onboard_max_deg(sitl, run))
    human += "\n\n" + format_metrics_table({controller: run.metrics}, "Every metric the telemetry gives:")
    human += "\nrecording: " + ("none (--no-record)" if args.no_record else str(path))
    write_results(args, [run], human, err)
    if cut is not None:
        raise FlightFailed(str(cut))
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    """The controllers' flights: side by side with --lockstep on embedded SITLs (one SITL child a
    flight, as `sitl sim --compare` flies its runs: gcs.cli.side_by_side); else one after another
    on the one vehicle (--connect; real time, where each flight needs its cores; --foxglove, which
    serves one session)."""
    controllers = [controller_name(c) for c in args.controllers.split(",") if c.strip()]
    if not controllers:
        raise UsageError("--controllers: none given")
    inputs = load_inputs(args)  # nothing starts (no SITL, no file) before the inputs are checked
    if args.lockstep and args.connect is None and inputs.foxglove is None:
        with embedded_sitls(args, len(controllers)) as sitls:
            return _compare_side_by_side(args, sitls, controllers, inputs)
    with embedded_sitl(args) as sitl:
        return _compare(args, sitl, controllers, inputs)


def _compare(args: argparse.Namespace, sitl: Any, controllers: list[str], inputs: FlightInputs) -> int:
    err = err_console()
    paths: dict[str, Path] = {}
    with recording_folder(args) as folder:
        first = timestamped_log_path(folder, "gcs")
        with vehicle_session(args, inputs, (first, flight_metadata(args, inputs, controllers[0])), err,
                             sitl) as session:
            cut: FlightCutShort | None = None
            for i, ctrl in enumerate(controllers):
                path = first if i == 0 else timestamped_log_path(folder, "gcs")
                recorded, cut = fly_kept(session, args, inputs, ctrl, path, err, sitl)
                if not recorded:
                    raise FlightFailed(f"the {ctrl} flight's recording {path} failed: no table")
                paths[ctrl] = path
                if cut is not None:
                    break
        runs = _runs_of(paths)
    return _compare_results(args, inputs, runs, paths, cut, err)


def _compare_side_by_side(args: argparse.Namespace, sitls: list[Any], controllers: list[str],
                          inputs: FlightInputs) -> int:
    """Every flight at once, one SITL each; then, in the controllers' order, as `_compare` would have
    it: a failure raised (the first), or the tables of what was flown (a flight cut short among
    them: its table, marked not complete, and then its one line)."""
    err = err_console()
    with recording_folder(args) as folder:
        taken: list[Path] = []
        for _ in controllers:  # named before any is opened: the flights start in the same second
            taken.append(timestamped_log_path(folder, "gcs", taken=taken))
        flights = [SideFlight(ctrl, sitl, path) for ctrl, sitl, path in zip(controllers, sitls, taken, strict=True)]
        fly_side_by_side(args, inputs, flights, err)
        if any(isinstance(f.error, KeyboardInterrupt) for f in flights):
            raise KeyboardInterrupt
        cut: FlightCutShort | None = None
        paths: dict[str, Path] = {}
        for f in flights:
            if isinstance(f.error, FlightCutShort):
                cut, f.recorded = cut or f.error, True
            elif f.error is not None:
                raise f.error
            if not f.recorded:
                raise FlightFailed(f"the {f.controller} flight's recording {f.path} failed: no table")
            paths[f.controller] = f.path
        runs = _runs_of(paths)
    return _compare_results(args, inputs, runs, paths, cut, err)


def _runs_of(paths: dict[str, Path]) -> dict[str, Any]:
    runs: dict[str, Any] = {}
    for ctrl, path in paths.items():
        found = runs_from_recording(path)
        if not found:
            raise FlightFailed(f"{path}: no flight in the recording")
        runs[ctrl] = found[-1]
    return runs


def _compare_results(args: argparse.Namespace, inputs: FlightInputs, runs: dict[str, Any], paths: dict[str, Path],
                     cut: FlightCutShort | None, err: Any) -> int:
    """The paper's table and every metric, from the recordings; FlightFailed after them for a flight cut short."""
    from protocol.metrics import format_metrics_table, format_table

    scenario = inputs.scenario
    title = (f"{scenario.paper_table or scenario.name}: max |tracking error| ({scenario.title}, baselines "
             f"{args.baselines}, {'lockstep' if args.lockstep else 'real time'}, from the recordings)")
    human = format_table({c: error_stats(r) for c, r in runs.items()}, scenario.paper_max_error_deg or None, title)
    human += "\n\n" + format_metrics_table({c: r.metrics for c, r in runs.items()},
                                          "Every metric the telemetry gives:")
    human += "".join(f"\n{ctrl.upper()}: " + faults_text(r) for ctrl, r in runs.items() if r.faults)
    human += "".join(f"\n{ctrl.upper()}: note: {note}" for ctrl, r in runs.items()
                     if (note := sparse_note(r)))
    for ctrl, path in paths.items():
        human += f"\nrecording {ctrl}: " + ("none (--no-record)" if args.no_record else str(path))
    write_results(args, list(runs.values()), human, err)
    if cut is not None:
        raise FlightFailed(str(cut))
    return EXIT_OK

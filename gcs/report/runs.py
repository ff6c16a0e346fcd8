"""From the given files to the report's runs: one run per flight (arming to disarming).

    runs, notes = collect_runs([Path("logs/gcs-a.mcap")], onboard=[Path("logs/sitl-a.mcap")])

Each GCS recording gives its flights (gcs.report.recording.flights_from_recording), each onboard
log its armed stretches (gcs.report.onboard.flights_from_onboard); a recording's flight takes
the onboard flight that is the same flight (gcs.report.pairing), and an onboard flight
no recording claims is a run of its own. A file with no flight is left out, and said so.
Runs are named `<scenario>-<controller>`, a repeated name getting `-2`, `-3`; the name
goes into the `--json` document, the Markdown and the figures' file names.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from gcs.flights import Flight, flight_result
from gcs.report.figures import slug
from gcs.report.inputs import KIND_ONBOARD, KIND_RECORDING, LogInput, ReportError, select_inputs
from gcs.report.onboard import flights_from_onboard
from gcs.report.pairing import pair_flights
from gcs.report.recording import flights_from_recording
from protocol.results import FlightSeries, RunResult, run_name, step_responses

#: (axis, step time s, settling time s, overshoot %), as protocol.results.step_responses gives them
Step = tuple[int, float, float, float]


@dataclass(frozen=True)
class ReportRun:
    """One flight in the report: its name, the flight, its RunResult per source, its steps per source."""

    name: str
    flight: Flight
    results: dict[str, RunResult]
    steps: dict[str, list[Step]] = field(default_factory=dict)


@dataclass(frozen=True)
class Collected:
    runs: list[ReportRun]
    inputs: list[LogInput]
    #: files counted once (a recovered copy beside its original, ...)
    input_notes: list[str]
    #: files that held no flight
    left_out: list[str]


def steps_of(series: FlightSeries) -> list[Step]:
    """Every step of the reference with its settling and overshoot, on the samples
    flight_metrics uses (the non-finite rows left out); [] for a reference without steps."""
    if not series.step_reference:
        return []
    arrays = [a for a in (series.t_s, series.eta_rad, series.eta_ref_rad, series.eta_true_rad, series.u_D_rad_s2)
              if a is not None]
    keep = np.ones(len(series.t_s), dtype=bool)
    for a in arrays:
        arr = np.asarray(a, dtype=float)
        keep &= np.isfinite(arr) if arr.ndim == 1 else np.all(np.isfinite(arr), axis=1)
    return step_responses(np.asarray(series.t_s)[keep], np.asarray(series.eta_rad)[keep],
                          np.asarray(series.eta_ref_rad)[keep])


def _names(flights: list[Flight]) -> list[str]:
    used: set[str] = set()
    out = []
    for f in flights:
        base = slug(run_name(Path(f.scenario).stem, f.controller))
        name, n = base, 2
        while name in used or name.startswith("compare-"):
            name = f"{base}-{n}"
            n += 1
        used.add(name)
        out.append(name)
    return out


def collect_runs(paths: Iterable[Path], onboard: Iterable[Path] = ()) -> Collected:
    """Read, pair and name every flight of the given files (see the module docstring).

    LogError subclasses for a missing, non-MCAP or truncated file, UnknownLogError for
    an MCAP file of neither kind, ReportError when no file is given.
    """
    all_paths = [Path(p) for p in paths] + [Path(p) for p in onboard]
    if not all_paths:
        raise ReportError("no logs given: pass GCS recordings (logs/gcs-*.mcap) and/or onboard logs (logs/sitl-*.mcap)")
    inputs, input_notes = select_inputs(all_paths)
    left_out: list[str] = []
    recorded: list[Flight] = []
    onboard_flights: list[Flight] = []
    for inp in inputs:
        if inp.kind == KIND_RECORDING:
            found = flights_from_recording(inp.path)
            recorded += found
            if not found:
                left_out.append(f"{inp.path}: no flight (the vehicle was never armed)")
        elif inp.kind == KIND_ONBOARD:
            found = flights_from_onboard(inp.path)
            onboard_flights += found
            if not found:
                left_out.append(f"{inp.path}: no flight (no tick with a controller output)")
    paired, alone = pair_flights(recorded, onboard_flights)
    flights = paired + alone
    runs = []
    for name, f in zip(_names(flights), flights):
        sources = tuple(s for s in ("telemetry", "onboard") if s in f.sources) or ("telemetry",)
        results: dict[str, RunResult] = {s: flight_result(f, s, name) for s in sources}
        steps = {s: steps_of(f.series(s)) for s in f.sources}
        runs.append(ReportRun(name, f, results, steps))
    return Collected(runs, inputs, input_notes, left_out)


def report_runs(paths: Iterable[Path], onboard: Iterable[Path] = ()) -> list[RunResult]:
    """Every run's RunResult, one per flight and source (telemetry first, then onboard), for
    `gcs report --json`: print protocol.results.results_document(report_runs(...))."""
    return run_results(collect_runs(paths, onboard).runs)


class HasResults(Protocol):
    """What run_results reads of a run: its RunResult per source (ReportRun, gcs.report.RunSummary)."""

    @property
    def results(self) -> Mapping[str, RunResult]: ...


def run_results(runs: Iterable[HasResults]) -> list[RunResult]:
    """The runs' RunResults in the `--json` order: per run, telemetry first, then onboard."""
    return [run.results[source] for run in runs for source in ("telemetry", "onboard") if source in run.results]

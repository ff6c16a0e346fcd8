"""`gcs report LOG.mcap... --out DIR [--onboard SITL.mcap...]`: the paper's tables and figures
from GCS recordings and onboard logs, one run per flight (arming to disarming).

    result = build_report([Path("logs/gcs-a.mcap")], Path("report"), onboard=[Path("logs/sitl-a.mcap")])
    runs = report_runs([Path("logs/gcs-a.mcap")])          # list[RunResult], for --json

The parts, by job:
- gcs.report.inputs: which file is which kind, each counted once (a recovered copy
  beside its original counts once);
- gcs.report.recording / gcs.report.onboard: flights from a GCS recording / an onboard
  log (through gcs.flights, which the CLI and the TUI call too);
- gcs.report.pairing: a recording's flight and its onboard flight, by vehicle identity
  and time;
- gcs.report.runs: runs named `<scenario>-<controller>` (-2, -3 for repeats), their
  RunResults (protocol.results.flight_metrics, the one place metrics are computed);
- gcs.report.figures, gcs.report.markdown: the PNG figures and DIR/report.md.

Errors: logio.errors.LogError subclasses (a missing file, a non-MCAP file, a truncated
one), ReportError (no inputs, an MCAP file that is neither kind, an unusable output
folder); every input is checked before anything is written.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gcs.report.controllers import order_key, run_colors
from gcs.report.figures import FIGURES, plot_comparison, plot_run
from gcs.report.inputs import ReportError, UnknownLogError
from gcs.report.markdown import (
    best_result,
    comparison_columns,
    comparison_section,
    figure_lines,
    fmt,
    run_section,
    summary_table,
)
from gcs.report.runs import ReportRun, Step, collect_runs, report_runs
from protocol.metrics import format_table
from protocol.results import MAX_ABS_ERROR_DEG, RunResult

__all__ = ["FIGURES", "ReportError", "ReportResult", "RunSummary", "UnknownLogError", "build_report", "report_runs"]

REPORT_NAME = "report.md"


@dataclass(frozen=True)
class RunSummary:
    """One run of the report: name (label), what flew, its RunResult and steps per source."""

    label: str
    scenario: str
    controller: str
    preset: str
    complete: bool
    recording: Path | None
    onboard: Path | None
    results: dict[str, RunResult]
    steps: dict[str, list[Step]]
    notes: tuple[str, ...]
    figures: tuple[Path, ...]
    armed_at_s: float  #: vehicle time of arming (s since the vehicle's boot): time 0
    armed_from: str  #: how the arming was found
    armed_s: float  #: the window's length (arming to the scenario's end or disarming)


@dataclass(frozen=True)
class ReportResult:
    """report: the Markdown file; figures: every PNG written; text: a console summary."""

    out_dir: Path
    report: Path
    figures: tuple[Path, ...]
    runs: tuple[RunSummary, ...]
    compared: tuple[str, ...]  #: scenarios with a side-by-side table
    left_out: tuple[str, ...]  #: files without a flight
    text: str
    elapsed_s: float

    def results(self) -> list[RunResult]:
        """Every RunResult (per run: telemetry, then onboard), as report_runs gives them."""
        return [s.results[src] for s in self.runs for src in ("telemetry", "onboard") if src in s.results]


def _summary(run: ReportRun, figures: list[Path]) -> RunSummary:
    f = run.flight
    recording = f.path if f.telemetry is not None or f.onboard is None else None
    return RunSummary(run.name, f.scenario, f.controller, f.preset, f.complete, recording,
                      f.onboard.path if f.onboard is not None else None, dict(run.results), dict(run.steps),
                      f.notes, tuple(figures), f.arm_ns / 1e9, f.armed_from, f.armed_s)


def build_report(paths: Iterable[Path], out_dir: Path, onboard: Iterable[Path] | None = None, *,
                 figures: bool = True) -> ReportResult:
    """Read GCS recordings and onboard logs, write DIR/report.md and the PNG figures.

    paths: GCS recordings and/or onboard logs (told apart by their channels); onboard:
    more onboard logs (`--onboard`, any number). figures=False (`gcs report --no-figures`):
    the tables only, without drawing (most of a report's time); report.md then says so.
    """
    t_start = time.perf_counter()
    collected = collect_runs(paths, onboard or ())
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the output folder: {exc.strerror or exc}") from exc
    runs = collected.runs
    drawn: list[Path] = []
    run_figures: dict[str, list[Path]] = {}
    for run in runs:
        run_figures[run.name] = plot_run(run.name, run.flight, out_dir) if figures else []
        drawn += run_figures[run.name]

    groups: dict[str, list[ReportRun]] = {}
    for run in runs:
        if run.flight.best_source is not None:
            groups.setdefault(run.flight.scenario, []).append(run)
    n_rec = sum(1 for i in collected.inputs if i.kind == "gcs")
    lines = ["# rdcdrc flight report", "",
             f"{len(collected.inputs)} log(s): {n_rec} GCS recording(s), {len(collected.inputs) - n_rec} onboard "
             f"log(s); {len(runs)} run(s), one per flight (arming to disarming). Angles in degrees, time in seconds "
             "since arming. Tracking error = measured attitude minus the raw setpoint the vehicle held (yaw wrapped "
             "to ±180 deg).", ""]
    for note in collected.input_notes:
        lines.append(f"- Counted once: {note}")
    for note in collected.left_out:
        lines.append(f"- Left out: {note}")
    if collected.input_notes or collected.left_out:
        lines.append("")
    lines += summary_table(runs) + [""]
    if not figures:
        lines += ["Figures not drawn (`--no-figures`).", ""]
    compared: list[str] = []
    texts: list[str] = []
    for name, group in groups.items():
        if len(group) < 2:
            continue
        group = sorted(group, key=lambda r: order_key(r.flight.controller))
        columns = comparison_columns(group)
        scen = next((r.flight.scenario_def for r in group if r.flight.scenario_def is not None), None)
        title = f"{scen.title} ({name})" if scen else name
        colors = run_colors([(r.name, r.flight.controller) for r in group])
        fig = plot_comparison(name, title, [(r.name, r.flight) for r in group], colors, out_dir) if figures else None
        if fig is not None:
            drawn.append(fig)
        lines += comparison_section(name, columns, fig)
        compared.append(name)
        metrics = {c: b.metrics for c, r in columns if (b := best_result(r)) is not None}
        paper = scen.paper_max_error_deg if scen else {}
        table_name = scen.paper_table if scen and scen.paper_table else "Table 1 / Table 2"
        cols_paper = {c: paper[r.flight.controller] for c, r in columns if r.flight.controller in paper}
        if metrics:
            texts.append(format_table(metrics, cols_paper or None,
                                      title=f"{table_name}: max |tracking error| ({title})"))
    for run in runs:
        lines += run_section(run) + figure_lines(run.name, run_figures[run.name])
    report = out_dir / REPORT_NAME
    try:
        report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ReportError(f"{report}: cannot write: {exc.strerror or exc}") from exc

    summaries = tuple(_summary(r, run_figures[r.name]) for r in runs)
    text_lines = []
    for run in runs:
        best = best_result(run)
        cut = "" if run.flight.complete else f" (cut short at {run.flight.armed_s:.1f} s)"
        if run.flight.best_source is None or best is None:
            text_lines.append(f"{run.name}: no telemetry{cut}")
        else:
            v = best.metrics.get(MAX_ABS_ERROR_DEG)
            mx = v.as_tuple() if v is not None else (None, None, None)
            text_lines.append(f"{run.name}: max |e| roll {fmt(mx[0])}, pitch {fmt(mx[1])}, yaw {fmt(mx[2])} deg{cut}")
    text_lines += [f"left out: {n}" for n in collected.left_out]
    text_lines += ["", *texts] if texts else []
    elapsed = time.perf_counter() - t_start
    text_lines.append(f"report: {report} ({len(drawn)} figure(s), {elapsed:.1f} s)")
    return ReportResult(out_dir, report, tuple(drawn), summaries, tuple(compared), tuple(collected.left_out),
                        "\n".join(text_lines), elapsed)

"""The report's Markdown: a summary of every run, the paper's table layout per scenario flown
more than once, and a section per run. Every figure is a RunResult's (protocol.results);
nothing is computed here but formatting. Non-finite or absent values print as "n/a"."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gcs.flights import SOURCE_ONBOARD, SOURCE_TELEMETRY, Flight
from gcs.report.controllers import controller_info
from gcs.report.figures import FIGURES, SOURCE_TITLES
from gcs.report.runs import ReportRun, Step
from protocol.metrics import sparse_telemetry_note
from protocol.results import (
    AXIS_NAMES,
    CHATTER_RMS,
    EFFORT_RMS,
    MAX_ABS_ERROR_DEG,
    MAX_ABS_ERROR_TRUE_DEG,
    OVERSHOOT_PCT,
    RMS_ERROR_DEG,
    RMS_ERROR_TRUE_DEG,
    SATURATION_PCT,
    SETTLING_BAND,
    SETTLING_S,
    RunResult,
)

#: the metrics of a run's "further metrics" table, with their titles
FURTHER_METRICS = (
    (MAX_ABS_ERROR_TRUE_DEG, "max \\|e\\| of the true attitude (deg)"),
    (RMS_ERROR_TRUE_DEG, "RMS e of the true attitude (deg)"),
    (EFFORT_RMS, "effort: RMS u_D (rad/s²)"),
    (CHATTER_RMS, "chatter: RMS of u_D[k] − u_D[k−1] (rad/s²)"),
    (SATURATION_PCT, "ticks with a rotor at a limit (%)"),
    (SETTLING_S, f"settling time, {SETTLING_BAND * 100:g} % band (s)"),
    (OVERSHOOT_PCT, "overshoot (%)"),
)
CUT_MARK = "†"


def fmt(v: float | None, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if math.isinf(v):
        return "not settled"
    return f"{v:.{digits}f}"


def md_table(header: list[str], rows: list[list[str]], left: int = 1) -> list[str]:
    """A Markdown table; the first `left` columns left-aligned, the rest (numbers) right-aligned."""
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---"] * left + ["---:"] * (len(header) - left)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def axis_value(result: RunResult | None, metric: str, axis: int) -> float | None:
    if result is None:
        return None
    v = result.metrics.get(metric)
    return None if v is None else v.as_tuple()[axis]


def best_result(run: ReportRun) -> RunResult | None:
    src = run.flight.best_source
    return run.results.get(src) if src is not None else None


def _title(flight: Flight) -> str:
    return controller_info(flight.controller).title


def summary_table(runs: list[ReportRun]) -> list[str]:
    rows = []
    for run in runs:
        f = run.flight
        best = best_result(run)
        rows.append([f"[{run.name}](#run-{run.name.lower()})", f.scenario, _title(f), f.preset or "?",
                     SOURCE_TITLES[best.source] if best is not None else "no telemetry",
                     "yes" if f.complete else f"no (cut short at {f.armed_s:.1f} s)", fmt(f.armed_s, 1),
                     *[fmt(axis_value(best, MAX_ABS_ERROR_DEG, i)) for i in range(3)]])
    return md_table(["Run", "Scenario", "Controller", "Preset", "Data", "Complete", "Armed (s)", "Roll max (deg)",
                     "Pitch max (deg)", "Yaw max (deg)"], rows, left=6)


def comparison_columns(group: list[ReportRun]) -> list[tuple[str, ReportRun]]:
    """(column title, run): the controller's title, `(2)` for a repeat, CUT_MARK for a flight cut short."""
    out: list[tuple[str, ReportRun]] = []
    seen: dict[str, int] = {}
    for r in group:
        base = _title(r.flight)
        seen[base] = seen.get(base, 0) + 1
        title = base if seen[base] == 1 else f"{base} ({seen[base]})"
        out.append((title + ("" if r.flight.complete else f" {CUT_MARK}"), r))
    return out


def comparison_section(scenario_name: str, columns: list[tuple[str, ReportRun]], figure: Path | None) -> list[str]:
    scen = next((r.flight.scenario_def for _, r in columns if r.flight.scenario_def is not None), None)
    paper = scen.paper_max_error_deg if scen else {}
    title = f"{scen.title} ({scenario_name})" if scen else scenario_name
    table_name = scen.paper_table if scen and scen.paper_table else "Table 1 / Table 2"
    lines = [f"## Comparison: {title}", "",
             f"The paper's {table_name} layout: maximum absolute tracking errors (deg)"
             + (", ours with the paper's figure in parentheses." if paper else "."), ""]
    rows = []
    for ax_i, axis in enumerate(AXIS_NAMES):
        row = [axis.capitalize()]
        for _, r in columns:
            v = fmt(axis_value(best_result(r), MAX_ABS_ERROR_DEG, ax_i))
            p = paper.get(r.flight.controller)
            row.append(f"{v} ({p[ax_i]:.2f})" if p else v)
        rows.append(row)
    rows.append(["Data"] + [SOURCE_TITLES[b.source] if (b := best_result(r)) is not None else "none"
                            for _, r in columns])
    rows.append(["Run"] + [r.name for _, r in columns])
    header = ["Angles (deg)"] + [c for c, _ in columns]
    lines += md_table(header, rows)
    lines += ["", "RMS tracking errors (deg):", ""]
    lines += md_table(header, [[axis.capitalize()] + [fmt(axis_value(best_result(r), RMS_ERROR_DEG, ax_i))
                                                      for _, r in columns] for ax_i, axis in enumerate(AXIS_NAMES)])
    cut = [r for _, r in columns if not r.flight.complete]
    if cut:
        lines += ["", f"{CUT_MARK} cut short: " + "; ".join(f"{r.name} ({r.flight.armed_s:.1f} s flown)" for r in cut)
                  + ". Its figures cover less than the scenario and do not compare with the paper's."]
    st = settling_table([(c, r) for c, r in columns])
    if st:
        lines += [""] + st
    lines += ["", f"![runs compared]({figure.name})", ""] if figure is not None else [""]
    return lines


def settling_table(columns: list[tuple[str, ReportRun]]) -> list[str]:
    """Per step of the reference: each column's settling time (s), from its best source."""
    steps: dict[tuple[int, float], str] = {}
    cells: dict[str, dict[tuple[int, float], float]] = {}
    sources: dict[str, str] = {}
    for name, run in columns:
        src = run.flight.best_source
        samples = run.flight.samples(src)
        found: list[Step] = run.steps.get(src or "", [])
        if samples is None or not found:
            continue
        cells[name] = {}
        sources[name] = SOURCE_TITLES[samples.source]
        for ax_i, t_step, settle, _ in found:
            key = (ax_i, round(t_step, 1))
            i = int(np.argmin(np.abs(samples.t_s - t_step)))
            before = math.degrees(samples.eta_ref_rad[max(i - 1, 0), ax_i])
            after = math.degrees(samples.eta_ref_rad[i, ax_i])
            steps.setdefault(key, f"{AXIS_NAMES[ax_i].capitalize()} {before:+.1f} → {after:+.1f} deg at {t_step:.3f} s")
            cells[name][key] = settle
    if not steps:
        return []
    names = [n for n, _ in columns if n in cells]
    ordered = sorted(steps.items(), key=lambda kv: (kv[0][1], kv[0][0]))
    rows = [[desc] + [fmt(cells[n].get(k, math.nan)) for n in names] for k, desc in ordered]
    rows.append(["Data"] + [sources[n] for n in names])
    lines = [f"Settling times (s) into a ±{SETTLING_BAND * 100:g} % band of the step, staying there until the next "
             "step on any axis (protocol.results.step_responses):", ""]
    return lines + md_table(["Step"] + [f"{n} (s)" for n in names], rows)


def _onboard_max(run: ReportRun) -> tuple[float, float, float] | None:
    """The onboard log's max |error| per axis of the run (None: not every axis known)."""
    res = run.results.get(SOURCE_ONBOARD)
    vals = [axis_value(res, MAX_ABS_ERROR_DEG, ax) for ax in range(3)]
    if any(v is None for v in vals):
        return None
    return (float(vals[0] or 0.0), float(vals[1] or 0.0), float(vals[2] or 0.0))


def run_section(run: ReportRun) -> list[str]:
    f = run.flight
    scen = f"{f.scenario_def.title} ({f.scenario_def.name})" if f.scenario_def else f.scenario
    lines = [f"## Run {run.name}", ""]
    if f.telemetry is not None or f.onboard is None:
        lines.append(f"- GCS recording: `{f.path}` (flight {f.index + 1} of the file)")
    if f.onboard is not None:
        lines.append(f"- Onboard log: `{f.onboard.path}`")
    lines.append(f"- Scenario: {scen}; controller: {_title(f)}; preset: {f.preset or 'unknown'}; "
                 f"seed: {f.seed if f.seed is not None else 'unknown'}")
    lines.append(f"- Armed at vehicle time {f.arm_ns / 1e9:.3f} s ({f.armed_from}); window {f.armed_s:.3f} s since "
                 "arming" + (f", cut at the scenario's {f.scenario_def.duration_s:g} s" if f.scenario_def else ""))
    lines.append("- Complete: yes" if f.complete else f"- Complete: **no, cut short** after {f.armed_s:.3f} s")
    for fault in f.faults:  # what happened to the flight (docs/architecture.md, "Faults of a flight")
        lines.append(f"- **Fault {fault.describe()}**")
    for src, res in run.results.items():
        if f.samples(src) is None:
            continue
        skipped = res.metrics.skipped_nonfinite
        lines.append(f"- {SOURCE_TITLES[src]}: {res.metrics.samples} samples in the window"
                     + (f", {skipped} with non-finite values left out" if skipped else ""))
        if src == SOURCE_TELEMETRY:
            sparse = sparse_telemetry_note(res.metrics.samples, f.armed_s,
                                           onboard_max_deg=_onboard_max(run) if f.onboard is not None else None)
            if sparse:
                lines.append(f"- **Note: {sparse}**")
    for note in f.notes:
        lines.append(f"- Note: {note}")
    lines.append("")
    shown = [(s, r) for s, r in run.results.items() if f.samples(s) is not None]
    if not shown:
        return lines + ["**No telemetry: no tracking errors or figures for this run.**", ""]
    header = ["Axis"]
    for s, _ in shown:
        header += [f"max \\|e\\| {SOURCE_TITLES[s]} (deg)", f"RMS {SOURCE_TITLES[s]} (deg)"]
    paper = f.scenario_def.paper_max_error_deg.get(f.controller) if f.scenario_def else None
    if paper:
        header.append("paper max \\|e\\| (deg)")
    rows = []
    for ax_i, axis in enumerate(AXIS_NAMES):
        row = [axis.capitalize()]
        for _, r in shown:
            row += [fmt(axis_value(r, MAX_ABS_ERROR_DEG, ax_i)), fmt(axis_value(r, RMS_ERROR_DEG, ax_i))]
        if paper:
            row.append(fmt(paper[ax_i]))
        rows.append(row)
    lines += ["Tracking error (measured minus the raw setpoint the vehicle held), per axis:", ""]
    lines += md_table(header, rows) + [""]
    further = [[title, SOURCE_TITLES[s]] + [fmt(axis_value(r, m, ax)) for ax in range(3)]
               for m, title in FURTHER_METRICS for s, r in shown if r.metrics.get(m) is not None]
    if further:
        lines += ["Further metrics (absent where the source cannot give them):", ""]
        lines += md_table(["Metric", "Data", "Roll", "Pitch", "Yaw"], further, left=2) + [""]
    st = settling_table([(run.name, run)])
    if st:
        lines += st + [""]
    return lines


def figure_lines(run_name: str, figures: list[Path]) -> list[str]:
    lines = []
    for p in figures:
        key = p.stem[len(run_name) + 1:]
        lines += [f"![{FIGURES.get(key, key)}]({p.name})", ""]
    return lines

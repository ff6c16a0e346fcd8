"""The paper's table layout for the console (`format_table`), and the older error helpers. Pure.

Every metric is computed by protocol.results.flight_metrics (docs/architecture.md,
"Results and metrics"). `error_stats` and `ErrorStats` remain, computed through it, for
callers not yet moved to protocol.results (sitl.runners.offline, the TUI, some tests and
benchmarks); new code uses protocol.results.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from protocol.results import (
    AXIS_NAMES,
    CHATTER_RMS,
    EFFORT_RMS,
    MAX_ABS_ERROR_DEG,
    MAX_ABS_ERROR_TRUE_DEG,
    METRIC_NAMES,
    OVERSHOOT_PCT,
    RMS_ERROR_DEG,
    RMS_ERROR_TRUE_DEG,
    SATURATION_PCT,
    SETTLING_S,
    FlightMetrics,
    FlightSeries,
    flight_metrics,
    step_bounds,
    tracking_errors_rad,
)

__all__ = ["AXIS_NAMES", "METRIC_LABELS", "ErrorStats", "MetricLabel", "error_stats", "format_metrics_table",
           "format_table", "settling_times_s", "tracking_errors_rad"]


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Per axis (roll, pitch, yaw): max |error| and RMS error in degrees over the window."""

    max_deg: tuple[float, float, float]
    rms_deg: tuple[float, float, float]
    samples: int


def _three(m: FlightMetrics, name: str) -> tuple[float, float, float]:
    v = m.get(name)
    if v is None:
        return (math.nan, math.nan, math.nan)
    a, b, c = (math.nan if x is None else float(x) for x in v.as_tuple())
    return (a, b, c)


def error_stats(eta_rad: np.ndarray, eta_ref_rad: np.ndarray) -> ErrorStats:
    """Max |error| and RMS error per axis, in degrees (protocol.results.flight_metrics on these samples)."""
    eta = np.asarray(eta_rad, dtype=float).reshape(-1, 3)
    ref = np.asarray(eta_ref_rad, dtype=float).reshape(-1, 3)
    m = flight_metrics(FlightSeries(np.arange(len(eta), dtype=float), eta, ref))
    return ErrorStats(_three(m, MAX_ABS_ERROR_DEG), _three(m, RMS_ERROR_DEG), m.samples)


def settling_times_s(t_s: np.ndarray, eta_rad: np.ndarray, eta_ref_rad: np.ndarray, band_deg: float = 1.0,
                     min_step_deg: float = 1.0) -> list[tuple[int, float, float]]:
    """For every step of the reference: (axis, step time s, settling time s) into an absolute band.

    Kept for sitl.runners.offline until it moves to protocol.results (whose `settling_s` uses a
    2 % band of the step's size: docs/architecture.md, "Results and metrics").
    """
    t = np.asarray(t_s, dtype=float)
    e = np.degrees(np.abs(tracking_errors_rad(eta_rad, eta_ref_rad)))
    ref = np.degrees(np.asarray(eta_ref_rad, dtype=float))
    jumps_by_axis = [np.nonzero(np.abs(np.diff(ref[:, ax])) >= min_step_deg)[0] + 1 for ax in range(3)]
    all_jumps = step_bounds(jumps_by_axis, len(t))
    out: list[tuple[int, float, float]] = []
    for ax in range(3):
        for start in jumps_by_axis[ax]:
            end = int(all_jumps[np.searchsorted(all_jumps, start, side="right")])
            outside = np.nonzero(e[start:end, ax] > band_deg)[0]
            if len(outside) == 0:
                settle = 0.0
            elif outside[-1] + start + 1 >= end:
                settle = math.inf
            else:
                settle = float(t[start + outside[-1] + 1] - t[start])
            out.append((ax, float(t[start]), settle))
    return sorted(out, key=lambda x: x[1])


Column = FlightMetrics | ErrorStats


def _column_values(col: Column, rms: bool) -> tuple[float, float, float]:
    if isinstance(col, FlightMetrics):
        return _three(col, RMS_ERROR_DEG if rms else MAX_ABS_ERROR_DEG)
    return col.rms_deg if rms else col.max_deg


def _cell(v: float, width: int = 8) -> str:
    return f"{'n/a':>{width}}" if not math.isfinite(v) else f"{v:{width}.2f}"


def column_title(key: str) -> str:
    """A table's heading for a column keyed `key`: the registered controller's own title
    (protocol.controllers: "PD+DOB" stays "PD+DOB"), else the key in capitals."""
    from protocol.controllers import ControllerError, controllers

    try:
        return next((c.title for c in controllers() if c.name == key), key.upper())
    except ControllerError:
        return key.upper()


def format_table(columns: Mapping[str, Column], paper: Mapping[str, tuple[float, float, float]] | None = None,
                 title: str = "", rms: bool = False) -> str:
    """The paper's Table 1/2 layout: one column per run (its key as the heading), rows
    roll/pitch/yaw, max |error| in degrees (RMS with rms=True); "n/a" where a value is not finite.
    A heading is column_title(key): a controller's registered title.

    columns: protocol.results.FlightMetrics (or ErrorStats) by heading. With `paper`, each
    cell shows our figure and the paper's in parentheses.
    """
    names = list(columns)
    head = f"{'Angles (deg)':<14}" + "".join(f"{column_title(n):>18}" for n in names)
    lines = [title] if title else []
    lines.append(head)
    for ax, axis in enumerate(AXIS_NAMES):
        cells = []
        for n in names:
            v = _column_values(columns[n], rms)[ax]
            p = paper.get(n) if paper else None
            cells.append(f"{_cell(v)} ({p[ax]:6.2f})" if p else f"{_cell(v)}{'':9}")
        lines.append(f"{axis.capitalize():<14}" + "".join(f"{c:>18}" for c in cells))
    if paper:
        lines.append("(in parentheses: the paper's figure)")
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class MetricLabel:
    """How tables name a metric: in full, in at most 10 characters (the TUI's side-by-side
    view, where the axis follows), and the format of its value there."""

    long: str
    short: str
    fmt: str


#: how the tables name each metric (its definition: protocol.results, docs/architecture.md)
METRIC_LABELS: Mapping[str, MetricLabel] = {
    MAX_ABS_ERROR_DEG: MetricLabel("max |e| (deg)", "max |e| deg", ".3f"),
    RMS_ERROR_DEG: MetricLabel("RMS e (deg)", "RMS e deg", ".3f"),
    MAX_ABS_ERROR_TRUE_DEG: MetricLabel("max |e| true (deg)", "max|e|true", ".3f"),
    RMS_ERROR_TRUE_DEG: MetricLabel("RMS e true (deg)", "RMS true", ".3f"),
    EFFORT_RMS: MetricLabel("effort RMS u_D (rad/s2)", "RMS u_D", ".2f"),
    CHATTER_RMS: MetricLabel("chatter RMS du_D (rad/s2)", "chatter", ".2f"),
    SATURATION_PCT: MetricLabel("saturation (%)", "satur. %", ".2f"),
    SETTLING_S: MetricLabel("settling 2 % (s)", "settle s", ".2f"),
    OVERSHOOT_PCT: MetricLabel("overshoot (%)", "oversh. %", ".1f"),
}


def _triple(values: tuple[float | None, float | None, float | None]) -> str:
    return " / ".join("n/a" if v is None or not math.isfinite(v) else f"{v:.2f}" for v in values)


def format_metrics_table(columns: Mapping[str, FlightMetrics], title: str = "") -> str:
    """Every metric the runs have (protocol.results.METRIC_NAMES order), one row each, one
    column per run with its roll / pitch / yaw values; a metric no run has is left out (a
    source that cannot give it), one that some runs lack reads n/a there."""
    names = list(columns)
    cells = {n: {m: _triple(v.as_tuple()) for m in METRIC_NAMES if (v := columns[n].get(m)) is not None}
             for n in names}
    rows = [m for m in METRIC_NAMES if any(m in cells[n] for n in names)]
    heads = {n: column_title(n) for n in names}
    width = max([len(c) for n in names for c in cells[n].values()] + [len(h) for h in heads.values()] + [8]) + 2
    lines = [title] if title else []
    lines.append(f"{'Metric (roll / pitch / yaw)':<28}" + "".join(f"{heads[n]:>{width}}" for n in names))
    for m in rows:
        lines.append(f"{METRIC_LABELS[m].long:<28}" + "".join(f"{cells[n].get(m, 'n/a'):>{width}}" for n in names))
    return "\n".join(lines)


#: telemetry below this many frames a second is sparse: a max over it can miss the peaks
SPARSE_TELEMETRY_HZ = 10.0


def sparse_telemetry_note(samples: int, armed_s: float, largest_gap_s: float | None = None,
                          onboard_max_deg: tuple[float, float, float] | None = None) -> str:
    """What to say beside a table that rests on telemetry ('' when it is dense): the frame rate
    (below SPARSE_TELEMETRY_HZ) or the largest gap (over 0.5 s), and the onboard log's max |error|
    per axis when it is at hand (the 1 kHz figure the table should be read against)."""
    rate = samples / armed_s if armed_s > 0 else 0.0
    why = []
    if rate < SPARSE_TELEMETRY_HZ:
        why.append(f"{rate:.1f} frames/s, below {SPARSE_TELEMETRY_HZ:g}/s")
    if largest_gap_s is not None and largest_gap_s > 0.5:
        why.append(f"a gap of {largest_gap_s:.1f} s")
    if not why:
        return ""
    text = f"sparse telemetry ({'; '.join(why)}): the telemetry's maxima can miss the peaks between frames"
    if onboard_max_deg is not None:
        r, p, y = onboard_max_deg
        text += (f"; the onboard log (1 kHz, against the setpoint the vehicle held) says max |e| "
                 f"{r:.2f} / {p:.2f} / {y:.2f} deg")
    return text

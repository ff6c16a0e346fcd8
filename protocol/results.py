"""One flight's figures, computed in one place, and the `--json` document. Pure, no I/O.

`flight_metrics(series)` is the only place a metric is computed: `sitl sim`, `gcs fly`,
`gcs compare`, `gcs report`, the TUI and campaigns all call it, so the same samples give
the same numbers everywhere. The metric names and the JSON shape are a contract
(docs/architecture.md, "Results"):

    {"runs": [{"name": "paper-2-rdcdrc", "scenario": "paper-2", "controller": "rdcdrc",
               "preset": "paper", "seed": 1, "source": "offline|telemetry|onboard",
               "armed_s": 60.0, "complete": true,
               "metrics": {METRIC: {"roll": x, "pitch": y, "yaw": z}}}]}

A metric a source cannot give is absent, not zero. Non-finite samples (a vehicle that
sends NaN) are skipped and counted in `skipped_nonfinite`, never averaged in.

Beyond these keys each run has `faults`: what happened to the flight that its figures do
not show (`Fault`: kind, time, text; docs/architecture.md, "Faults of a flight"), `[]` when
nothing did. The kinds are `FAULT_KINDS`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from protocol.mapping import wrap_pi_array

AXIS_NAMES = ("roll", "pitch", "yaw")

MAX_ABS_ERROR_DEG = "max_abs_error_deg"
RMS_ERROR_DEG = "rms_error_deg"
MAX_ABS_ERROR_TRUE_DEG = "max_abs_error_true_deg"
RMS_ERROR_TRUE_DEG = "rms_error_true_deg"
EFFORT_RMS = "effort_rms_rad_s2"
CHATTER_RMS = "chatter_rms_rad_s2"
SATURATION_PCT = "saturation_pct"
SETTLING_S = "settling_s"
OVERSHOOT_PCT = "overshoot_pct"

#: every metric name, in the order tables and CSV columns list them
METRIC_NAMES = (MAX_ABS_ERROR_DEG, RMS_ERROR_DEG, MAX_ABS_ERROR_TRUE_DEG, RMS_ERROR_TRUE_DEG,
                EFFORT_RMS, CHATTER_RMS, SATURATION_PCT, SETTLING_S, OVERSHOOT_PCT)

#: settling band, a share of the step's size (2 %)
SETTLING_BAND = 0.02
#: a reference jump at least this large (deg) on one axis is a step
MIN_STEP_DEG = 1.0

Source = Literal["offline", "telemetry", "onboard"]
SOURCES: tuple[str, ...] = ("offline", "telemetry", "onboard")


@dataclass(frozen=True, slots=True)
class AxisValues:
    """One metric on the three axes; None where the axis has no value (no step on it)."""

    roll: float | None
    pitch: float | None
    yaw: float | None

    def as_tuple(self) -> tuple[float | None, float | None, float | None]:
        return (self.roll, self.pitch, self.yaw)

    def to_json(self) -> dict[str, float | None]:
        return {a: _json_float(v) for a, v in zip(AXIS_NAMES, self.as_tuple())}

    @classmethod
    def of(cls, values: Iterable[float | None]) -> AxisValues:
        v = [None if x is None else float(x) for x in values]
        return cls(v[0], v[1], v[2])


@dataclass(frozen=True, slots=True)
class FlightSeries:
    """The samples of one flight from arming, as one source has them.

    t_s: time since arming, s (N); eta_rad: the attitude the source has (N x 3: the
    estimate offline and onboard, telemetry in a recording); eta_ref_rad: the raw
    setpoint the vehicle held at each sample (N x 3); eta_true_rad: the true attitude
    (offline and onboard only); u_D_rad_s2: u_D per sample (N x 3); per_tick: True when
    the samples are the vehicle's 1 ms ticks (chatter and saturation need them);
    saturated: per tick, whether a rotor was at a limit (N); step_reference: the
    scenario is made of steps (settling and overshoot apply).
    """

    t_s: np.ndarray
    eta_rad: np.ndarray
    eta_ref_rad: np.ndarray
    eta_true_rad: np.ndarray | None = None
    u_D_rad_s2: np.ndarray | None = None
    saturated: np.ndarray | None = None
    per_tick: bool = False
    step_reference: bool = False


@dataclass(frozen=True, slots=True)
class FlightMetrics:
    """The metrics of one flight: name -> per-axis values; skipped_nonfinite samples left out."""

    values: Mapping[str, AxisValues]
    samples: int
    skipped_nonfinite: int = 0

    def get(self, name: str) -> AxisValues | None:
        return self.values.get(name)

    def to_json(self) -> dict[str, dict[str, float | None]]:
        return {k: v.to_json() for k, v in self.values.items()}


def _json_float(v: float | None) -> float | None:
    if v is None:
        return None
    if math.isnan(v):
        return None
    if math.isinf(v):
        return None
    return float(v)


def tracking_errors_rad(eta_rad: np.ndarray, eta_ref_rad: np.ndarray) -> np.ndarray:
    """eta - eta_ref per sample (N x 3), the yaw column wrapped to (-pi, pi]."""
    e: np.ndarray = np.asarray(eta_rad, dtype=float) - np.asarray(eta_ref_rad, dtype=float)
    if e.ndim == 2 and e.shape[0]:
        e[:, 2] = wrap_pi_array(e[:, 2])
    return e


def _max_rms(err_deg: np.ndarray) -> tuple[AxisValues, AxisValues]:
    if err_deg.shape[0] == 0:
        nan = AxisValues(math.nan, math.nan, math.nan)
        return nan, nan
    return (AxisValues.of(np.max(np.abs(err_deg), axis=0)),
            AxisValues.of(np.sqrt(np.mean(err_deg * err_deg, axis=0))))


def _rms(x: np.ndarray) -> AxisValues:
    if x.shape[0] == 0:
        return AxisValues(math.nan, math.nan, math.nan)
    return AxisValues.of(np.sqrt(np.mean(x * x, axis=0)))


def step_bounds(jumps: Iterable[np.ndarray], n: int) -> np.ndarray:
    """The sorted distinct sample indices where a step starts on any axis, then n: each step ends
    at the next bound after it (np.unique's answer, without the numpy.ma import it costs a process)."""
    return np.array(sorted({int(i) for j in jumps for i in j} | {n}), dtype=np.int64)


def step_responses(t_s: np.ndarray, eta_rad: np.ndarray, eta_ref_rad: np.ndarray,
                   band: float = SETTLING_BAND, min_step_deg: float = MIN_STEP_DEG
                   ) -> list[tuple[int, float, float, float]]:
    """Every step of the reference: (axis, step time s, settling time s, overshoot %).

    The step runs until the next step on any axis (the others' steps disturb it through
    the coupling). Settling: time after the step until the error stays within
    band x |step size| (inf if it never does within the step). Overshoot: the largest
    excursion past the new reference in the step's direction, % of the step's size.
    """
    t = np.asarray(t_s, dtype=float)
    eta = np.asarray(eta_rad, dtype=float)
    ref = np.asarray(eta_ref_rad, dtype=float)
    if t.shape[0] < 2:
        return []
    e = tracking_errors_rad(eta, ref)
    jumps = [np.nonzero(np.abs(np.degrees(np.diff(ref[:, ax]))) >= min_step_deg)[0] + 1 for ax in range(3)]
    bounds = step_bounds(jumps, len(t))
    out: list[tuple[int, float, float, float]] = []
    for ax in range(3):
        for start in jumps[ax]:
            end = int(bounds[np.searchsorted(bounds, start, side="right")])
            size = float(ref[start, ax] - ref[start - 1, ax])
            err = e[start:end, ax]
            outside = np.nonzero(np.abs(err) > band * abs(size))[0]
            if len(outside) == 0:
                settle = 0.0
            elif start + outside[-1] + 1 >= end:
                settle = math.inf
            else:
                settle = float(t[start + outside[-1] + 1] - t[start])
            past = float(np.max(err * math.copysign(1.0, size))) if len(err) else 0.0
            overshoot = max(0.0, past) / abs(size) * 100.0
            out.append((ax, float(t[start]), settle, overshoot))
    return sorted(out, key=lambda x: x[1])


def _finite_rows(*arrays: np.ndarray | None) -> np.ndarray:
    """Rows where every given array is finite."""
    mask: np.ndarray | None = None
    for a in arrays:
        if a is None:
            continue
        arr = np.asarray(a, dtype=float)
        m = np.isfinite(arr) if arr.ndim == 1 else np.all(np.isfinite(arr), axis=1)
        mask = m if mask is None else (mask & m)
    assert mask is not None
    return mask


def flight_metrics(series: FlightSeries) -> FlightMetrics:
    """Every metric this series can give (see the module doc for the names)."""
    t = np.asarray(series.t_s, dtype=float)
    keep = _finite_rows(t, series.eta_rad, series.eta_ref_rad, series.eta_true_rad, series.u_D_rad_s2)
    skipped = int(len(keep) - int(np.count_nonzero(keep)))
    t = t[keep]
    eta = np.asarray(series.eta_rad, dtype=float)[keep]
    ref = np.asarray(series.eta_ref_rad, dtype=float)[keep]
    values: dict[str, AxisValues] = {}
    err = np.degrees(tracking_errors_rad(eta, ref))
    values[MAX_ABS_ERROR_DEG], values[RMS_ERROR_DEG] = _max_rms(err)
    if series.eta_true_rad is not None:
        true = np.asarray(series.eta_true_rad, dtype=float)[keep]
        values[MAX_ABS_ERROR_TRUE_DEG], values[RMS_ERROR_TRUE_DEG] = _max_rms(
            np.degrees(tracking_errors_rad(true, ref)))
    if series.u_D_rad_s2 is not None:
        u = np.asarray(series.u_D_rad_s2, dtype=float)[keep]
        values[EFFORT_RMS] = _rms(u)
        if series.per_tick:
            values[CHATTER_RMS] = _rms(np.diff(u, axis=0)) if len(u) > 1 else AxisValues(0.0, 0.0, 0.0)
    if series.saturated is not None and series.per_tick:
        sat = np.asarray(series.saturated, dtype=bool)[keep]
        pct = float(np.mean(sat) * 100.0) if len(sat) else math.nan
        values[SATURATION_PCT] = AxisValues(pct, pct, pct)
    if series.step_reference:
        settle: list[float | None] = [None, None, None]
        over: list[float | None] = [None, None, None]
        for ax, _, s, o in step_responses(t, eta, ref):
            settle[ax] = s if settle[ax] is None else max(settle[ax], s)  # type: ignore[type-var]
            over[ax] = o if over[ax] is None else max(over[ax], o)  # type: ignore[type-var]
        values[SETTLING_S] = AxisValues.of(settle)
        values[OVERSHOOT_PCT] = AxisValues.of(over)
    ordered = {k: values[k] for k in METRIC_NAMES if k in values}
    return FlightMetrics(ordered, int(len(t)), skipped)


#: the vehicle stopped answering (no frame for the vehicle timeout, or its process exited)
FAULT_VEHICLE_LOST = "vehicle_lost"
#: the vehicle's clock stopped or jumped while the wall clock moved (a stalled SITL)
FAULT_STALL = "stall"
#: telemetry missing for more than a few bundle periods while the vehicle's clock moved
FAULT_TELEMETRY_GAP = "telemetry_gap"
#: the link was lost (no frame for the link timeout) and regained during the flight
FAULT_LINK_LOST = "link_lost"
#: the vehicle refused a scenario event's command (COMMAND_ACK not ACCEPTED) or did not answer it
FAULT_EVENT_REFUSED = "event_refused"
#: the vehicle's onboard log stopped (its STATUSTEXT, or SYS_STATUS LOGGING unhealthy)
FAULT_ONBOARD_LOG_STOPPED = "onboard_log_stopped"
FAULT_KINDS: tuple[str, ...] = (FAULT_VEHICLE_LOST, FAULT_STALL, FAULT_TELEMETRY_GAP, FAULT_LINK_LOST,
                                FAULT_EVENT_REFUSED, FAULT_ONBOARD_LOG_STOPPED)


@dataclass(frozen=True, slots=True)
class Fault:
    """Something that happened to a flight: kind (FAULT_KINDS), text for people, time_s the
    vehicle time since arming where known (None: not known), wall_ns the wall clock (ns since
    the Unix epoch) where known, duration_s how long it lasted where it has a length."""

    kind: str
    text: str
    time_s: float | None = None
    wall_ns: int | None = None
    duration_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "time_s": None if self.time_s is None else _json_float(round(self.time_s, 3)),
                "wall_ns": self.wall_ns,
                "duration_s": None if self.duration_s is None else _json_float(round(self.duration_s, 3)),
                "text": self.text}

    def describe(self) -> str:
        """One line: `[kind] at 20.0 s: text`."""
        at = f" at {self.time_s:.1f} s" if self.time_s is not None else ""
        return f"[{self.kind}]{at}: {self.text}"


@dataclass(frozen=True, slots=True)
class RunResult:
    """One run (one flight, one source) in a `--json` document."""

    name: str
    scenario: str
    controller: str
    preset: str
    seed: int | None
    source: str
    armed_s: float
    complete: bool
    metrics: FlightMetrics
    #: further facts for people (why a flight is incomplete, ...); not part of the metrics
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: what happened to the flight (Fault), in time order; empty: nothing
    faults: tuple[Fault, ...] = field(default_factory=tuple)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "scenario": self.scenario, "controller": self.controller,
                "preset": self.preset, "seed": self.seed, "source": self.source,
                "armed_s": round(float(self.armed_s), 6), "complete": bool(self.complete),
                "metrics": self.metrics.to_json(),
                "samples": self.metrics.samples, "skipped_nonfinite": self.metrics.skipped_nonfinite,
                "notes": list(self.notes), "faults": [f.to_json() for f in self.faults]}


def results_document(runs: list[RunResult]) -> str:
    """The `--json` document: one JSON object, `{"runs": [...]}`."""
    return json.dumps({"runs": [r.to_json() for r in runs]}, indent=2, allow_nan=False)


def run_name(scenario: str, controller: str) -> str:
    """The default run name: `<scenario>-<controller>`."""
    return f"{scenario}-{controller}"

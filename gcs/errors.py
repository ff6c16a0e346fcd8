"""The tracking-error table of a recording's flights: a thin layer over gcs.flights.

Kept for the callers not yet moved to gcs.flights (`gcs fly`/`gcs compare` in gcs.cli,
tests/test_gcs_e2e.py); new code calls gcs.report.recording.flights_from_recording and
gcs.flights.flight_result, which this module uses, so both give the same numbers (the
TUI's end-of-flight table too: gcs.engine.flight_table, through gcs.flights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.flights import Flight
from gcs.report.recording import flights_from_recording
from protocol.metrics import AXIS_NAMES, ErrorStats, error_stats
from protocol.scenario import Scenario


class RecordingError(ValueError):
    """The recording holds no usable flight (never armed, no ATTITUDE samples...)."""


@dataclass(frozen=True, slots=True)
class FlightErrors:
    """One flight of a recording: its telemetry samples and its error figures (degrees)."""

    scenario: str
    controller: str | None
    arm_time_boot_ms: int
    n_ticks: int
    lockstep: bool
    completed: bool
    tick: np.ndarray  #: sample times, ms since arming (int)
    eta_rad: np.ndarray  #: (N, 3) measured roll, pitch, yaw
    eta_ref_rad: np.ndarray  #: (N, 3) the raw setpoint the vehicle held
    stats: ErrorStats
    flight: Flight | None = None

    @property
    def t_s(self) -> np.ndarray:
        return np.asarray(self.tick * 1e-3, dtype=float)


def _errors(fl: Flight) -> FlightErrors:
    tel = fl.telemetry
    if tel is None:
        tick = np.zeros(0, dtype=np.int64)
        eta = ref = np.zeros((0, 3))
    else:
        tick = np.rint(tel.t_s * 1e3).astype(np.int64)
        eta, ref = tel.eta_rad, tel.eta_ref_rad
    return FlightErrors(scenario=fl.scenario, controller=fl.controller, arm_time_boot_ms=fl.arm_ns // 1_000_000,
                        n_ticks=int(round(fl.armed_s * 1e3)), lockstep=bool(fl.lockstep), completed=fl.complete,
                        tick=tick, eta_rad=eta, eta_ref_rad=ref, stats=error_stats(eta, ref), flight=fl)


def flight_errors(path: str | Path, scenario: Scenario | None = None) -> list[FlightErrors]:
    """Every flight in the recording at `path`, in order (RecordingError if none).

    scenario: unused (the flight's scenario and reference come from the recording); kept
    for the callers' signature.
    """
    flights = flights_from_recording(path)
    if not flights:
        raise RecordingError(f"{path}: no flight (the vehicle was never armed)")
    return [_errors(f) for f in flights]


def last_flight_errors(path: str | Path, scenario: Scenario | None = None) -> FlightErrors:
    """The last flight of the recording (RecordingError if it has none or no samples)."""
    fl = flight_errors(path, scenario)[-1]
    if fl.stats.samples == 0:
        raise RecordingError(f"{path}: the flight has no ATTITUDE samples")
    return fl


def format_error_table(fl: FlightErrors, title: str = "") -> str:
    """Max |error| and RMS per axis, degrees."""
    lines = [title] if title else []
    lines.append(f"{'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}")
    for ax, name in enumerate(AXIS_NAMES):
        mx, rms = fl.stats.max_deg[ax], fl.stats.rms_deg[ax]
        lines.append(f"{name:<8}{_f(mx):>15}{_f(rms):>12}")
    lines.append(f"({fl.stats.samples} ATTITUDE samples at 66 ms over {fl.n_ticks / 1000:g} s since arming"
                 f"{'' if fl.completed else '; the flight did not complete'})")
    return "\n".join(lines)


def _f(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.3f}"

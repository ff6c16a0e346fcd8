"""A finished flight's metrics from the telemetry the engine saw (docs/architecture.md,
"Results and metrics").

`FlightSamples` keeps, while a scenario flies, the ATTITUDE samples (vehicle ms, roll,
pitch, yaw, rad) and the UD samples (u_D, rad/s^2) of the telemetry. `flight_metrics_of`
turns them into a protocol.results.FlightSeries against the reference the vehicle held
(the scenario's raw setpoint on the 5 ms grid through the link's float32 quaternion, as
the report computes it from a recording) and calls protocol.results.flight_metrics, the
one place metrics are computed. Only samples from arming to the scenario's end count.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gcs.errors import held_reference_rad
from gcs.flights import is_step_scenario
from protocol.results import FlightMetrics, FlightSeries, flight_metrics
from protocol.scenario import Scenario


@dataclass(frozen=True, slots=True)
class FlightWindow:
    """Where a flight lies on the vehicle clock: time_boot_ms at arming, and its length in 1 ms ticks."""

    arm_time_boot_ms: int
    n_ticks: int


class FlightSamples:
    """The samples of the flight in progress (any thread: the engine's serving thread adds,
    the event thread takes)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._window: FlightWindow | None = None
        self._attitude: list[tuple[int, float, float, float]] = []
        self._u_D: dict[int, tuple[float, float, float]] = {}

    @property
    def active(self) -> bool:
        return self._window is not None

    def begin(self, window: FlightWindow) -> None:
        with self._lock:
            self._window = window
            self._attitude = []
            self._u_D = {}

    def add_attitude(self, time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        with self._lock:
            if self._window is not None:
                self._attitude.append((int(time_boot_ms), roll_rad, pitch_rad, yaw_rad))

    def add_u_D(self, time_boot_ms: int, values: tuple[float, float, float]) -> None:
        with self._lock:
            if self._window is not None:
                self._u_D[int(time_boot_ms)] = values

    def take(self) -> tuple[FlightWindow | None, list[tuple[int, float, float, float]],
                            dict[int, tuple[float, float, float]]]:
        """The flight's window and samples; ends the flight."""
        with self._lock:
            out = (self._window, self._attitude, self._u_D)
            self._window, self._attitude, self._u_D = None, [], {}
        return out


def flight_metrics_of(scenario: Scenario, window: FlightWindow, attitude: list[tuple[int, float, float, float]],
                      u_D: dict[int, tuple[float, float, float]] | None = None) -> FlightMetrics | None:
    """The flight's metrics, or None when no ATTITUDE sample lies in its window."""
    if not attitude:
        return None
    arr = np.array(attitude, dtype=float).reshape(-1, 4)
    ms = arr[:, 0].astype(np.int64)
    ticks = ms - int(window.arm_time_boot_ms)
    sel = (ticks >= 0) & (ticks < window.n_ticks)
    ticks, first = np.unique(ticks[sel], return_index=True)
    if len(ticks) == 0:
        return None
    eta = arr[sel][first, 1:]
    u = None
    if u_D:
        rows = [u_D.get(int(t) + int(window.arm_time_boot_ms)) for t in ticks]
        if all(r is not None for r in rows):
            u = np.array(rows, dtype=float)
    series = FlightSeries(t_s=ticks * 1e-3, eta_rad=eta, eta_ref_rad=held_reference_rad(scenario, ticks),
                          u_D_rad_s2=u, per_tick=False,
                          step_reference=is_step_scenario(scenario))
    return flight_metrics(series)

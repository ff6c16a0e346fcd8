"""The offline runner: a scenario flown against the simulated airframe as fast as the CPU allows.

It feeds the vehicle exactly what a lockstep flight over MAVLink does: the reference
sampled every 5 ms and passed through the link's float32 quaternion, disturbance
events at their scenario time, the paper's 11 m/s^2 total thrust. So `sitl sim` and
`gcs fly --lockstep` give the same numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from protocol.link import SETPOINT_PERIOD_NS
from protocol.mapping import setpoint_roundtrip
from protocol.metrics import ErrorStats, error_stats, settling_times_s
from protocol.params import ParamStore, controller_index
from protocol.scenario import Event, Scenario, event_tick, tick_time_s
from sitl.records import TickRecord
from sitl.vehicle import TICK_NS, Vehicle


@dataclass(frozen=True, slots=True)
class RunResult:
    scenario: str
    controller: str
    stats: ErrorStats
    settling: list[tuple[int, float, float]]
    wall_s: float
    t_s: np.ndarray
    eta_rad: np.ndarray
    eta_ref_rad: np.ndarray
    rejected_measurements: int


def apply_event(vehicle: Vehicle, event: Event) -> None:
    """A scenario event applied to the vehicle (the SITL applies the matching commands the same way)."""
    if event.kind == "load":
        vehicle.add_load(event.mass_kg, event.x_m, event.y_m, event.duration_s, event.torque_Nm)
    elif event.kind == "gust":
        vehicle.add_gust(event.peak1_N, event.peak2_N, event.decay_s)
    elif event.kind == "clear":
        vehicle.clear_disturbances()
    elif event.kind == "reset":
        vehicle.reset()
    else:
        raise ValueError(f"unknown event kind {event.kind!r}")


def run_offline(scenario: Scenario, controller: str, params: ParamStore | None = None,
                on_tick: Callable[[TickRecord], None] | None = None) -> RunResult:
    """Fly `scenario` with `controller` ('pid', 'cdrc', 'rdcdrc'); on_tick receives every tick's record."""
    params = params if params is not None else ParamStore()
    params.set("CTRL_TYPE", controller_index(controller))
    vehicle = Vehicle(params)
    vehicle.set_thrust(vehicle.config.hover_thrust_n(params["SIM_THRUST_ACC"]))
    vehicle.set_reference(tuple(setpoint_roundtrip(np.array(scenario.reference_rad(0.0)))))
    vehicle.arm()
    n_ticks = int(round(scenario.duration_s * 1e9 / TICK_NS))
    sp_every = SETPOINT_PERIOD_NS // TICK_NS
    events = list(scenario.events)
    ev_i = 0
    eta_log: list = []
    ref_log: list = []
    wall0 = time.perf_counter()
    for i in range(n_ticks):
        t_s = tick_time_s(i)
        if i % sp_every == 0:
            vehicle.set_reference(tuple(setpoint_roundtrip(np.array(scenario.reference_rad(t_s)))))
        while ev_i < len(events) and event_tick(events[ev_i]) <= i:
            apply_event(vehicle, events[ev_i])
            ev_i += 1
        rec = vehicle.tick()
        eta_log.append(rec.eta)
        ref_log.append(rec.eta_ref)
        if on_tick is not None:
            on_tick(rec)
    wall = time.perf_counter() - wall0
    eta = np.array(eta_log)
    ref = np.array(ref_log)
    t = np.arange(n_ticks) * TICK_NS / 1e9
    return RunResult(scenario.name, controller, error_stats(eta, ref), settling_times_s(t, eta, ref), wall, t,
                     eta, ref, vehicle.guard.rejected_count)
